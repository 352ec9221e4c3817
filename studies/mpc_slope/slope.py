"""Does the GPC reproduce the slope of the MPC's decision? (see PLAN.md in this folder)

    python studies/mpc_slope/slope.py runs/ablation/default/seed0 [--out studies/mpc_slope/scores]

For the run's env-split GPC (its ``gp_checkpoint``): the default MPC in closed loop on the run's held-out
environments, every step's OCP re-solved to round-off and differentiated (``gpcjax.sensitivity``), the
GPC's state gradient at the same states, slope ratios and cosines per class, and the GP's ±1σ / ±2σ
coverage of the MPC's torques. Writes ``<out>/<run name>.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import gpcjax  # noqa: F401  (float64)
from gpcjax import controller, features, mpc, scenarios, sim
from gpcjax import sensitivity as SE
from gpcjax.calibration import ENCOUNTER_DISTANCE as ENCOUNTER_M
from gpcjax.cli import composed
from gpcjax.config import parse
from gpcjax.experiments.loops import sim_params
from gpcjax.experiments.stages import build_envs
from gpcjax.sensitivity import DIRECTIONS, lift  # the manifold perturbation (the same code this study ran with)

AGREE_NM = 1e-3  # the re-solved torque must match the closed loop's to this (N·m)
STRICT = 1e-3  # the smallest multiplier of a bound-held variable for a strict active set


BATCH = 1024


def batched(fn, *args):
    """``fn`` (jitted, vmapped) over the leading axis of ``args`` in blocks of BATCH rows."""
    n = jax.tree.leaves(args)[0].shape[0]
    parts = [fn(*jax.tree.map(lambda a: a[i : i + BATCH], args)) for i in range(0, n, BATCH)]
    return jax.tree.map(lambda *a: np.concatenate([np.asarray(x) for x in a]), *parts)


def quantiles(a: np.ndarray) -> dict[str, float]:
    if a.size == 0:
        return {"n": 0}
    q = np.quantile(a, [0.1, 0.5, 0.9])
    return {"n": int(a.size), "p10": float(q[0]), "median": float(q[1]), "p90": float(q[2])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "scores")
    args = ap.parse_args()
    t0 = time.perf_counter()
    rp = parse(composed())
    mp, robot, cp = rp.mpc, rp.robot, rp.cost
    ctrl, _, cfg = controller.restore(args.run / "gp_checkpoint")
    envs = build_envs(rp)
    train = set(cfg["metadata"]["train_rows"])
    test = [i for i in range(envs.n_envs) if i not in train]
    test_envs = scenarios.take(envs, np.asarray(test))
    rec = sim.rollout(mpc.mpc_policy(mp), (robot, cp), test_envs, robot, cp, sim_params(rp, ctrl.spec))
    E, T = rec.tau.shape[:2]
    e, t = (a.ravel() for a in np.meshgrid(np.arange(E), np.arange(1, T), indexing="ij"))
    data, _ = mpc.instances_from_record(rec, mp, e, t)
    plan = rec.info["U"][e, t]
    print(f"{len(test)} held-out environments, {e.size} states, closed loop in {time.perf_counter() - t0:.0f} s")

    tight = mp._replace(solver="newton", iters=100, tol=1e-11)
    solve = jax.jit(jax.vmap(lambda d, u: mpc.solve(tight, robot, cp, d, u)[0]))
    U = batched(solve, data, plan)

    def sens_fn(d, u):
        s = SE.solution_sensitivity(mp, robot, cp, d, u)
        return SE.decision_sensitivity(s, mp.tau_max).x0, s.active[0], s.min_multiplier, s.min_curvature

    sens_fn = jax.jit(jax.vmap(sens_fn))
    J_mpc, active0, mult, curv = batched(sens_fn, data, jnp.asarray(U))
    spec = ctrl.spec
    obs_ref = rec.obs_ref[e, t]
    obstacle = rec.obstacle[e, t]
    x = rec.x[e, t]

    def gp(xx, rr, oo):
        mean = lambda z: controller.predict(ctrl, features.features(spec, z, rr, oo), False)[0]  # noqa: E731
        mu, var = controller.predict(ctrl, features.features(spec, xx, rr, oo), True)
        return mu, var, jax.jacfwd(mean)(xx)

    mu, var, J_gp = batched(jax.jit(jax.vmap(gp)), x, obs_ref, obstacle)
    print(f"re-solved and differentiated in {time.perf_counter() - t0:.0f} s")

    tau = np.asarray(rec.tau[e, t])
    agree = np.max(np.abs(mp.tau_max * U[:, 0] - tau), axis=1) < AGREE_NM
    strict = (mult > STRICT) & (curv > 0)
    ok = agree & strict
    dist = np.linalg.norm(np.asarray(x[:, :2] - obstacle[:, :2]), axis=1)
    classes = {"encounter": dist < ENCOUNTER_M, "tracking": dist >= ENCOUNTER_M}
    L = batched(jax.jit(jax.vmap(lambda xx: jax.jacfwd(lambda s: lift(robot, xx, s))(jnp.zeros(5)))), x)  # (K, 10, 5)
    lifted = jax.vmap(lambda xx: lift(robot, xx, jnp.zeros(5)))(x)
    on_manifold = float(np.max(np.abs(np.asarray(lifted) - np.asarray(x))))
    gm = np.einsum("kai,kis->kas", np.asarray(J_mpc), L)  # (K, 2, 5): ∂τ*/∂s
    gg = np.einsum("kai,kis->kas", np.asarray(J_gp), L)
    free = ~np.asarray(active0) & (np.abs(U[:, 0]) < 1 - 1e-9)  # (K, 2)
    nm = np.linalg.norm(gm, axis=2)
    beta = np.sum(gg * gm, axis=2) / np.maximum(nm**2, 1e-300)
    cos = np.sum(gg * gm, axis=2) / np.maximum(nm * np.linalg.norm(gg, axis=2), 1e-300)
    beyond = np.abs(np.asarray(mu)) > mp.tau_max
    z = np.abs(tau - np.asarray(mu)) / np.sqrt(np.asarray(var))

    out = {
        "run": str(args.run),
        "held_out_envs": len(test),
        "states": int(e.size),
        "left_out": {"resolved_differs": int((~agree).sum()), "not_strict": int((agree & ~strict).sum())},
        "lift_error": on_manifold,
        "classes": {},
    }
    for name, mask in classes.items():
        sel = (ok & mask)[:, None] & free
        out["classes"][name] = {
            "states": int((ok & mask).sum()),
            "torques_free": int(sel.sum()),
            "slope_ratio": quantiles(beta[sel]),
            "slope_ratio_by_direction": {
                d: float(np.sum(gg[..., j][sel] * gm[..., j][sel]) / np.sum(gm[..., j][sel] ** 2))
                for j, d in enumerate(DIRECTIONS)
            },
            "cosine": quantiles(cos[sel]),
            "mpc_slope_norm": quantiles(nm[sel]),
            "gp_mean_beyond_bound_share": float(beyond[sel].mean()) if sel.any() else None,
            "coverage_1sigma": float(np.mean(z[mask] <= 1.0)),
            "coverage_2sigma": float(np.mean(z[mask] <= 2.0)),
        }
    out["seconds"] = round(time.perf_counter() - t0, 1)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"{args.run.name}.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=2) + "\n")
    tmp.replace(path)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
