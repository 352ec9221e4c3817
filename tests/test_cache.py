"""The GP fit cache: every ingredient of a model changes its key, a damaged entry is rebuilt,
``cache=refresh`` rebuilds, and a reuse returns the identical model."""

from dataclasses import replace

import numpy as np
import pytest

from gpcjax import features, gpc
from gpcjax.config import ConfigError, parse
from gpcjax.experiments import gpcache as CL
from gpcjax.gp import fit as gpfit

FEAT = features.FeatureSpec()
CFG = gpfit.FitConfig()


def test_every_ingredient_changes_the_key():
    from conftest import composed

    rp = parse(composed())
    gp = gpc.GPCParams()
    base = CL.dagger_material(rp, "ds1", [0, 1, 2], CFG, FEAT, gp)
    variants = {
        "data set": CL.dagger_material(rp, "ds2", [0, 1, 2], CFG, FEAT, gp),
        "rows": CL.dagger_material(rp, "ds1", [0, 1, 3], CFG, FEAT, gp),
        "fit": CL.dagger_material(rp, "ds1", [0, 1, 2], replace(CFG, n_inducing=256), FEAT, gp),
        "features": CL.dagger_material(rp, "ds1", [0, 1, 2], CFG, FEAT._replace(encounter=not FEAT.encounter), gp),
        "DAgger rounds": CL.dagger_material(
            rp, "ds1", [0, 1, 2], CFG, FEAT, replace(gp, dagger_rounds=gp.dagger_rounds + 1)
        ),
        "DAgger steps": CL.dagger_material(
            rp, "ds1", [0, 1, 2], CFG, FEAT, replace(gp, dagger_steps=gp.dagger_steps + 5)
        ),
        "DAgger keep": CL.dagger_material(rp, "ds1", [0, 1, 2], CFG, FEAT, replace(gp, dagger_keep="all")),
        "DAgger select": CL.dagger_material(rp, "ds1", [0, 1, 2], CFG, FEAT, replace(gp, dagger_select="last")),
        "validation seed": CL.dagger_material(rp, "ds1", [0, 1, 2], CFG, FEAT, replace(gp, validation_seed=7)),
        "labelling MPC": CL.dagger_material(
            replace(rp, mpc=rp.mpc._replace(horizon=12)), "ds1", [0, 1, 2], CFG, FEAT, gp
        ),
    }
    keys = {name: CL.cache_key(m) for name, m in variants.items()}
    assert CL.cache_key(base) == CL.cache_key(CL.dagger_material(rp, "ds1", [0, 1, 2], CFG, FEAT, gp))
    assert CL.cache_key(base) not in keys.values() and len(set(keys.values())) == len(keys)
    # the validation seed is no ingredient of a model that takes the last refit
    last7 = CL.dagger_material(rp, "ds1", [0, 1, 2], CFG, FEAT, replace(gp, dagger_select="last", validation_seed=7))
    assert CL.cache_key(last7) == keys["DAgger select"]
    # the filter's settings are no ingredient of a model (the filter acts in evaluation only)
    for b in (replace(gp, barrier_gamma=2.0), replace(gp, barrier_radius=0.5)):
        assert CL.cache_key(base) == CL.cache_key(CL.dagger_material(rp, "ds1", [0, 1, 2], CFG, FEAT, b))
    # the first fit's key ignores DAgger settings but not what the fit sees
    f = CL.fit_material("ds1", [0, 1, 2], CFG, FEAT)
    assert CL.cache_key(f) != CL.cache_key(CL.fit_material("ds1", [0, 1, 2], CFG, FEAT._replace(preview=(0, 5))))
    assert CL.cache_key(f) != CL.cache_key(base)


def test_damaged_entry_is_rebuilt_refresh_rebuilds_and_reuse_is_identical(tmp_path):
    rng = np.random.default_rng(0)
    X, Y = rng.normal(size=(40, 3)), rng.normal(size=(40, 2))
    cfg = gpfit.FitConfig(kind="exact", steps=2, hyper_subset=None)
    builds = []

    def build():
        builds.append(1)
        model, rep = gpfit.fit(X, Y, cfg, progress=False)
        return model, CL.fit_metrics(cfg, rep)

    logs = []
    material = {"test": "cache"}
    m1, g1 = CL.cached_model(tmp_path, material, 3, build, logs.append)
    m2, g2 = CL.cached_model(tmp_path, material, 3, build, logs.append)
    assert len(builds) == 1 and g2["reused"] and not g1["reused"]
    np.testing.assert_array_equal(np.asarray(gpfit.predict(m1, X)[0]), np.asarray(gpfit.predict(m2, X)[0]))
    entry = tmp_path / "gp" / CL.cache_key(material)
    for f in (entry / "arrays").rglob("*"):  # damage every array file
        if f.is_file():
            f.write_bytes(b"garbage")
    m3, g3 = CL.cached_model(tmp_path, material, 3, build, logs.append)
    assert len(builds) == 2 and not g3["reused"] and any("unusable" in line for line in logs)
    np.testing.assert_array_equal(np.asarray(gpfit.predict(m3, X)[0]), np.asarray(gpfit.predict(m1, X)[0]))
    CL.cached_model(tmp_path, material, 3, build, logs.append, refresh=True)
    assert len(builds) == 3 and any("refreshing" in line for line in logs)


def test_cache_mode_is_checked():
    from conftest import composed

    assert parse(composed("cache=refresh")).refresh_cache and not parse(composed()).refresh_cache
    with pytest.raises(ConfigError, match="cache: must be 'use' or 'refresh'"):
        parse(composed("cache=sometimes"))
