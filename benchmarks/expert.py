"""Is our MPC a converged expert? Its closed loop against IPOPT's and SLSQP's on the same OCP.

Every solver solves the OCP of ``eq:opt`` (same horizon, weights, bounds and warm start: the
shifted last solution; ours also solves that start turned right and left near the obstacle by
default) at every step of the same environments and drives the project's plant:

* IPOPT on the OCP written independently in CasADi (:mod:`gpcjax.ipopt`, exact Hessians,
  ``tol`` 1e-8): the reference;
* scipy SLSQP with exact JAX gradients, at scipy's default ``ftol`` (1e-6);
* ours (batched over the environments) at each ``--settings`` entry.

Two sets of environments (``environment_sets``): the 8 default environments whose reference
passes closest to the obstacle (``encounter``), and 8 spread over a modified scenario whose ten
trajectories are not the default's (``other``, ``scenarios.modified`` seed 2026, scale 0.1).
Per set: total closed-loop cost ours / IPOPT (median, max), collisions, closest approach.

Speed at equal quality, on one environment (the first of ``encounter``): per-step decision time
(one environment, one call per control step, waited on) and closed-loop cost of IPOPT and SLSQP
at several tolerances and of ours at each setting.

``python benchmarks/expert.py [--settings NAME:key=v,key=v ...] [--steps N]`` writes
``benchmarks/results/expert.{md,json}``; the reference closed loops are cached under
``runs/cache/expert/`` (keyed by the OCP, the environments and the steps).
"""

from __future__ import annotations

import argparse
import hashlib
import time
from functools import partial
from pathlib import Path

import jax
import numpy as np

import gpcjax
from gpcjax import ipopt, mpc, scenarios, sim
from gpcjax.cost import CostParams
from gpcjax.experiments.timing import stepped_closed_loop, summary, time_policy
from gpcjax.robot import Robot, ddmr
from gpcjax.runio import write_json, write_text

OUT = Path(__file__).resolve().parent / "results"
CACHE = Path(__file__).resolve().parents[1] / "runs" / "cache" / "expert"
DEFAULT_SETTINGS = ["one:starts=1", "default:", "every:encounter_dist=null"]
IPOPT_TOLS = (1e-8, 1e-6, 1e-4)
SLSQP_FTOLS = (1e-12, 1e-9, 1e-6)


def environment_sets(sp: scenarios.ScenarioParams, robot: Robot, k: int = 8) -> dict[str, scenarios.Envs]:
    """``encounter``: the ``k`` default environments whose reference passes closest to the
    obstacle; ``other``: ``k`` spread over a modified scenario (trajectories not the default's)."""
    base = scenarios.make_envs(sp, robot)
    close = np.argsort(np.asarray(scenarios.obstacle_interaction(base, sp)))[:k]
    mod = scenarios.make_envs(scenarios.modified(sp, seed=2026, scale=0.1), robot)
    spread = np.unique(np.linspace(0, mod.n_envs - 1, k).round().astype(int))
    return {"encounter": scenarios.take(base, np.sort(close)), "other": scenarios.take(mod, spread)}


def parse_setting(text: str, mp: mpc.MPCParams) -> tuple[str, mpc.MPCParams]:
    """``NAME:key=v,key=v`` → (NAME, ``mp`` with those MPCParams fields replaced)."""
    name, _, kv = text.partition(":")
    try:
        out = mpc.replace_from_text(mp, dict(item.partition("=")[::2] for item in filter(None, kv.split(","))))
    except ValueError as e:
        raise SystemExit(f"--settings {text!r}: {e}") from None
    return name, out


OCP_FIELDS = ("horizon", "delta", "r_u", "r_du", "tau_max", "dt")  # what the references' OCP depends on


def reference_key(mp: mpc.MPCParams, robot: Robot, cp: CostParams, spm: sim.SimParams) -> str:
    """The cache key of a reference closed loop: the OCP (not our solver's settings), the plant, the run."""
    return repr(({f: getattr(mp, f) for f in OCP_FIELDS}, robot.params, cp, spm))  # the parameters: a stable repr


def describe(mp: mpc.MPCParams) -> str:
    """An MPC setting in words: iterations, starts and where the turned starts are solved."""
    text = f"iters {mp.iters}, starts {mp.starts}"
    if mp.starts > 1:
        where = "every step" if mp.encounter_dist is None else f"within {mp.encounter_dist} m"
        text += f", turned {where} at {mp.encounter_iters if mp.encounter_dist is not None else mp.iters} iters"
    return text


def _row(envs: scenarios.Envs, i: int) -> scenarios.Envs:
    return jax.tree.map(lambda a: a[i], envs)


def stepped_quality(decide, mp, robot, cp, envs, spm, radius) -> dict[str, np.ndarray]:
    """A Python-stepped solver's closed loop on every environment: total cost, closest approach, ms/step."""
    cost, dmin, ms = [], [], []
    for i in range(envs.n_envs):
        env = _row(envs, i)
        t, xs, cs = stepped_closed_loop(decide, mp, robot, cp, env, spm, spm.n_steps)
        d = np.linalg.norm(xs[:, :2] - np.asarray(env.obstacle[: spm.n_steps + 1, :2]), axis=1)
        cost.append(cs.sum())
        dmin.append(d.min())
        ms.append(t)
    return {
        "total_cost": np.asarray(cost),
        "min_dist": np.asarray(dmin),
        "collision": np.asarray(dmin) < radius,
        "ms": np.stack(ms),
    }


def cached(name: str, key: str, compute) -> dict[str, np.ndarray]:
    path = CACHE / f"{name}-{hashlib.sha256(key.encode()).hexdigest()[:16]}.npz"
    if path.exists():
        with np.load(path) as z:
            return dict(z)
    out = compute()
    CACHE.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **out)
    tmp.replace(path)
    return out


def ours_quality(mp, robot, cp, envs, spm, radius) -> dict[str, np.ndarray]:
    rec = sim.rollout(mpc.mpc_policy(mp), (robot, cp), envs, robot, cp, spm)
    s = {k: np.asarray(v) for k, v in sim.summarize(rec, radius).items()}
    return {
        "total_cost": s["total_cost"],
        "min_dist": s["min_obstacle_distance"],
        "collision": s["collision"],
        "iters_mean": float(np.asarray(rec.info["iters"]).mean()),
    }


def main(argv: list[str] | None = None) -> None:
    gpcjax.setup()  # the CLI's process settings: devices per core, BLAS threads, inline dispatch
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--settings", nargs="+", default=DEFAULT_SETTINGS, help="NAME:key=v,... MPCParams overrides")
    ap.add_argument("--steps", type=int, default=None, help="closed-loop steps (default: the whole run)")
    ap.add_argument("--no-slsqp", action="store_true", help="skip SLSQP on the environment sets")
    args = ap.parse_args(argv)

    sp, robot, cp = scenarios.ScenarioParams(), ddmr(), CostParams()
    base = mpc.MPCParams(dt=sp.dt)
    settings = [parse_setting(s, base) for s in args.settings]
    T = args.steps or sp.n_steps
    spm = sim.SimParams(dt=sp.dt, n_steps=T, preview=base.horizon, tau_max=base.tau_max)
    sets = environment_sets(sp, robot)
    names = {"encounter": scenarios.env_names(sp), "other": scenarios.env_names(sp)}
    ocp_key = reference_key(base, robot, cp, spm)
    R = sp.collision_radius

    ref, slsqp, ours = {}, {}, {name: {} for name, _ in settings}
    for set_name, envs in sets.items():
        key = f"{ocp_key}|{set_name}|{np.asarray(envs.ref).tobytes().hex()[:64]}|{np.asarray(envs.obstacle).sum()!r}"
        solver = ipopt.IpoptMPC(base, robot, cp, tol=IPOPT_TOLS[0])
        t0 = time.perf_counter()
        ref[set_name] = cached(
            f"ipopt-{set_name}",
            key,
            lambda: stepped_quality(  # noqa: B023
                partial(ipopt.ipopt_decide, solver), base, robot, cp, envs, spm, R
            ),
        )
        print(f"IPOPT on {set_name}: {time.perf_counter() - t0:.0f} s", flush=True)
        if not args.no_slsqp:
            slsqp[set_name] = cached(
                f"slsqp1e-6-{set_name}",
                key,
                lambda: stepped_quality(  # noqa: B023
                    partial(slsqp.slsqp_decide, base, robot, cp, ftol=1e-6), base, robot, cp, envs, spm, R
                ),
            )
            print(f"SLSQP on {set_name} done", flush=True)
        for name, mp in settings:
            t0 = time.perf_counter()
            ours[name][set_name] = ours_quality(mp, robot, cp, envs, spm, R)
            print(f"ours {name} on {set_name}: {time.perf_counter() - t0:.1f} s", flush=True)

    # speed at equal quality: one environment, one decision per step
    env0 = _row(sets["encounter"], 0)
    speed = []
    for tol in IPOPT_TOLS:
        solver = ipopt.IpoptMPC(base, robot, cp, tol=tol)
        ms, _, cs = stepped_closed_loop(partial(ipopt.ipopt_decide, solver), base, robot, cp, env0, spm, T)
        speed.append({"solver": f"IPOPT tol {tol:g}", "cost": float(cs.sum()), **summary(ms)})
        print(speed[-1], flush=True)
    for ftol in SLSQP_FTOLS:
        ms, _, cs = stepped_closed_loop(
            partial(slsqp.slsqp_decide, base, robot, cp, ftol=ftol), base, robot, cp, env0, spm, T
        )
        speed.append(
            {
                "solver": f"SLSQP ftol {ftol:g}" + (" (scipy's default)" if ftol == 1e-6 else ""),
                "cost": float(cs.sum()),
                **summary(ms),
            }
        )
        print(speed[-1], flush=True)
    for name, mp in settings:
        ms, _ = time_policy(mpc.mpc_policy(mp), (robot, cp), env0, robot, spm, T)
        rec = sim.rollout_one(mpc.mpc_policy(mp), (robot, cp), env0, robot, cp, spm)
        speed.append({"solver": f"ours {name}", "cost": float(np.asarray(rec.cost).sum()), **summary(ms)})
        print(speed[-1], flush=True)

    report(args, settings, sets, names, ref, slsqp, ours, speed, T)


def _ratio_cells(num: dict, den: dict) -> tuple[float, float]:
    r = num["total_cost"] / den["total_cost"]
    return float(np.median(r)), float(r.max())


def report(args, settings, sets, names, ref, slsqp, ours, speed, T) -> None:
    env_name = lambda s, i: names[s][int(sets[s].env_id[i])].replace("|", "\\|")  # noqa: E731
    head = (
        "| setting | "
        + " | ".join(f"{s}: / IPOPT median | {s}: max | {s}: collisions | {s}: closest (m)" for s in sets)
        + " | mean iterations |"
    )
    lines = [
        "# Expert check: our MPC's closed loop against IPOPT's and SLSQP's",
        "",
        f"`python benchmarks/expert.py --settings {' '.join(args.settings)}"
        f"{f' --steps {T}' if args.steps else ''}` on this 2-core CPU, {T} steps per environment. Reference: IPOPT "
        f"(CasADi, exact Hessian, tol {IPOPT_TOLS[0]:g}) in closed loop on the project's plant. Sets: "
        "`encounter` (the 8 default environments whose reference passes closest to the obstacle) and `other` "
        "(8 spread over "
        "`scenarios.modified(seed=2026, scale=0.1)`).",
        "",
        "## Closed-loop cost against IPOPT",
        "",
        head,
        "|---|" + "---|---|---|---|" * len(sets) + "---|",
    ]
    rows_json = {}
    for name, mp in [*settings, ("SLSQP ftol 1e-6", None)]:
        res = ours.get(name) or slsqp
        if not res:
            continue
        cells, js = [], {}
        for s in sets:
            med, mx = _ratio_cells(res[s], ref[s])
            cells += [f"{med:.4f}", f"{mx:.4f}", str(int(res[s]["collision"].sum())), f"{res[s]['min_dist'].min():.3f}"]
            js[s] = {
                "ratio_median": med,
                "ratio_max": mx,
                "collisions": int(res[s]["collision"].sum()),
                "closest": float(res[s]["min_dist"].min()),
            }
        iters = np.mean([res[s]["iters_mean"] for s in sets]) if mp is not None else float("nan")
        label = name if mp is None else f"ours {name} ({describe(mp)})"
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {iters:.2f} |")
        rows_json[name] = js
    lines += [
        "",
        "IPOPT itself: "
        + "; ".join(
            f"{s}: collisions {int(ref[s]['collision'].sum())}, closest {ref[s]['min_dist'].min():.3f} m, "
            f"median {np.median(ref[s]['ms']):.1f} ms/step"
            for s in sets
        )
        + ".",
        "",
    ]
    lines += [
        "## Per environment (total closed-loop cost)",
        "",
        "| set | environment | IPOPT | "
        + " | ".join(f"ours {n}" for n, _ in settings)
        + (" | SLSQP 1e-6 |" if slsqp else " |"),
        "|---|---|---|" + "---|" * len(settings) + ("---|" if slsqp else ""),
    ]
    for s in sets:
        for i in range(len(ref[s]["total_cost"])):
            cells = [f"{ours[n][s]['total_cost'][i] / ref[s]['total_cost'][i]:.4f}" for n, _ in settings]
            if slsqp:
                cells.append(f"{slsqp[s]['total_cost'][i] / ref[s]['total_cost'][i]:.4f}")
            lines.append(f"| {s} | {env_name(s, i)} | {ref[s]['total_cost'][i]:.5g} | " + " | ".join(cells) + " |")
    c_ref = speed[0]["cost"]
    lines += [
        "",
        f"## Speed at equal quality: one environment ({env_name('encounter', 0)}), one decision per step",
        "",
        "| solver | closed-loop cost | / IPOPT 1e-8 | ms/step median | mean | p99 | IPOPT 1e-8 median / this |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in speed:
        lines.append(
            f"| {r['solver']} | {r['cost']:.5g} | {r['cost'] / c_ref:.4f} | {r['median']:.3f} | "
            f"{r['mean']:.3f} | {r['p99']:.3f} | {speed[0]['median'] / r['median']:.1f} |"
        )
    write_text(OUT / "expert.md", "\n".join(lines) + "\n")
    write_json(OUT / "expert.json", {"sets": rows_json, "speed": speed, "steps": T, "settings": args.settings})
    print("\n".join(lines))


if __name__ == "__main__":
    main()
