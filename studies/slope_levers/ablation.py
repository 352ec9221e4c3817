"""The ablation's own arms (RULE.md): the paper's GPC, and the default's and the paper's GPC through the
safety filter, per seed and split; the levers' scores come from their studies (``table.py``).

    python studies/slope_levers/ablation.py --out studies/slope_levers/scores.json [--seeds 0,1,2]

Resumes: a scored cell is kept.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from pathlib import Path

import numpy as np

import gpcjax  # noqa: F401  (float64)
from gpcjax import dataset
from gpcjax.cli import composed, enable_compilation_cache
from gpcjax.config import parse
from gpcjax.experiments import loops, training
from gpcjax.experiments.stages import build_envs, dataset_spec
from gpcjax.gp import checkpoint

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "studies" / "fast_dagger"))
from score import save_results, score, score_sets, summary_scores  # noqa: E402  (the studies' scorers)

SPLITS = ("env", "trajectory")
MODELS = ROOT / "runs" / "study_models"  # the deployed default models (closed-loop refinement study)


def _paper_overrides() -> list[str]:
    spec = importlib.util.spec_from_file_location("ablation_bench", ROOT / "benchmarks" / "ablation.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return list(mod.ROWS["paper"])


def all_loops(rp, model, train_costs, val: training.Validation) -> dict:
    """On ``val``: the GPC alone, through the safety filter (``filter_active``: the share of steps
    it changed the torque) and under the paper's supervisor (median, collisions, GPC share)."""
    runs = loops.closed_loops(rp, model, train_costs, val.envs, rp.features, rp.gpc, lookahead=False)
    sup = loops.versus_mpc(runs["sup"], val.mpc_total_cost)
    return {
        "gpc": summary_scores(runs["gpc"], val),
        "filter": {**summary_scores(runs["bar"], val), "filter_active": float(np.mean(runs["bar_active"]))},
        "supervisor": {
            "median": sup["cost_ratio_median"],
            "collisions": sup["collisions"],
            "share": float(np.mean(runs["share"])),
        },
    }


def model_of(rp, ds, envs, train, spec, path: Path | None):
    if path is not None and path.exists():
        return checkpoint.restore(path)[0]
    return training.train_gpc(rp, ds, envs, train, rp.gp, rp.features, rp.gpc, spec.key, log=lambda *_: None)[0]


def one(rp_default, rp_paper, split: str, judge_seed: int) -> dict:
    t0 = time.perf_counter()
    out = {}
    for arm, rp in (("default", rp_default), ("paper", rp_paper)):
        envs = build_envs(rp)
        spec = dataset_spec(rp)
        ds = dataset.generate(spec, rp.cache_dir / "datasets", progress=False)
        train, test = training.split_rows(ds, rp.scenario, split, rp.gpc.test_fraction, rp.seed)
        path = MODELS / f"seed{rp.seed}_{split}" if arm == "default" else None
        model = model_of(rp, ds, envs, train, spec, path)
        sets = score_sets(rp, ds, envs, train, test, judge_seed)
        res = {"select": score(rp, loops.make_controller(rp, model, rp.features), sets["select"])}
        for name in ("held out", "judge"):
            loops_ = all_loops(rp, model, ds.cost[train], sets[name])
            res[name] = loops_["gpc"]
            res[f"filter {name}"] = loops_["filter"]
            res[f"supervisor {name}"] = loops_["supervisor"]
        out[arm] = res
    out["seconds"] = time.perf_counter() - t0
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--judge-seed", type=int, default=2000)
    ap.add_argument("--cache-dir", default="runs/cache")
    a = ap.parse_args()
    cache = Path(a.cache_dir).resolve()
    enable_compilation_cache(cache / "jax")
    paper = _paper_overrides()
    results = json.loads(a.out.read_text()) if a.out.exists() else {"paper_overrides": paper, "cells": {}}
    for seed in (int(s) for s in a.seeds.split(",")):
        for split in SPLITS:
            key = f"{seed}/{split}"
            if key in results["cells"]:
                continue
            rp_d = parse(composed(f"seed={seed}", f"cache_dir={cache}"))
            rp_p = parse(composed(f"seed={seed}", f"cache_dir={cache}", *paper))
            results["cells"][key] = cell = one(rp_d, rp_p, split, a.judge_seed)
            print(key, json.dumps(cell), flush=True)
            save_results(a.out, results)


if __name__ == "__main__":
    main()
