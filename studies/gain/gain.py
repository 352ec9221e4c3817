"""How strongly should the GPC act? An output gain on DAgger's GP, chosen on validation environments.

``python benchmarks/gain.py [--seeds 0,1,2] [--splits env,trajectory] [--gains 1.0,1.1,...]
[--select-seed 1000] [--judge-seed 2000] [--cache-dir runs/cache] [--out FILE] [OVERRIDE ...]``

For each seed and split: the pipeline's GP (:func:`gpcjax.experiments.closed_loop.train_gpc` with
``gpc.gains=[1.0]``: the first fit, DAgger and its choice, cached, so a default run's models are
reused) and the GPC alone ``clip(g · μ)`` (:func:`gpcjax.gp.fit.with_output_gain`) for every gain
``g`` on the four sets of ``benchmarks/dagger_select.py`` — the training environments, *select*
(what ``gpc.gains`` chooses on), *judge* (an independent set of the same kind, where the rule
"choose on select" is compared with ``g = 1``) and the held-out environments (reported only).

Why: the GPC's excess cost over the MPC sits in the return to the reference after the encounter
(the MPC is already turning back at the closest approach, the GPC about one step to a second
later), and a GPC that acts more strongly returns sooner. Writes ``--out`` (default
``benchmarks/results/gain.md``) after each seed and split.

``--return-gains G1,G2,...``: a gain by phase instead (:data:`PHASE_POLICY`): ``clip(g μ)`` with
``g = g_a + (g_s − g_a) w``, ``w = clip(1/2 + v_rad / (2 v₀), 0, 1)`` where ``v_rad`` is the rate at
which robot and obstacle separate (m/s, > 0 apart; ``v₀`` = :data:`V0`): ``g_a`` of ``--gains`` on the
approach, ``g_s`` of ``--return-gains`` on the return, every pair. ``g_a = g_s`` is the plain gain.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import gpcjax  # noqa: F401  (float64)
from gpcjax import controller, features
from gpcjax.experiments import closed_loop, pipeline
from gpcjax.gp import fit as gpfit
from gpcjax.sim import Policy

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dagger_select import SETS, cell, four_sets, header, over_seeds_and_splits, set_arguments, sets_note  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


V0 = 0.2  # m/s: the separation rate over which the phase gain turns from g_a to g_s


def _phase_apply(p, state, obs):
    c, ga, gs = p
    mean, _ = controller.predict(c, features.features(c.spec, obs.x, obs.ref, obs.obstacle), False)
    d = obs.x[:2] - obs.obstacle[:2]
    v_rad = jnp.dot(d, obs.x[5:7] - obs.obstacle[2:4]) / jnp.maximum(jnp.linalg.norm(d), 1e-9)
    w = jnp.clip(0.5 + v_rad / (2 * V0), 0.0, 1.0)
    return jnp.clip((ga + (gs - ga) * w) * mean, -c.tau_max, c.tau_max), state, {}


PHASE_POLICY = Policy(init=lambda p, obs: (), apply=_phase_apply)
"""The GPC alone with a gain by phase; params ``(controller, g_a, g_s)``."""


def one(rp, split: str, gains: list[float], return_gains: list[float] | None, select_seed: int, judge_seed: int):
    """Scores of the GPC alone at each gain (or ``(g_a, g_s)`` pair) on the four sets (:data:`SETS`), one
    seed and split. Rows: ``gain`` (its label), ``reference`` (gain 1 everywhere), one score per set."""
    ds, envs, train, sets = four_sets(rp, split, select_seed, judge_seed)
    key = pipeline.dataset_spec(rp).key
    model, _ = closed_loop.train_gpc(rp, ds, envs, train, rp.gp, rp.features, rp.gpc, key)
    if return_gains is None:
        candidates = [
            (f"{g:g}", g == 1.0, closed_loop.make_controller(rp, gpfit.with_output_gain(model, g), rp.features), None)
            for g in gains
        ]
    else:
        ctrl = closed_loop.make_controller(rp, model, rp.features)
        candidates = [
            (f"{ga:g}/{gs:g}", ga == gs == 1.0, (ctrl, jnp.asarray(ga), jnp.asarray(gs)), PHASE_POLICY)
            for ga in gains
            for gs in return_gains
        ]
    rows = []
    for label, ref, params, policy in candidates:
        scores = {s: closed_loop.gpc_alone_score(rp, params, sets[s], policy, rp.features) for s in SETS}
        rows.append({"gain": label, "reference": ref, **scores})
        print(f"seed {rp.seed} {split} gain {label}: " + ", ".join(f"{s} {cell(scores[s])}" for s in SETS), flush=True)
    return rows


def tables(results: dict, head: list[str]) -> list[str]:
    lines = [*head, "", "## Every gain", "", "| seed | split | gain | " + " | ".join(SETS) + " |"]
    lines.append("|---|---|---|" + "---|" * len(SETS))
    for (seed, split), rows in results.items():
        lines += [f"| {seed} | {split} | {r['gain']} | " + " | ".join(cell(r[s]) for s in SETS) + " |" for r in rows]
    lines += [
        "",
        "## The rule against gain 1",
        "",
        "Chosen: the gain `closed_loop.chosen_model` ranks best on the *select* set (fewest collisions, then lowest "
        "median; as `gpc.gains` chooses). Sums and medians over the seeds and splits below.",
        "",
        "| seed | split | chosen gain | " + " | ".join(f"{s}: gain 1 | {s}: chosen" for s in SETS) + " |",
        "|---|---|---|" + "---|---|" * len(SETS),
    ]
    tot = {s: {"one": [0, []], "chosen": [0, []]} for s in SETS}
    for (seed, split), rows in results.items():
        c = closed_loop.chosen_model([r["select"] for r in rows])
        i1 = next(i for i, r in enumerate(rows) if r["reference"])
        lines.append(
            f"| {seed} | {split} | {rows[c]['gain']} | "
            + " | ".join(f"{cell(rows[i1][s])} | {cell(rows[c][s])}" for s in SETS)
            + " |"
        )
        for s in SETS:
            for k, i in (("one", i1), ("chosen", c)):
                tot[s][k][0] += rows[i][s]["collisions"]
                tot[s][k][1].append(rows[i][s]["cost_ratio_median"])
    if results:
        lines.append(
            "| all | | | "
            + " | ".join(
                f"{tot[s][k][0]} coll., median of medians {np.median(tot[s][k][1]):.3f}"
                for s in SETS
                for k in ("one", "chosen")
            )
            + " |"
        )
    return lines


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    set_arguments(ap, RESULTS / "gain.md")
    ap.add_argument("--gains", default="1.0,1.1,1.2,1.3,1.4,1.5,1.7")
    ap.add_argument("--return-gains", default=None, help="a gain by phase: these on the return, --gains before")
    a = ap.parse_args(argv)
    gains = [float(g) for g in a.gains.split(",")]
    return_gains = None if a.return_gains is None else [float(g) for g in a.return_gains.split(",")]
    if 1.0 not in gains or (return_gains is not None and 1.0 not in return_gains):
        raise SystemExit("--gains, --return-gains: include 1.0 (the reference)")
    note = (
        "Cells: GPC alone `clip(g μ)` / MPC total-cost ratio median / p90 / collisions"
        + ("" if return_gains is None else " (gain g_a/g_s: g_a on the approach, g_s on the return)")
        + ". "
        + sets_note(a)
        + " The GP: the pipeline's (first fit, DAgger, its choice), with `gpc.gains=[1.0]`."
    )
    head = header("gain.py", "The GPC's output gain", note, argv)
    over_seeds_and_splits(
        a,
        lambda rp, split: one(rp, split, gains, return_gains, a.select_seed, a.judge_seed),
        lambda results: tables(results, head),
        extra=("gpc.gains=[1.0]",),
    )


if __name__ == "__main__":
    main()
