"""MPC benchmark: batched solves against scipy SLSQP (the paper's solver) in the same run.

Writes ``benchmarks/results/mpc.md`` (and prints it):

1. the full default 90-environment data set generated from scratch: wall time, compile time
   apart, per-step batched solve time (median over steps);
2. OCP instances met by the default closed-loop MPC (all 90 environments at several steps,
   each with the warm start it had): every solver batched over the 90 environments of a step
   vs SLSQP with exact JAX gradients (ftol 1e-12) from the same warm start on a subset; time
   per problem, throughput ratio, cost ratio, share within 1 %.

Usage: ``python benchmarks/mpc.py [--slsqp 60] [--quick]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

import gpcjax
from gpcjax import dataset, mpc, scenarios, sim, slsqp
from gpcjax.cost import CostParams
from gpcjax.robot import ddmr

OUT = Path(__file__).resolve().parent / "results"

SOLVER_SETTINGS = [
    ("gauss_newton", 3),
    ("gauss_newton", 4),
    ("gauss_newton", 8),
    ("gauss_newton", 20),
    ("newton", 8),
    ("pgd", 200),
    ("lbfgsb", 100),
    ("adam", 300),
]


def median_time(fn, *args, repeat: int = 5) -> float:
    jax.block_until_ready(fn(*args))  # compile / warm up
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def main() -> None:
    gpcjax.setup()  # the CLI's process settings: devices per core, BLAS threads, inline dispatch
    ap = argparse.ArgumentParser()
    ap.add_argument("--slsqp", type=int, default=60, help="instances solved by SLSQP (at least one per step sampled)")
    ap.add_argument("--quick", action="store_true", help="skip the full data-set generation")
    ap.add_argument("--solvers", default="", help="comma list of solver:iters to run (default: all)")
    args = ap.parse_args()
    robot, cp, mp = ddmr(), CostParams(), mpc.MPCParams()
    sp = scenarios.ScenarioParams()
    lines = [
        f"# MPC benchmark ({time.strftime('%Y-%m-%d %H:%M')}, {jax.devices()[0].platform}, "
        f"{jax.device_count()} device(s))",
        "",
    ]
    lines += [
        f"Default MPC: solver `{mp.solver}`, horizon {mp.horizon}, iters {mp.iters}, dt {mp.dt}, "
        f"tau_max {mp.tau_max}; 90 environments x {sp.n_steps} steps.",
        "",
    ]

    # 1. full data set from scratch
    if not args.quick:
        spec = dataset.DatasetSpec(robot=robot, scenario=sp, cost=cp, mpc=mp)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            ds = dataset.generate(spec, Path(tmp), chunk_steps=50, progress=True)
            wall = time.perf_counter() - t0
            man = dataset.manifest(Path(tmp) / spec.key)
        lines += [
            "## Full default data set",
            "",
            "| quantity | value |",
            "|---|---|",
            f"| wall time, scenario build + compile + solve (s) | {wall:.1f} |",
            f"| of which compile (s) | {man['compile_seconds_this_run']:.1f} |",
            f"| solve time, all chunks (s) | {man['compute_seconds_this_run']:.1f} |",
            f"| batched step, 90 envs, median (ms) | {np.median(ds.solve_ms):.1f} |",
            f"| per problem (ms) | {np.median(ds.solve_ms) / ds.n_envs:.3f} |",
            f"| samples | {ds.n_envs * ds.n_steps} |",
            f"| collisions | {int(ds.collision.sum())} / {ds.n_envs} |",
            f"| converged share | {ds.converged.mean():.3f} |",
            f"| min obstacle distance (m) | {ds.min_obstacle_distance.min():.3f} |",
            "",
        ]

    # 2. instances from the closed loop
    envs = scenarios.make_envs(sp, robot)
    steps = 300
    spm = sim.SimParams(dt=sp.dt, n_steps=steps, preview=mp.horizon, tau_max=mp.tau_max)
    rec = sim.rollout(mpc.mpc_policy(mp), (robot, cp), envs, robot, cp, spm)
    ts_pick = [60, 120, 150, 180, 240]
    groups = [mpc.instances_from_record(rec, mp, np.arange(90), np.full(90, t)) for t in ts_pick]
    groups = [dataset.shard_envs(g) for g in groups]  # the batch of 90 over every CPU device
    rng = np.random.default_rng(0)
    sub = [
        (g, int(i))
        for g in range(len(groups))
        for i in rng.choice(90, max(1, args.slsqp // len(groups)), replace=False)
    ]
    slsqp_cost, slsqp_t = [], []
    for g, i in sub:
        data, U0 = groups[g]
        d = jax.tree.map(lambda a: a[i], data)
        slsqp.solve_slsqp(mp, robot, cp, d, U0[i])  # compile the jitted objective once
        t = time.perf_counter()
        _, c, _ = slsqp.solve_slsqp(mp, robot, cp, d, U0[i])
        slsqp_t.append(time.perf_counter() - t)
        slsqp_cost.append(c)
    slsqp_cost = np.array(slsqp_cost)
    slsqp_ms = 1000 * float(np.median(slsqp_t))
    print(f"SLSQP median {slsqp_ms:.1f} ms per solve on {len(sub)} instances", flush=True)
    lines += [
        "## Solvers on closed-loop OCP instances",
        "",
        f"Instances: the default closed loop's OCPs at steps {ts_pick} in all 90 environments "
        f"({90 * len(ts_pick)}), each from the warm start it had. SLSQP (exact JAX gradients, ftol 1e-12, "
        f"same warm start) on {len(sub)} of them: median **{slsqp_ms:.1f} ms** per solve.",
        "",
        "| solver | iters | ms / problem (batch of 90, median) | throughput vs SLSQP | "
        "cost / SLSQP median | max | share ≤ 1.01 | converged |",
        "|---|---|---|---|---|---|---|---|",
    ]
    settings = SOLVER_SETTINGS
    if args.solvers:
        settings = [(a, int(b)) for a, b in (x.split(":") for x in args.solvers.split(","))]
    for solver, iters in settings:
        m = mp._replace(solver=solver, iters=iters)
        times, costs, conv = [], [], []
        for data, U0 in groups:
            times.append(median_time(mpc.solve_batch, m, robot, cp, data, U0, repeat=3))
            _, info, _ = mpc.solve_batch(m, robot, cp, data, U0)
            costs.append(np.asarray(info.cost))
            conv.append(np.asarray(info.converged))
        per = 1000 * float(np.median(times)) / 90
        c = np.array([costs[g][i] for g, i in sub])
        r = c / slsqp_cost
        lines.append(
            f"| {solver} | {iters} | {per:.3f} | {slsqp_ms / per:.0f}x | {np.median(r):.5f} | "
            f"{r.max():.4f} | {np.mean(r <= 1.01):.3f} | {np.mean(np.concatenate(conv)):.3f} |"
        )
        print(lines[-1], flush=True)
    lines += [
        "",
        "Times are medians of repeated batched calls after compilation; the machine is shared, "
        "so compare ratios within this table rather than across runs.",
    ]
    OUT.mkdir(exist_ok=True)
    text = "\n".join(lines) + "\n"
    (OUT / "mpc.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
