"""Which (DAgger model, output gain) should drive, chosen on how many validation environments?

``python benchmarks/choice.py [--seeds 0,1,2] [--splits env,trajectory] [--gains 1.0,1.1,...]
[--select-seed 1000] [--select2-seed 3000] [--judge-seed 2000] [--rounds 4] [--cache-dir runs/cache]
[--out FILE] [OVERRIDE ...]``

For each seed and split: the pipeline's first fit and DAgger rounds
(:func:`gpcjax.experiments.closed_loop.dagger_iterates`, the same code as ``python -m gpcjax``) and every
(model, gain) pair (``clip(g · μ)``, :func:`gpcjax.gp.fit.with_output_gain`) as the GPC alone on

* **select**: the validation environments of ``gpc.validation_seed`` (what the pipeline chooses on);
* **pooled**: select together with a second set of the same kind (``--select2-seed``): 144 environments
  instead of 72, since the collision counts a choice ranks by are small and noisy;
* **judge**: an independent third set (``--judge-seed``), where the rules are compared;
* the held-out environments (reported only).

Rules, each choosing by :func:`gpcjax.experiments.closed_loop.selection_key` (fewest collisions, then
lowest median ratio; the earliest on a tie): ``sequential/select`` — the pipeline's today: the model at
gain 1 on select, then its gain on select; ``sequential/pooled`` — the same on the pooled set;
``joint/select`` and ``joint/pooled`` — the best of every (model, gain) pair at once. Writes ``--out``
(default ``benchmarks/results/choice.md``) after each seed and split.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import gpcjax  # noqa: F401  (float64)
from gpcjax.experiments import closed_loop
from gpcjax.gp import fit as gpfit

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dagger_select import (  # noqa: E402
    cell,
    dagger_sequence,
    four_sets,
    header,
    over_seeds_and_splits,
    pooled,
    set_arguments,
)

RESULTS = Path(__file__).resolve().parent / "results"
SETS = ("select", "pooled", "judge", "held out")
RULES = ("sequential/select", "sequential/pooled", "joint/select", "joint/pooled")


def one(rp, split: str, gains: list[float], rounds: int, seeds: tuple[int, int, tuple[int, ...]]) -> list[dict]:
    """Scores of every (model, gain) pair on :data:`SETS`, one seed and split."""
    select_seed, select2_seed, judge_seeds = seeds
    ds, _, train, four = four_sets(rp, split, select_seed, judge_seeds)
    second = closed_loop.validation_set(rp, ds, train, select2_seed)
    sets = {"select": four["select"], "pooled": pooled(four["select"], second), "judge": four["judge"]}
    sets["held out"] = four["held out"]
    feat = rp.features
    rows = []
    for i, (m, _, _, _) in enumerate(dagger_sequence(rp, ds, train, four, rounds)):
        for g in gains:
            ctrl = closed_loop.make_controller(rp, gpfit.with_output_gain(m, g), feat)
            row = {"model": i, "gain": g, **{s: closed_loop.gpc_alone_score(rp, ctrl, sets[s]) for s in SETS}}
            print(f"seed {rp.seed} {split} model {i} gain {g:g}: " + ", ".join(f"{s} {cell(row[s])}" for s in SETS))
            rows.append(row)
    return rows


def choose(rows: list[dict], rule: str) -> dict:
    """The row ``rule`` (:data:`RULES`) takes."""
    how, on = rule.split("/")
    best = lambda rs: min(rs, key=lambda r: closed_loop.selection_key(r[on]))  # noqa: E731  (earliest on a tie)
    if how == "joint":
        return best(rows)
    model = best([r for r in rows if r["gain"] == 1.0])["model"]
    return best([r for r in rows if r["model"] == model])


def tables(results: dict, head: list[str]) -> list[str]:
    lines = [*head, "", "## Every (model, gain)", "", "| seed | split | model | gain | " + " | ".join(SETS) + " |"]
    lines.append("|---|---|---|---|" + "---|" * len(SETS))
    for (seed, split), rows in results.items():
        lines += [
            f"| {seed} | {split} | {r['model']} | {r['gain']:g} | " + " | ".join(cell(r[s]) for s in SETS) + " |"
            for r in rows
        ]
    lines += ["", "## The rules on the judge set", "", "| seed | split | " + " | ".join(RULES) + " |"]
    lines.append("|---|---|" + "---|" * len(RULES))
    tot = {k: [0, [], [], []] for k in RULES}
    for (seed, split), rows in results.items():
        picks = {k: choose(rows, k) for k in RULES}
        lines.append(
            f"| {seed} | {split} | "
            + " | ".join(f"model {p['model']} gain {p['gain']:g}: {cell(p['judge'])}" for p in picks.values())
            + " |"
        )
        for k, p in picks.items():
            tot[k][0] += p["judge"]["collisions"]
            tot[k][1].append(p["judge"]["cost_ratio_median"])
            tot[k][2].append(p["judge"]["cost_ratio_p90"])
            tot[k][3].append(p["held out"])
    if results:
        lines.append(
            "| all | | "
            + " | ".join(
                f"{t[0]} coll., median of medians {np.median(t[1]):.3f}, median p90 {np.median(t[2]):.2f}"
                for t in tot.values()
            )
            + " |"
        )
        lines += ["", "Held out (reported only, the rules' picks):", ""]
        lines += [f"- {k}: " + "; ".join(cell(h) for h in t[3]) for k, t in tot.items()]
    return lines


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    set_arguments(ap, RESULTS / "choice.md")
    ap.add_argument("--select2-seed", type=int, default=3000)
    ap.add_argument("--gains", default="1.0,1.1,1.2,1.3,1.4,1.5")
    ap.add_argument("--rounds", type=int, default=4)
    a = ap.parse_args(argv)
    gains = [float(g) for g in a.gains.split(",")]
    if 1.0 not in gains:
        raise SystemExit("--gains: include 1.0 (the sequential rules choose the model at gain 1)")
    seeds = (a.select_seed, a.select2_seed, a.judge_seed)
    flat = (a.select_seed, a.select2_seed, *a.judge_seed)
    if len(set(flat)) < len(flat):
        raise SystemExit(f"--select-seed, --select2-seed, --judge-seed: different seeds, got {flat}")
    note = (
        "Cells: GPC alone `clip(g μ)` / MPC total-cost ratio median / p90 / collisions. "
        f"Sets: *select* = the training pairs in the modified scenario (seed {a.select_seed}); *pooled* = select "
        f"and a second such set (seed {a.select2_seed}), 144 environments; *judge* = a third "
        f"(seed {'+'.join(map(str, a.judge_seed))}); "
        "*held out* = the split's test environments (reported only)."
    )
    head = header("choice.py", "Choosing the GPC's (DAgger model, gain)", note, argv)
    over_seeds_and_splits(
        a,
        lambda rp, split: one(rp, split, gains, a.rounds, seeds),
        lambda results: tables(results, head),
        extra=("gpc.gains=[1.0]",),
    )


if __name__ == "__main__":
    main()
