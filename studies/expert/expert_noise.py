"""How sensitive is the expert's own closed loop? The MPC with small torque errors against itself.

The GPC imitates the MPC with a torque error (held-out RMSE ~0.004–0.01 N·m while tracking, ~0.03–0.06 N·m
near the obstacle: ``benchmarks/results/capacity.md``), and a closed loop through an obstacle
encounter is chaotic. This measures the floor that sets under every GPC/MPC cost ratio: the MPC
itself, its applied torque perturbed by AR(1) noise ``e_t = ρ e_{t-1} + √(1-ρ²) σ n_t`` (clipped to
the bounds; the MPC still plans from the true state and warm-starts from its own plan), in all 90
environments, total cost against the unperturbed MPC's. A perturbed MPC is an imitator whose every
decision is the expert's own plus an error of known size: its cost ratios are what a GPC with
that error could hope for.

``python benchmarks/expert_noise.py [--sigmas 0.005,0.01,0.02,0.04] [--rho 0.9] [--seed 0]``
writes ``benchmarks/results/expert_noise.md``. Each noise level is one batched closed loop of
the 90 environments on every CPU device (~40 s on the 2 cores).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import gpcjax  # noqa: F401  (float64, devices)
from gpcjax import dataset, devices, mpc, scenarios, sim
from gpcjax.cost import CostParams
from gpcjax.robot import ddmr
from gpcjax.runio import write_text

OUT = Path(__file__).resolve().parent / "results"


def noisy_mpc_policy(mp: mpc.MPCParams, sigma: float, rho: float, seed: int) -> sim.Policy:
    """The MPC with AR(1) noise of stationary std ``sigma`` (N·m) and lag-1 correlation ``rho``
    added to each applied torque; ``params = (robot, cost)``. Each environment draws its own
    noise (the key is folded with its obstacle's and reference's start); ``sigma = 0`` is the MPC."""
    base = mpc.mpc_policy(mp)

    def init(params, obs: sim.Observation):
        tag = (obs.obstacle[0] * 1e6).astype(jnp.int32) ^ (obs.ref[0, 1] * 1e6).astype(jnp.int32)
        return base.init(params, obs), jax.random.fold_in(jax.random.PRNGKey(seed), tag), jnp.zeros(2)

    def apply(params, state, obs: sim.Observation):
        st, key, e = state
        tau, st, info = base.apply(params, st, obs)
        key, sub = jax.random.split(key)
        e = rho * e + np.sqrt(1.0 - rho**2) * sigma * jax.random.normal(sub, (2,))
        return jnp.clip(tau + e, -mp.tau_max, mp.tau_max), (st, key, e), {}

    return sim.Policy(init=init, apply=apply)


def closed_loops(
    policy: sim.Policy, robot, cp, envs: scenarios.Envs, spm: sim.SimParams, collision_radius: float
) -> dict[str, np.ndarray]:
    B = dataset.DatasetSpec.block  # blocks as in the data set: the same bits on any number of devices
    run = lambda robot, cost, e: sim.rollout(policy, (robot, cost), e, robot, cost, spm, B)  # noqa: E731
    rec = devices.run_split(run, (robot, cp), (envs,), envs.n_envs, B)
    return {k: np.asarray(v) for k, v in sim.summarize(rec, collision_radius).items()}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sigmas", default="0.005,0.01,0.02,0.04", help="noise std per torque, N·m (comma list)")
    ap.add_argument("--rho", type=float, default=0.9, help="lag-1 correlation of the noise (0: white)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="expert_noise.md")
    args = ap.parse_args(argv)
    if not 0.0 <= args.rho < 1.0:
        raise SystemExit(f"--rho: must be in [0, 1), got {args.rho}")
    sigmas = [float(s) for s in args.sigmas.split(",")]
    if any(s <= 0 for s in sigmas):
        raise SystemExit(f"--sigmas: each must be > 0, got {sigmas}")

    sp, robot, cp, mp = scenarios.ScenarioParams(), ddmr(), CostParams(), mpc.MPCParams()
    spm = sim.SimParams(dt=sp.dt, n_steps=sp.n_steps, preview=mp.horizon, tau_max=mp.tau_max)
    envs = scenarios.make_envs(sp, robot)
    rows = []
    t0 = time.perf_counter()
    nominal = closed_loops(noisy_mpc_policy(mp, 0.0, args.rho, args.seed), robot, cp, envs, spm, sp.collision_radius)
    print(f"nominal MPC: {time.perf_counter() - t0:.0f} s, {int(nominal['collision'].sum())} collisions", flush=True)
    for s in sigmas:
        t0 = time.perf_counter()
        r = closed_loops(noisy_mpc_policy(mp, s, args.rho, args.seed), robot, cp, envs, spm, sp.collision_radius)
        ratio = r["total_cost"] / nominal["total_cost"]
        rows.append((s, ratio, r))
        print(
            f"sigma {s}: {time.perf_counter() - t0:.0f} s, ratio median {np.median(ratio):.3f}, "
            f"{int(r['collision'].sum())} collisions",
            flush=True,
        )

    lines = [
        f"# The expert against itself under torque noise ({time.strftime('%Y-%m-%d %H:%M')})",
        "",
        f"`python benchmarks/expert_noise.py --sigmas {args.sigmas} --rho {args.rho} --seed {args.seed}`: the "
        f"default MPC ({mp.solver}, horizon {mp.horizon}, {mp.iters} iterations) in all {envs.n_envs} environments, "
        f"its applied torques perturbed by AR(1) noise (lag-1 correlation ρ = {args.rho}, stationary std σ per "
        f"torque; τ_max = {mp.tau_max} N·m), total cost against the unperturbed MPC's (nominal: "
        f"{int(nominal['collision'].sum())} collisions, closest {nominal['min_obstacle_distance'].min():.2f} m).",
        "",
        "| σ (N·m) | σ / τ_max | cost ratio median | p90 | max | share > 1.05 | share > 1.25 | collisions "
        "| closest (m) | tracking RMSE (m) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s, ratio, r in rows:
        lines.append(
            f"| {s:g} | {s / mp.tau_max:.3f} | {np.median(ratio):.3f} | {np.percentile(ratio, 90):.3f} | "
            f"{ratio.max():.3f} | {np.mean(ratio > 1.05):.2f} | {np.mean(ratio > 1.25):.2f} | "
            f"{int(r['collision'].sum())} | {r['min_obstacle_distance'].min():.2f} | {r['tracking_rmse'].mean():.3f} |"
        )
    lines += [
        "",
        f"Nominal tracking RMSE {nominal['tracking_rmse'].mean():.3f} m, mean total cost "
        f"{nominal['total_cost'].mean():.1f}.",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    write_text(OUT / args.out, text)


if __name__ == "__main__":
    main()
