"""Closed-loop refinement of the deployed GPC's mean weights, scored per seed and split (RULE.md).

    python studies/closed_loop_refine/study.py --out studies/closed_loop_refine/scores.json \\
        [--seeds 0,1,2] [--models runs/study_models]

For each seed and split: the default run's deployed GP (``training.train_gpc`` with the GP cache; with
``--models`` saved there on first use and loaded after, so later code changes need no refit), the
MPC's training data, ``gpcjax.refine.refine`` at ``RefineParams()``, the round chosen on *select* (by the
GPC alone: candidate 1; ``--select supervisor``: with the supervisor in view, candidate 2),
and the GPC alone of round 0 (the baseline) and of the chosen round on *held out*, *select* and
*judge*, with the paper's supervisor on held out.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import gpcjax  # noqa: F401  (float64)
from gpcjax import dataset, refine, scenarios
from gpcjax.cli import composed, enable_compilation_cache
from gpcjax.config import parse
from gpcjax.experiments import loops, training
from gpcjax.experiments.stages import build_envs, dataset_spec
from gpcjax.gp import checkpoint

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "fast_dagger"))
from score import score  # noqa: E402  (the GPC alone on a validation set: the studies' one scorer)

SPLITS = ("env", "trajectory")
N_ANCHOR = 4000


def deployed(rp, ds, envs, train, spec, split: str, models: Path | None):
    path = None if models is None else models / f"seed{rp.seed}_{split}"
    if path is not None and path.exists():
        return checkpoint.restore(path)[0]
    model, _ = training.train_gpc(rp, ds, envs, train, rp.gp, rp.features, rp.gpc, spec.key, log=lambda *_: None)
    if path is not None:
        checkpoint.save(model, path, metadata={"seed": rp.seed, "split": split})
    return model


def supervisor(rp, model, ds, train, test_envs, mpc_cost) -> dict:
    runs = loops.closed_loops(
        rp, model, ds.cost[train], test_envs, rp.features, rp.gpc, lookahead=False, filtered=False
    )
    s = loops.versus_mpc(runs["sup"], mpc_cost)
    return {"median": s["cost_ratio_median"], "collisions": s["collisions"], "share": float(np.mean(runs["share"]))}


def eligible(sup: list[dict]) -> list[int]:
    """Candidate 2's rounds: the supervisor on select no worse than with round 0 in collisions, its
    median no higher than max(1.02, round 0's) (round 0 always)."""
    cap = max(1.02, sup[0]["median"])
    return [i for i, s in enumerate(sup) if i == 0 or (s["collisions"] <= sup[0]["collisions"] and s["median"] <= cap)]


def one(rp, split: str, judge_seed: int, models: Path | None, select: str = "gpc") -> dict:
    t0 = time.perf_counter()
    envs = build_envs(rp)
    spec = dataset_spec(rp)
    ds = dataset.generate(spec, rp.cache_dir / "datasets", progress=False)
    train, test = training.split_rows(ds, rp.scenario, split, rp.gpc.test_fraction, rp.seed)
    model = deployed(rp, ds, envs, train, spec, split, models)
    ctrl = loops.make_controller(rp, model, rp.features)
    Xtr, _ = dataset.training_arrays(ds, rp.features, train)
    anchors = Xtr[np.random.default_rng(rp.seed).choice(len(Xtr), min(N_ANCHOR, len(Xtr)), replace=False)]
    spm = loops.sim_params(rp, rp.features)
    ws = refine.refine(
        ctrl, scenarios.take(envs, train), ds.x[train], ds.cost[train], anchors, rp.robot, rp.cost, spm, log=print
    )
    t_refine = time.perf_counter() - t0
    sets = {
        "held out": training.Validation(scenarios.take(envs, test), ds.total_cost[test]),
        "select": training.validation_set(rp, ds, train, rp.gpc.validation_seed, log=lambda *_: None),
        "judge": training.validation_set(rp, ds, train, judge_seed, log=lambda *_: None),
    }
    models_r = [refine.with_weights(model, w) for w in ws]
    sel = [score(rp, loops.make_controller(rp, m, rp.features), sets["select"]) for m in models_r]
    out = {"select_by_round": sel, "refine_seconds": t_refine}
    if select == "gpc":  # candidate 1: the GPC alone's ranking
        chosen = training.chosen_model(sel)
    else:  # candidate 2: of the rounds whose supervisor on select is no worse (eligible), the GPC alone's best
        val = sets["select"]
        sup = [supervisor(rp, m, ds, train, val.envs, val.mpc_total_cost) for m in models_r]
        ok = eligible(sup)
        chosen = ok[training.chosen_model([sel[i] for i in ok])]
        out.update(select_supervisor_by_round=sup, eligible=ok)
    out["chosen_round"] = chosen
    for name, r in (("baseline", 0), ("refined", chosen)):
        c = loops.make_controller(rp, models_r[r], rp.features)
        out[name] = {"select": sel[r], "held out": score(rp, c, sets["held out"]), "judge": score(rp, c, sets["judge"])}
        out[name]["supervisor"] = supervisor(rp, models_r[r], ds, train, sets["held out"].envs, ds.total_cost[test])
    out["seconds"] = time.perf_counter() - t0
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--judge-seed", type=int, default=2000)
    ap.add_argument("--cache-dir", default="runs/cache")
    ap.add_argument("--models", type=Path, default=None)
    ap.add_argument("--select", choices=("gpc", "supervisor"), default="gpc", help="candidate 1 (gpc) or 2")
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args()
    cache = Path(a.cache_dir).resolve()
    enable_compilation_cache(cache / "jax")
    results = json.loads(a.out.read_text()) if a.out.exists() else {"overrides": a.overrides, "cells": {}}
    for seed in (int(s) for s in a.seeds.split(",")):
        for split in SPLITS:
            key = f"{seed}/{split}"
            if key in results["cells"]:  # resume: a scored cell is kept
                continue
            rp = parse(composed(f"seed={seed}", f"cache_dir={cache}", *a.overrides))
            results["cells"][key] = cell = one(rp, split, a.judge_seed, a.models, a.select)
            print(key, json.dumps({k: cell[k] for k in ("chosen_round", "baseline", "refined")}), flush=True)
            a.out.parent.mkdir(parents=True, exist_ok=True)
            tmp = a.out.with_suffix(".tmp")
            tmp.write_text(json.dumps(results, indent=1))
            tmp.replace(a.out)


if __name__ == "__main__":
    main()
