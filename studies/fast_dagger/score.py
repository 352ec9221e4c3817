"""The GPC alone of one configuration on the held-out, select and judge sets, per seed and split.

``python studies/fast_dagger/score.py --out FILE.json [--seeds 0,1,2] [--judge-seed 2000]
[--cache-dir runs/cache] [OVERRIDE ...]``

For each seed and split the pipeline's own training (:func:`gpcjax.experiments.training.train_gpc`:
first fit, DAgger, the validation choice and the output gain) is run with the GP cache of
``--cache-dir``, so after the default runs (``python -m gpcjax seed=k OVERRIDE...``) it only loads
their models. The chosen GPC then drives alone, mean only, on

* *held out*: the split's test environments (the run's ``closed_loop`` figures; recomputed here as a check),
* *select*: the training pairs in ``scenarios.modified(seed=gpc.validation_seed)`` (what the run chose on),
* *judge*: the same in ``scenarios.modified(seed=--judge-seed)`` (no choice looks at it).

Each cell: the GPC/MPC total-cost ratio median and p90, collisions and the closest robot–obstacle
distance (min, 10th percentile over environments). Runs from the checkout whose package is imported
first (``PYTHONPATH=<worktree>`` scores an older commit's models from its cache).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import gpcjax  # noqa: F401  (float64)
from gpcjax import dataset, gpc, scenarios, sim
from gpcjax.cli import composed, enable_compilation_cache
from gpcjax.config import parse
from gpcjax.experiments import loops, training
from gpcjax.experiments.stages import build_envs, dataset_spec

SPLITS = ("env", "trajectory")


def summary_scores(summ: dict, val: training.Validation) -> dict:
    """A closed loop's per-environment summary (:func:`gpcjax.sim.summarize`) against the MPC on ``val``:
    ratio median / p90, collisions, closest distances."""
    s = loops.versus_mpc(summ, val.mpc_total_cost)
    closest = np.asarray(summ["min_obstacle_distance"])
    return {
        "envs": int(val.envs.n_envs),
        "cost_ratio_median": float(s["cost_ratio_median"]),
        "cost_ratio_p90": float(s["cost_ratio_p90"]),
        "collisions": int(s["collisions"]),
        "closest_min": float(closest.min()),
        "closest_p10": float(np.quantile(closest, 0.1)),
    }


def score(rp, ctrl, val: training.Validation) -> dict:
    """The GPC ``ctrl`` alone on ``val`` (:func:`summary_scores`)."""
    spm = loops.sim_params(rp, ctrl.spec)
    rec = sim.rollout(gpc.gpc_policy(False), ctrl, val.envs, rp.robot, rp.cost, spm)
    return summary_scores(sim.summarize(rec, rp.scenario.collision_radius), val)


def score_sets(rp, ds, envs, train, test, judge_seed: int) -> dict[str, training.Validation]:
    """The three sets every study scores on: *held out* (the split's test environments), *select* and *judge*."""
    return {
        "held out": training.Validation(scenarios.take(envs, test), ds.total_cost[test]),
        "select": training.validation_set(rp, ds, train, rp.gpc.validation_seed, log=lambda *_: None),
        "judge": training.validation_set(rp, ds, train, judge_seed, log=lambda *_: None),
    }


def save_results(path: Path, results: dict) -> None:
    """``results`` as JSON at ``path``, written to a temporary name and renamed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(results, indent=1))
    tmp.replace(path)


def supervisor(rp, model, train_costs, val: training.Validation) -> dict:
    """The paper's supervisor with ``model``'s GPC on ``val``: median cost ratio, collisions, GPC share
    (``train_costs``: the MPC's training running costs, its threshold's statistics)."""
    runs = loops.closed_loops(rp, model, train_costs, val.envs, rp.features, rp.gpc, lookahead=False, filtered=False)
    s = loops.versus_mpc(runs["sup"], val.mpc_total_cost)
    return {"median": s["cost_ratio_median"], "collisions": s["collisions"], "share": float(np.mean(runs["share"]))}


def one(rp, split: str, judge_seed: int) -> dict:
    envs = build_envs(rp)
    spec = dataset_spec(rp)
    ds = dataset.generate(spec, rp.cache_dir / "datasets", progress=False)
    train, test = training.split_rows(ds, rp.scenario, split, rp.gpc.test_fraction, rp.seed)
    model, metrics = training.train_gpc(rp, ds, envs, train, rp.gp, rp.features, rp.gpc, spec.key, log=lambda *_: None)
    ctrl = loops.make_controller(rp, model, rp.features)
    sets = score_sets(rp, ds, envs, train, test, judge_seed)
    out = {name: score(rp, ctrl, val) for name, val in sets.items()}
    out["dagger_selected"] = metrics.get("dagger_selected")
    out["gain"] = metrics.get("gain")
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
            cell = one(rp, split, a.judge_seed)
            results["cells"][f"{seed}/{split}"] = cell
            print(seed, split, json.dumps(cell), flush=True)
            save_results(a.out, results)


if __name__ == "__main__":
    main()
