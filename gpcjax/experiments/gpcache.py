"""The GP cache: fitted models stored as orbax checkpoints under ``<cache_dir>/gp/<key>``, the key
hashing everything that determines the model (data set, rows, fit settings, features, DAgger's
settings) and the code that computes it, so runs and sweep jobs that need the same GP fit it once."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from gpcjax import features, fingerprint, objective
from gpcjax.gp import checkpoint
from gpcjax.gp import fit as gpfit
from gpcjax.gpc import GPCParams
from gpcjax.runio import file_lock


def cache_key(material: dict) -> str:
    """The GP cache key of ``material`` plus the code fingerprint (a code change misses)."""
    material = {**material, "code": fingerprint.code(fingerprint.GP_MODULES)}
    return hashlib.sha256(json.dumps(material, sort_keys=True, default=str).encode()).hexdigest()[:16]


def cached_model(
    cache_dir: Path,
    material: dict,
    input_dim: int,
    build: Callable[[], tuple[gpfit.GPModel, dict]],
    log=print,
    refresh: bool = False,
) -> tuple[gpfit.GPModel, dict]:
    """A GP cached as an orbax checkpoint under ``cache_dir/gp/<key>``, ``key`` hashing
    ``material`` (everything that determines the model) and the code (:func:`cache_key`);
    ``build()`` makes it on a miss, on a damaged entry, or always with ``refresh``.
    Returns the model and its ``gp`` metrics with ``reused`` set. A file lock makes parallel
    sweep jobs that need the same model build it once."""
    key = cache_key(material)
    material = {**material, "code": fingerprint.code(fingerprint.GP_MODULES)}
    path = Path(cache_dir) / "gp" / key
    with file_lock(Path(cache_dir) / "gp" / f".{key}.lock"):
        if refresh and path.exists():
            log(f"GP: refreshing the model cached at {path}")
        elif (path / checkpoint.CONFIG_NAME).exists():
            try:
                model, saved = checkpoint.restore(path, expect_input_dim=input_dim, expect={"cache_key": key})
                log(f"GP: reusing the model cached at {path}")
                return model, {**saved["metadata"]["gp_metrics"], "reused": True}
            except checkpoint.CheckpointError as e:
                log(f"GP: cached model unusable ({e}); rebuilding")
        model, metrics = build()
        checkpoint.save(model, path, metadata={"cache_key": key, "gp_metrics": metrics, "material": material})
    return model, {**metrics, "reused": False}


def fit_metrics(cfg: gpfit.FitConfig, rep: gpfit.FitReport) -> dict[str, Any]:
    m = {
        "kind": cfg.kind,
        "kernel": cfg.kernel,
        "n_train": int(rep.n_train),
        "n_hyper": int(rep.n_hyper),
        "seconds": float(rep.seconds),
        "final_objective_per_point": [float(v) for v in rep.objective[-1]],
    }
    if cfg.kind == "sgpr":
        m["n_inducing"] = int(cfg.n_inducing)
    return m


def fit_material(dataset_key: str, rows: Any, cfg: gpfit.FitConfig, feat: features.FeatureSpec) -> dict:
    """Everything that determines a first fit: data set, rows, fit config, features."""
    return {"dataset": dataset_key, "rows": np.asarray(rows).tolist(), "fit": asdict(cfg), "features": feat._asdict()}


def dagger_material(rp, dataset_key: str, rows: Any, cfg, feat, gp_params: GPCParams) -> dict:
    """Everything that determines a DAgger-trained model: the first fit's material, the rounds
    and refit steps, the model choice, and the labelling MPC with its robot and cost."""
    return {
        **fit_material(dataset_key, rows, cfg, feat),
        "dagger": [gp_params.dagger_rounds, gp_params.dagger_steps, gp_params.dagger_keep],
        "select": [gp_params.dagger_select, gp_params.validation_seed if gp_params.dagger_select != "last" else None],
        "mpc": rp.mpc._asdict(),
        "robot": rp.robot.as_dict(),
        "cost": objective.as_dict(rp.cost),
    }


def fit_gp(
    cache_dir: Path,
    dataset_key: str,
    X: np.ndarray,
    Y: np.ndarray,
    cfg: gpfit.FitConfig,
    feat: features.FeatureSpec,
    rows: Any,
    log=print,
    refresh: bool = False,
) -> tuple[gpfit.GPModel, dict]:
    """Fit (or reuse) the GP on ``X, Y`` = the data set's ``rows`` with features ``feat``; cached
    by (data set, rows, fit config, features) so experiments and sweep jobs that train the same
    GP fit it once. ``seconds`` in the metrics is the time of the fit that made it."""

    def build():
        model, rep = gpfit.fit(X, Y, cfg)
        return model, fit_metrics(cfg, rep)

    material = fit_material(dataset_key, rows, cfg, feat)
    return cached_model(cache_dir, material, X.shape[1], build, log, refresh)
