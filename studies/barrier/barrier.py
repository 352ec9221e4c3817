"""The GPC through the control-barrier safety filter beside the GPC alone, on every set (2026-12-17).

``python benchmarks/barrier.py [--seeds 0,1,2] [--splits env,trajectory] [--gammas 2,4,8]
[--radii 0.4,0.5] [--select-seed 1000] [--judge-seed 2000] [--cache-dir runs/cache] [--out FILE] [OVERRIDE ...]``

For each seed and split: the pipeline's GPC (:func:`gpcjax.experiments.closed_loop.train_gpc`: first
fit, DAgger, the choice of model and gain — cached, so after the default run of a seed this refits
nothing), then that GPC alone (mean only, as the pipeline's ``closed_loop.cost_ratio_*``) and the same
GPC through :mod:`gpcjax.barrier` at every (γ, R) of the grid (offset ``l`` = ``gpc.barrier_offset``)
on the four sets of ``benchmarks/dagger_select.py``: *training*, *select*, *judge* and *held out*.
The filter's setting is chosen on *select* over all the cells at once (one setting for every seed and
split: fewest collisions summed, then the lowest median of the medians) and compared with the GPC alone
on *judge*; held out is reported only. The GPC itself is the pipeline's: the filter chooses nothing of
it. Cells: GPC / MPC total-cost ratio median / p90 / collisions. Writes ``--out`` (default
``benchmarks/results/barrier.md``) after each seed and split.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

import gpcjax  # noqa: F401  (float64)
from gpcjax import barrier, gpc
from gpcjax.experiments import closed_loop, pipeline

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dagger_select import RESULTS, SETS, cell, four_sets, header, over_seeds_and_splits, set_arguments, sets_note  # noqa: E402

ALONE = "GPC alone"


def label(gamma: float, radius: float) -> str:
    return f"barrier γ={gamma:g} R={radius:g}"


def one(rp, split: str, grid: list[tuple[float, float]], select_seed: int, judge_seeds: tuple[int, ...]) -> dict:
    """``{set: {controller: score}}`` of the pipeline's GPC of one seed and split (:data:`SETS`), alone and
    through the filter at every (γ, R) of ``grid``."""
    ds, envs, train, sets = four_sets(rp, split, select_seed, judge_seeds)
    gp_params = replace(rp.gpc, split=split)
    model, metrics = closed_loop.train_gpc(
        rp, ds, envs, train, rp.gp, rp.features, gp_params, pipeline.dataset_spec(rp).key, log=lambda *a: None
    )
    ctrl = closed_loop.make_controller(rp, model, rp.features, gp_params)
    policies = {ALONE: None}
    for gamma, radius in grid:
        bp = closed_loop.barrier_params(rp, replace(gp_params, barrier_gamma=gamma, barrier_radius=radius))
        policies[label(gamma, radius)] = barrier.filtered_policy(gpc.gpc_policy(False), rp.robot, bp, ctrl.tau_max)
    out = {s: {k: closed_loop.gpc_alone_score(rp, ctrl, sets[s], pol) for k, pol in policies.items()} for s in SETS}
    out["model"] = (metrics.get("dagger_selected"), metrics.get("gain"))
    print(f"seed {rp.seed} {split}: model {out['model'][0]}, gain {out['model'][1]}", flush=True)
    for k in policies:
        print("  " + k + ": " + "; ".join(f"{s} {cell(out[s][k])}" for s in SETS), flush=True)
    return out


def summary(results: dict, s: str, k: str) -> tuple[int, float, float]:
    """Collisions summed over the cells, the median of their medians and of their p90s, on set ``s``."""
    sc = [r[s][k] for r in results.values()]
    return (
        sum(x["collisions"] for x in sc),
        float(np.median([x["cost_ratio_median"] for x in sc])),
        float(np.median([x["cost_ratio_p90"] for x in sc])),
    )


def tables(results: dict, head: list[str]) -> list[str]:
    keys = list(next(iter(results.values()))[SETS[0]])
    lines = [*head, ""]
    for s in SETS:
        lines += [f"## {s}", "", "| seed | split | model, gain | " + " | ".join(keys) + " |"]
        lines.append("|---" * (3 + len(keys)) + "|")
        for (seed, split), r in results.items():
            m = r["model"]
            lines.append(f"| {seed} | {split} | {m[0]}, {m[1]} | " + " | ".join(cell(r[s][k]) for k in keys) + " |")
        lines.append("")
    lines += [f"## Over the {len(results)} seed × split cells", ""]
    lines += ["| controller | " + " | ".join(f"{s}: collisions, mom (median p90)" for s in SETS) + " |"]
    lines.append("|---" * (1 + len(SETS)) + "|")
    for k in keys:
        cells = []
        for s in SETS:
            c, mom, p90 = summary(results, s, k)
            cells.append(f"{c}, {mom:.3f} ({p90:.2f})")
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    filt = [k for k in keys if k != ALONE]
    pick = min(filt, key=lambda k: summary(results, "select", k)[:2])
    (cp, mp, pp), (ca, ma, pa) = summary(results, "judge", pick), summary(results, "judge", ALONE)
    lines += [
        "",
        f"Chosen on *select* (fewest collisions, then the lowest median of medians): **{pick}**. On *judge*: "
        f"{cp} collisions, mom {mp:.3f} (median p90 {pp:.2f}) against the GPC alone's {ca}, {ma:.3f} ({pa:.2f}).",
    ]
    return lines


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    set_arguments(ap, RESULTS / "barrier.md")
    ap.add_argument("--gammas", default="2,4,8", help="the filter's γ (1/s), comma-separated")
    ap.add_argument("--radii", default="0.4,0.5", help="the filter's R (m), comma-separated")
    a = ap.parse_args(argv)
    grid = [(float(g), float(r)) for g in a.gammas.split(",") for r in a.radii.split(",")]
    note = "Cells: GPC / MPC total-cost ratio median / p90 / collisions. " + sets_note(a)
    head = header("barrier.py", "The GPC through the barrier filter, beside the GPC alone", note, argv)
    over_seeds_and_splits(
        a, lambda rp, split: one(rp, split, grid, a.select_seed, a.judge_seed), lambda results: tables(results, head)
    )


if __name__ == "__main__":
    main()
