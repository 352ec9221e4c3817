"""Is our MPC a good expert? Its closed loop against the paper's SLSQP-driven closed loop.

Both solve the same OCP (``eq:opt``, same horizon, weights, bounds and warm start: the shifted
last solution) at every step of the same environments; ours with its fixed iteration budget,
SLSQP (exact JAX gradients, ftol 1e-12) to convergence. Per-instance parity at a warm start
does not carry over to a closed loop by itself, so the closed loops are compared: total cost
ours / SLSQP per environment, collisions, minimum obstacle distance.

``python benchmarks/expert.py [--envs 8] [--horizon 10] [--iters 8[,20,...]] [--r-du 0.0] [--steps N]``
writes ``benchmarks/results/expert_h<H>_i<iters>_rdu<r_du>.md``; several iteration budgets are
compared against the same SLSQP closed loops (solved once). SLSQP costs ~40 ms (H = 10)
to ~0.2 s (H = 20) per step here, so 8 full environments take 2–15 min.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

import gpcjax  # noqa: F401  (float64)
from gpcjax import mpc, scenarios, sim
from gpcjax.cost import CostParams
from gpcjax.dynamics import DDMRParams
from gpcjax.experiments.timing import slsqp_closed_loop
from gpcjax.runio import write_text

OUT = Path(__file__).resolve().parent / "results"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=8, help="environments, spread over the 90")
    ap.add_argument("--horizon", type=int, default=10)
    ap.add_argument("--iters", default="8", help="our iterations per step; a comma list compares several")
    ap.add_argument("--r-du", type=float, default=0.0)
    ap.add_argument("--steps", type=int, default=None, help="closed-loop steps (default: the whole run)")
    ap.add_argument(
        "--encounter",
        type=float,
        default=None,
        metavar="S",
        help="start each closed loop on its reference S seconds before the obstacle meets it "
        "(scenarios.time_shift); with --steps, a window through the encounter",
    )
    args = ap.parse_args(argv)

    sp = scenarios.ScenarioParams()
    robot, cp = DDMRParams(), CostParams()
    iters = [int(v) for v in str(args.iters).split(",")]
    mp = mpc.MPCParams(horizon=args.horizon, iters=iters[0], r_du=args.r_du, dt=sp.dt)
    T = args.steps or sp.n_steps
    spm = sim.SimParams(dt=sp.dt, n_steps=T, preview=mp.horizon, tau_max=mp.tau_max)
    envs_all = scenarios.make_envs(sp, robot)
    rows = np.unique(np.linspace(0, envs_all.n_envs - 1, args.envs).round().astype(int))
    envs = scenarios.take(envs_all, rows)
    if args.encounter is not None:
        start = np.maximum(0, np.round((np.asarray(envs.t_meet) - args.encounter) / sp.dt)).astype(int)
        envs = scenarios.time_shift(envs, start, sp.dt, robot)
    names = scenarios.env_names(sp)

    ours, t_ours = {}, {}
    for it in iters:  # ours at each budget, batched over the environments
        t0 = time.perf_counter()
        rec = sim.rollout(mpc.mpc_policy(mp._replace(iters=it)), (robot, cp), envs, robot, cp, spm)
        ours[it] = {k: np.asarray(v) for k, v in sim.summarize(rec, sp.collision_radius).items()}
        t_ours[it] = time.perf_counter() - t0
        print(f"our MPC, {it} iterations: {len(rows)} environments x {T} steps in {t_ours[it]:.1f} s", flush=True)

    lines_env, ratios, s_coll, s_min = [], {it: [] for it in iters}, 0, np.inf
    t_s = 0.0
    for i in range(len(rows)):
        env = jax.tree.map(lambda a: a[i], envs)  # noqa: B023
        t1 = time.perf_counter()
        ms, xs, cs = slsqp_closed_loop(mp, robot, cp, env, spm, T)
        t_s += time.perf_counter() - t1
        d = np.linalg.norm(xs[:, :2] - np.asarray(env.obstacle[: T + 1, :2]), axis=1)
        s_cost = float(cs.sum())
        s_coll += int(d.min() < sp.collision_radius)
        s_min = min(s_min, float(d.min()))
        cells = []
        for it in iters:
            ratios[it].append(float(ours[it]["total_cost"][i]) / s_cost)
            o = ours[it]
            cells += [f"{o['total_cost'][i]:.5g}", f"{ratios[it][-1]:.4f}", f"{o['min_obstacle_distance'][i]:.3f}"]
        name = names[int(envs.env_id[i])].replace("|", "\\|")  # a table cell
        lines_env.append(f"| {name} | {s_cost:.5g} | {d.min():.3f} | {np.median(ms):.1f} | " + " | ".join(cells) + " |")
        print(lines_env[-1], flush=True)
    tag = f"h{mp.horizon}_i{'-'.join(map(str, iters))}_rdu{mp.r_du:g}" + (
        "_encounter" if args.encounter is not None else ""
    )
    head = "".join(f" ours {i}: total cost | ours {i} / SLSQP | ours {i}: min dist (m) |" for i in map(str, iters))
    summary = []
    for it in iters:
        r = np.asarray(ratios[it])
        summary.append(
            f"- ours, {it} iterations / SLSQP: median **{np.median(r):.4f}**, range {r.min():.4f}–{r.max():.4f}; "
            f"collisions {int(ours[it]['collision'].sum())} of {len(rows)}; closest approach "
            f"{ours[it]['min_obstacle_distance'].min():.3f} m; wall {t_ours[it]:.1f} s (all environments at once, "
            "compile included)"
        )
    lines = [
        f"# Expert check: our MPC vs SLSQP in closed loop ({tag})",
        "",
        f"`python benchmarks/expert.py --envs {args.envs} --horizon {mp.horizon} --iters {args.iters} "
        f"--r-du {mp.r_du:g}{f' --steps {T}' if args.steps else ''}"
        f"{f' --encounter {args.encounter:g}' if args.encounter is not None else ''}` on this 2-core CPU. "
        f"Our MPC: {mp.solver}, "
        f"{', '.join(map(str, iters))} iterations (columns 'ours N'), batched over the environments; "
        "SLSQP: scipy, exact JAX gradients, ftol 1e-12, "
        f"stepped per environment. {T} steps each"
        + (f", from {args.encounter:g} s before the meeting (on the reference)." if args.encounter is not None else ".")
        + " Both closed loops see the same environments.",
        "",
        "| environment | SLSQP: total cost | SLSQP: min dist (m) | SLSQP ms/step (median) |" + head,
        "|---|---|---|---|" + "---|---|---|" * len(iters),
        *lines_env,
        "",
        *summary,
        f"- SLSQP: collisions {s_coll} of {len(rows)}; closest approach {s_min:.3f} m; wall {t_s:.0f} s.",
        "",
    ]
    path = write_text(OUT / f"expert_{tag}.md", "\n".join(lines))
    print("\n".join(lines[-3:]))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
