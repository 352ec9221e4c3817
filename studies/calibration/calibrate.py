"""The GP's predictive calibration by state class, before and after a post-hoc variance scale
chosen on the select set (see RULE.md in this folder).

    python studies/calibration/calibrate.py --out studies/calibration/scores.json [--seeds 0,1,2]

For each seed and split the pipeline's own training (``training.train_gpc`` with the GP cache of
``--cache-dir``: after the default runs it only loads their models) gives the deployed GP (the
chosen DAgger model at its output gain). On the MPC's closed-loop states and torques of three sets —
*select* (the training pairs in ``scenarios.modified(seed=gpc.validation_seed)``), *held out* (the
split's test environments), *judge* (the training pairs in ``scenarios.modified(seed=--judge-seed)``)
— it reports per class (``gpcjax.calibration``: tracking, encounter) the ±1σ and ±2σ coverage and the
mean Gaussian negative log density, with the GP's own variance and with the variance times the
scale :func:`gpcjax.calibration.variance_scale` chose on *select* by each of its methods (``quantile``:
the rule's candidate 1, ``likelihood``: candidate 2).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

import gpcjax  # noqa: F401  (float64)
from gpcjax import calibration, dataset
from gpcjax.cli import composed, enable_compilation_cache
from gpcjax.config import parse
from gpcjax.experiments import training
from gpcjax.experiments.stages import build_envs, dataset_spec
from gpcjax.gp import fit as gpfit

SPLITS = ("env", "trajectory")


def labelled(model, feat, ds: dataset.Dataset, rows: np.ndarray):
    """``(mu, var, Y, near)`` of the deployed GP at the MPC's states of ``ds``'s ``rows``."""
    X, Y = dataset.training_arrays(ds, feat, rows)
    mu, _, var = (np.asarray(a) for a in gpfit.predict(model, X))
    near = calibration.encounter_mask(ds.x[rows], ds.obstacle[rows]).ravel()
    return mu, var, Y, near


def scores(mu, var, Y, near) -> dict:
    cov = calibration.coverage(mu, var, Y, near, prefix="coverage")
    return {
        **{k: v for k, v in cov.items() if k.count("_") == 2},  # per class only
        **{f"nll_{k}": v for k, v in calibration.gaussian_nll(mu, var, Y, near).items()},
        "states_encounter": int(near.sum()),
        "states_tracking": int((~near).sum()),
    }


def one(rp, split: str, judge_seed: int) -> dict:
    envs = build_envs(rp)
    spec = dataset_spec(rp)
    ds = dataset.generate(spec, rp.cache_dir / "datasets", progress=False)
    train, test = training.split_rows(ds, rp.scenario, split, rp.gpc.test_fraction, rp.seed)
    model, metrics = training.train_gpc(rp, ds, envs, train, rp.gp, rp.features, rp.gpc, spec.key, log=lambda *_: None)
    sets = {"held out": (ds, test)}
    for name, seed in (("select", rp.gpc.validation_seed), ("judge", judge_seed)):
        mds = dataset.generate(replace(spec, modified_seed=int(seed)), rp.cache_dir / "datasets", progress=False)
        sets[name] = (mds, np.nonzero(np.isin(mds.env_id, ds.env_id[train]))[0])
    data = {name: labelled(model, rp.features, d, rows) for name, (d, rows) in sets.items()}
    scale = {m: calibration.variance_scale(*data["select"], method=m) for m in calibration.SCALE_METHODS}
    out = {
        "scale": {m: s.tolist() for m, s in scale.items()},
        "gain": metrics.get("gain"),
        "dagger_selected": metrics.get("dagger_selected"),
    }
    for name, (mu, var, Y, near) in data.items():
        out[name] = {"before": scores(mu, var, Y, near)}
        for m, s in scale.items():
            out[name][m] = scores(mu, calibration.scaled(var, near, s), Y, near)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--judge-seed", type=int, default=2000)
    ap.add_argument("--cache-dir", default="runs/cache")
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args()
    cache = Path(a.cache_dir).resolve()
    enable_compilation_cache(cache / "jax")
    results = {"overrides": a.overrides, "judge_seed": a.judge_seed, "cells": {}}
    for seed in (int(s) for s in a.seeds.split(",")):
        for split in SPLITS:
            rp = parse(composed(f"seed={seed}", f"cache_dir={cache}", *a.overrides))
            results["cells"][f"{seed}/{split}"] = cell = one(rp, split, a.judge_seed)
            print(seed, split, json.dumps(cell), flush=True)
            a.out.parent.mkdir(parents=True, exist_ok=True)
            tmp = a.out.with_suffix(".tmp")
            tmp.write_text(json.dumps(results, indent=1))
            tmp.replace(a.out)


if __name__ == "__main__":
    main()
