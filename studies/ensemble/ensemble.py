"""The GPC as the average of several DAgger models (2026-12-17).

``python benchmarks/ensemble.py [--seeds 0,1,2] [--splits env,trajectory] [--members 2,3,4]
[--also 1,2,3,4] [--gains 1.0,1.1,...] [--rounds 4] [--select-seed 1000] [--judge-seed 2000]
[--cache-dir runs/cache] [--out FILE] [OVERRIDE ...]``

DAgger's guarantee (Ross, Gordon & Bagnell 2011) is for the *mixture* of its policies, not for its
last one, and which of the later models collides on an independent set is close to a draw
(``benchmarks/results/choice.md``). Here the GPC's torque is ``clip(g · mean_i μ_i)``, the mean of
the GP means of the DAgger models ``--members`` (0 = the first fit, r = after round r), its gain
``g`` of ``--gains`` chosen on *select* as the pipeline chooses its gain
(:func:`gpcjax.experiments.closed_loop.selection_key`). Beside it, in the same run: the average of the
models ``--also`` (reported) and the pipeline's own choice (the model at gain 1 on select, then its
gain), which must reproduce ``benchmarks/results/gain.md``. Sets as in ``benchmarks/dagger_select.py``:
*select* / *judge* validation environments, held out reported only. Cells: GPC alone / MPC total-cost
ratio median / p90 / collisions. Writes ``--out`` (default ``benchmarks/results/ensemble.md``) after
each seed and split.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import gpcjax  # noqa: F401  (float64)
from gpcjax import controller, features
from gpcjax.experiments import closed_loop
from gpcjax.gp import fit as gpfit
from gpcjax.sim import Policy

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dagger_select import cell, dagger_sequence, four_sets, header, over_seeds_and_splits, set_arguments  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
SCORED = ("select", "judge", "held out")


def _average_apply(cs: tuple[controller.Controller, ...], state, obs):
    f = features.features(cs[0].spec, obs.x, obs.ref, obs.obstacle)
    mu = sum(controller.predict(c, f, False)[0] for c in cs) / len(cs)
    return jnp.clip(mu, -cs[0].tau_max, cs[0].tau_max), state, {}


AVERAGE = Policy(init=lambda params, obs: (), apply=_average_apply)


def best(rows: list[dict], on: str = "select") -> dict:
    """The row :func:`gpcjax.experiments.closed_loop.selection_key` ranks first on ``on`` (earliest on a tie)."""
    return min(rows, key=lambda r: closed_loop.selection_key(r[on]))


def one(rp, split: str, a: argparse.Namespace) -> dict:
    """The pipeline's choice and each average's chosen gain, scored on :data:`SCORED`, for one seed and split."""
    gains = [float(g) for g in a.gains.split(",")]
    ds, _, train, sets = four_sets(rp, split, a.select_seed, a.judge_seed)
    feat = rp.features
    models = [m for m, _, _, _ in dagger_sequence(rp, ds, train, sets, a.rounds)]

    def ctrl(m, g):
        return closed_loop.make_controller(rp, gpfit.with_output_gain(m, g), feat)

    def scores(params, policy=None, on=SCORED):
        return {s: closed_loop.gpc_alone_score(rp, params, sets[s], policy, feat) for s in on}

    out = {}
    # the pipeline's rule: the model at gain 1 on select, then its gain on select
    at1 = [{"model": i, **scores(ctrl(m, 1.0), on=("select",))} for i, m in enumerate(models)]
    c = best(at1)["model"]
    rows = [{"gain": g, **scores(ctrl(models[c], g))} for g in gains]
    out["pipeline"] = {"members": f"model {c}", **best(rows)}
    for name, members in (("average", a.members), ("also", a.also)):
        idx = [int(i) for i in members.split(",")]
        rows = []
        for g in gains:
            rows.append({"gain": g, **scores(tuple(ctrl(models[i], g) for i in idx), AVERAGE)})
            print(f"seed {rp.seed} {split} mean of {idx} gain {g:g}: " + ", ".join(cell(rows[-1][s]) for s in SCORED))
        out[name] = {"members": "mean of " + "+".join(map(str, idx)), **best(rows)}
    for k, r in out.items():
        print(
            f"seed {rp.seed} {split} {k} ({r['members']}, gain {r['gain']:g}): " + ", ".join(cell(r[s]) for s in SCORED)
        )
    return out


def tables(results: dict, head: list[str]) -> list[str]:
    lines = [
        *head,
        "",
        "| seed | split | GPC | chosen gain | " + " | ".join(SCORED) + " |",
        "|---|---|---|---|---|---|---|",
    ]
    for (seed, split), out in results.items():
        for r in out.values():
            lines.append(
                f"| {seed} | {split} | {r['members']} | {r['gain']:g} | "
                + " | ".join(cell(r[s]) for s in SCORED)
                + " |"
            )
    for k in ("pipeline", "average", "also"):
        tot = [sum(o[k][s]["collisions"] for o in results.values()) for s in SCORED]
        mom = [np.median([o[k][s]["cost_ratio_median"] for o in results.values()]) for s in SCORED]
        p90 = [np.median([o[k][s]["cost_ratio_p90"] for o in results.values()]) for s in SCORED]
        lines.append(
            f"| all | | {k} | | "
            + " | ".join(f"{t} coll., median of medians {m:.4f}, median p90 {p:.2f}" for t, m, p in zip(tot, mom, p90))
            + " |"
        )
    return lines


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    set_arguments(ap, RESULTS / "ensemble.md")
    ap.add_argument("--members", default="2,3,4")
    ap.add_argument("--also", default="1,2,3,4")
    ap.add_argument("--gains", default="1.0,1.1,1.2,1.3,1.4,1.5")
    ap.add_argument("--rounds", type=int, default=4)
    a = ap.parse_args(argv)
    note = (
        "Cells: GPC alone / MPC total-cost ratio median / p90 / collisions. The gain of each GPC chosen on *select* "
        "(fewest collisions, then median); *pipeline*: the model the pipeline picks (at gain 1 on select), then its "
        "gain."
    )
    head = header("ensemble.py", "The GPC as the average of DAgger models", note, argv)
    over_seeds_and_splits(a, lambda rp, split: one(rp, split, a), lambda results: tables(results, head))


if __name__ == "__main__":
    main()
