"""The expert under a less steep collision term: what the MPC gives up, and how abrupt it is.

The collision cost ``J_c = Q_c / (1 + exp(k (d − r_th)))`` (``eq:jc``; the paper gives no value
for ``k``) decides how far from the obstacle the MPC starts to evade: with ``k = 20`` per metre
(the default as of 2026-12-16) the term rises within ~0.1 m of ``r_th``, so the MPC swerves late
with saturated sub-second torque pulses — the labels the GP shrinks most. For each ``k``
this generates (or reuses from the cache) the MPC data set of all 90 environments with that cost
and reports the expert's own quality: collisions, closest approach, tracking RMSE, its mean total
cost under its own cost *and* rescored under the ``k = 20`` cost (the same trajectories), and how
abrupt its torques are: the mean step change ``|Δτ|/τ_max`` and the share of saturated torques
(``|τ| ≥ 0.9 τ_max``) at encounter states (obstacle within 1.5 m) and elsewhere.

``python benchmarks/collision_steepness.py [--k 4,6,10,20]`` writes
``benchmarks/results/collision_steepness.md``; ~30 s per new data set on the 2-core CPU.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import jax
import numpy as np

import gpcjax  # noqa: F401  (float64)
from gpcjax import dataset, mpc, scenarios
from gpcjax.cost import CostParams, running_cost
from gpcjax.dynamics import DDMRParams
from gpcjax.runio import write_text

ROOT = Path(__file__).resolve().parent.parent
OUT = Path(__file__).resolve().parent / "results" / "collision_steepness.md"
NEAR = 1.5  # m: encounter states


def rescored(cp: CostParams, x: np.ndarray, ref: np.ndarray, obstacle: np.ndarray) -> np.ndarray:
    """(E,) the running cost of ``cp`` summed over the steps of states ``x`` (E, T, 10), reference
    rows ``ref`` (E, T, 8) and obstacles (E, T, 4) (a data set stores no reference row for its
    final state, so sums here leave the final state out)."""
    return np.asarray(_costs(cp, x, ref, obstacle[..., :2])).sum(axis=1)


_costs = jax.jit(jax.vmap(jax.vmap(running_cost, (None, 0, 0, 0)), (None, 0, 0, 0)))  # cp traced: one compile


def ds_rescored(ds: dataset.Dataset, cp: CostParams, rows=slice(None)) -> np.ndarray:
    """:func:`rescored` of the data set's environments ``rows``."""
    return rescored(cp, ds.x[rows], ds.ref[rows, :, 0], ds.obstacle[rows])


def expert_row(ds: dataset.Dataset, cp: CostParams, paper: CostParams, tau_max: float) -> dict:
    own = ds_rescored(ds, cp)
    if not np.allclose(own, ds.cost.sum(axis=1), rtol=1e-9):  # the rescoring reproduces the record
        raise AssertionError("rescoring under the data set's own cost does not reproduce its recorded costs")
    near = dataset.near_obstacle(ds.x, ds.obstacle, NEAR).reshape(ds.x.shape[:2])  # (E, T)
    dtau = np.abs(np.diff(ds.tau, axis=1)).max(axis=-1) / tau_max  # (E, T-1), the larger wheel's
    sat = (np.abs(ds.tau) >= 0.9 * tau_max).any(axis=-1)  # (E, T)
    return {
        "collisions": int(ds.collision.sum()),
        "closest": float(ds.min_obstacle_distance.min()),
        "rmse": float(ds.tracking_rmse.mean()),
        "own": float(own.mean()),
        "paper": float(ds_rescored(ds, paper).mean()),
        "dtau_near": float(dtau[near[:, 1:]].mean()),
        "dtau_far": float(dtau[~near[:, 1:]].mean()),
        "sat_near": float(sat[near].mean()),
        "sat_far": float(sat[~near].mean()),
        "converged": float(ds.converged.mean()),
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--k", default="4,6,10,20", help="collision steepness values, 1/m (comma list)")
    ap.add_argument("--cache", type=Path, default=ROOT / "runs" / "cache" / "datasets")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    ks = [float(k) for k in args.k.split(",")]
    if any(k <= 0 for k in ks):
        raise SystemExit(f"--k: each must be > 0, got {ks}")
    base = dataset.DatasetSpec(
        robot=DDMRParams(), scenario=scenarios.ScenarioParams(), cost=CostParams(), mpc=mpc.MPCParams()
    )
    paper = base.cost._replace(k=20.0)
    rows = []
    for k in ks:
        spec = replace(base, cost=base.cost._replace(k=k))
        ds = dataset.generate(spec, args.cache)
        r = expert_row(ds, spec.cost, paper, spec.mpc.tau_max)
        rows.append((k, spec.key, r))
        print(f"k = {k:g}: {r}", flush=True)
    lines = [
        "# The expert under a less steep collision term (`benchmarks/collision_steepness.py`)",
        "",
        f"`python benchmarks/collision_steepness.py --k {args.k}` on this 2-core CPU: the default MPC "
        f"({base.mpc.solver}, horizon {base.mpc.horizon}, {base.mpc.iters} iterations) in all 90 environments "
        f"with the collision cost's steepness k (1/m; Q_c = {base.cost.q_c:g}, r_th = {base.cost.r_th:g} m). "
        "Total costs: the mean over the environments of the running cost summed over the 400 decision steps, "
        "under the data set's own cost and rescored under the k = 20 cost (the same trajectories). |Δτ|: the mean "
        f"step change of the larger wheel's torque / τ_max; saturated: |τ| ≥ 0.9 τ_max; encounter: obstacle within "
        f"{NEAR:g} m.",
        "",
        "| k | data set | collisions | closest (m) | tracking RMSE (m) | total cost (own) | total cost (k = 20) "
        "| |Δτ| encounter / elsewhere | saturated encounter / elsewhere | converged |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for k, key, r in rows:
        lines.append(
            f"| {k:g} | {key} | {r['collisions']} | {r['closest']:.3f} | {r['rmse']:.3f} | {r['own']:.1f} | "
            f"{r['paper']:.1f} | {r['dtau_near']:.3f} / {r['dtau_far']:.3f} | {r['sat_near']:.3f} / "
            f"{r['sat_far']:.3f} | {r['converged']:.3f} |"
        )
    write_text(args.out, "\n".join(lines) + "\n")
    print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
