"""Decision latency of the deployable GPC beside the MPC, in one run.

Writes ``benchmarks/results/gpc.md`` (and prints it). A user's deployment is measured: ONE
environment, one decision per control step, called from Python and waited on; compilation
(the first call) is reported apart. Every controller decides on the same observations: the
first ``--steps`` states of a held-out environment's MPC closed loop (default data set, env
split seed 0), so the GPC rows differ only in how the decision is computed:

* JAX controller (:mod:`gpcjax.controller`, SGPR m = 512, d = 24, both torques): mean only;
  mean + variance by each path (exact float64, float32, low rank r); as a policy through
  ``gpcjax.gpc.gpc_policy`` (what ``experiment=timing`` times) and as a bare jitted decide;
* the numpy-only runtime (:mod:`gpcjax.runtime`): mean only and mean + exact variance;
* our batched JAX MPC at its default (Gauss–Newton, 8 iterations) and at 3 iterations, and the
  paper's SLSQP MPC, stepped along their own closed loops (``gpcjax.experiments.timing``).

The variance error of the approximate paths (predictive std against exact, N·m) is measured on
every held-out point. Usage: ``python benchmarks/gpc.py [--steps 300] [--slsqp-steps 40]``.
The data set and the GP fit are generated once (~3 min) and reused from ``runs/cache``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

import gpcjax  # noqa: F401
from gpcjax import controller, dataset, gpc, mpc, scenarios, sim
from gpcjax.cost import CostParams
from gpcjax.dynamics import DDMRParams
from gpcjax.experiments.closed_loop import split_rows
from gpcjax.experiments.timing import time_policy, time_slsqp
from gpcjax.features import FeatureSpec
from gpcjax.gp import checkpoint
from gpcjax.gp import fit as gpfit
from gpcjax.runtime import NumpyController

OUT = Path(__file__).resolve().parent / "results"
CACHE = Path(__file__).resolve().parent.parent / "runs" / "cache"


def us_stats(us: np.ndarray) -> tuple[float, float, float, float]:
    return float(np.median(us)), float(us.mean()), float(us.std()), float(np.percentile(us, 99))


def time_calls(decide, obs, repeat: int = 3) -> tuple[np.ndarray, float]:
    """Per-call µs of ``decide(x, ref, obstacle)`` over the observations (``repeat`` passes),
    each call waited on, and the first call's seconds (compile, for a jitted one)."""
    steps = list(zip(*[list(a) for a in obs]))  # per-step arrays, made before any timing
    t0 = time.perf_counter()
    jax.block_until_ready(decide(*steps[0]))
    first = time.perf_counter() - t0
    out = []
    for _ in range(repeat):
        for args in steps:
            t1 = time.perf_counter()
            jax.block_until_ready(decide(*args))
            out.append(1e6 * (time.perf_counter() - t1))
    return np.asarray(out), first


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=300, help="decisions timed per controller (x3 passes for the GPC)")
    ap.add_argument("--slsqp-steps", type=int, default=40)
    ap.add_argument("--rank", type=int, default=32)
    args = ap.parse_args()
    robot, cp = DDMRParams(), CostParams()
    mp = mpc.MPCParams()
    spec = dataset.DatasetSpec(robot=robot, scenario=scenarios.ScenarioParams(), cost=cp, mpc=mp)
    ds = dataset.generate(spec, CACHE / "datasets", progress=True)
    train, test = split_rows(ds, spec.scenario, "env", 0.2, 0)
    feat = FeatureSpec()
    path = CACHE / "benchmarks" / f"gpc_{spec.key}_m512"
    try:
        ctrl, model, _ = controller.restore(path)
        print(f"reusing the controller at {path}")
    except checkpoint.CheckpointError:
        Xtr, Ytr = dataset.training_arrays(ds, feat, train)
        model, _ = gpfit.fit(Xtr, Ytr, gpfit.FitConfig(), progress=True)
        ctrl = controller.from_model(model, feat, mp.tau_max)
        controller.save(model, ctrl, path)
    paths = {
        "exact": ctrl,
        "float32": controller.from_model(model, feat, mp.tau_max, "float32"),
        f"lowrank r={args.rank}": controller.from_model(model, feat, mp.tau_max, "lowrank", args.rank),
    }
    Xte, _ = dataset.training_arrays(ds, feat, test)
    var_err = {k: controller.variance_error(c, ctrl, Xte) for k, c in paths.items() if k != "exact"}

    r = int(test[0])
    n = min(args.steps, ds.n_steps)
    obs_np = tuple(np.asarray(a[r, :n]) for a in (ds.x, ds.ref, ds.obstacle))
    obs = tuple([jax.device_put(row) for row in a] for a in obs_np)  # JAX arrays, one per step
    rows: list[tuple[str, np.ndarray, float | None]] = []

    def bare(c, with_variance):
        f = jax.jit(lambda c, x, ref, o: controller.decide(c, x, ref, o, with_variance))
        return lambda x, ref, o: f(c, x, ref, o)

    us, first = time_calls(bare(ctrl, False), obs)
    rows.append(("GPC JAX, mean only (jitted decide)", us, first))
    for k, c in paths.items():
        us, first = time_calls(bare(c, True), obs)
        rows.append((f"GPC JAX, mean + variance {k} (jitted decide)", us, first))
    npc = {}
    for k in ("exact", f"lowrank r={args.rank}"):
        f = CACHE / "benchmarks" / f"gpc_{k.split()[0]}.npz"
        controller.export_npz(paths[k], f)
        npc[k] = NumpyController.load(f)
    us, _ = time_calls(lambda x, ref, o: npc["exact"].decide(x, ref, o, False), obs_np)
    rows.append(("GPC numpy runtime, mean only", us, None))
    for k, c in npc.items():
        us, _ = time_calls(lambda x, ref, o, c=c: c.decide(x, ref, o), obs_np)
        rows.append((f"GPC numpy runtime, mean + variance {k}", us, None))

    env = jax.tree.map(lambda a: a[r], spec.make_envs())  # data-set rows are the environments in order
    spm = sim.SimParams(dt=spec.scenario.dt, n_steps=n, preview=mp.horizon, tau_max=mp.tau_max)
    ms, first = time_policy(gpc.gpc_policy(False), ctrl, env, robot, spm, n)
    rows.append(("GPC policy (gpc_policy, mean only), closed loop", 1000 * ms, first))
    ms, first = time_policy(gpc.gpc_policy(True), ctrl, env, robot, spm, n)
    rows.append(("GPC policy (gpc_policy, mean + exact variance), closed loop", 1000 * ms, first))
    for iters in (mp.iters, 3):
        m_i = mp._replace(iters=iters)
        ms, first = time_policy(mpc.mpc_policy(m_i), (robot, cp), env, robot, spm, n)
        rows.append((f"MPC JAX Gauss-Newton, {iters} iterations, closed loop", 1000 * ms, first))
    ms = time_slsqp(mp, robot, cp, env, spm, args.slsqp_steps)
    rows.append(("MPC scipy SLSQP (the paper's), closed loop", 1000 * ms, None))

    mean_of = {label: us.mean() for label, us, _ in rows}
    mpc_mean = mean_of[f"MPC JAX Gauss-Newton, {mp.iters} iterations, closed loop"]
    slsqp_mean = mean_of["MPC scipy SLSQP (the paper's), closed loop"]
    lines = [
        f"# GPC decision latency ({time.strftime('%Y-%m-%d %H:%M')}, {jax.devices()[0].platform}, "
        f"{jax.device_count()} device(s), one run)",
        "",
        f"Controller: SGPR m = {ctrl.n_support}, d = {ctrl.input_dim}, {ctrl.kernel}, 2 torques, fitted on the "
        f"{len(train)} training environments of data set `{spec.key}`. Observations: the first {n} steps of "
        f"held-out environment {int(ds.env_id[r])}; GPC rows: 3 passes, every call waited on. µs per decision.",
        "",
        "| controller | median µs | mean µs | std µs | p99 µs | first call s | mean × below our MPC | × below SLSQP |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, us, first in rows:
        med, mean, std, p99 = us_stats(us)
        fc = "" if first is None else f"{first:.2f}"
        lines.append(
            f"| {label} | {med:.1f} | {mean:.1f} | {std:.1f} | {p99:.1f} | {fc} | "
            f"{mpc_mean / mean:.1f} | {slsqp_mean / mean:.0f} |"
        )
    lines += [
        "",
        f"Variance paths against exact, predictive std (N·m) on all {len(Xte)} held-out points:",
        "",
        "| path | max abs error | median abs error | max relative error |",
        "|---|---|---|---|",
    ]
    for k, e in var_err.items():
        lines.append(f"| {k} | {e['std_err_max']:.3g} | {e['std_err_median']:.3g} | {e['std_err_rel_max']:.3g} |")
    text = "\n".join(lines) + "\n"
    print(text)
    OUT.mkdir(exist_ok=True)
    (OUT / "gpc.md").write_text(text)


if __name__ == "__main__":
    main()
