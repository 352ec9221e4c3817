"""Decision latency of the deployable GPC beside the MPC, in one run.

Writes ``benchmarks/results/gpc.md`` (and prints it). A user's deployment is measured: ONE
environment, one decision per control step, called from Python and waited on; compilation
(the first call) is reported apart. Every controller decides on the same observations: the
first ``--steps`` states of a held-out environment's MPC closed loop (default data set, env
split seed 0), so the GPC rows differ only in how the decision is computed:

* JAX controller (:mod:`gpcjax.controller`, SGPR m = 512, both torques): mean only (three arrays
  in, or packed into one: ``compile_decide(..., packed=True)``, from device or numpy arrays); mean +
  variance by each path (exact float64, float32, low rank r), each compiled for the controller
  (:func:`gpcjax.controller.compile_decide`, what ``experiment=timing`` and the default run time);
  the approximate float32 mean (:func:`gpcjax.controller.with_float32_mean`: kernel vector and
  ``kᵀw`` in float32, alone and with the low-rank variance; its torque error against float64 on
  every held-out point is reported); the mean only through the barrier safety filter
  (:mod:`gpcjax.barrier`, compiled into the same call); against it the same decision jitted with the controller as an
  argument, and as a policy through ``gpcjax.gpc.gpc_policy`` (compiled for the controller, as the MPC
  rows are compiled for their parameters: ``timing.time_policy``); the mean-only decision once more
  with numpy arrays in and the torque back as numpy (a robot's loop: the JAX rows above pass device
  arrays made in advance); and the dispatch floor: a trivial compiled call on the same three arrays;
* the numpy-only runtime (:mod:`gpcjax.runtime`): mean only and mean + exact variance;
* our batched JAX MPC at its default (Gauss–Newton, at most 40 iterations), at 8 and at 3 iterations, and
  the paper's SLSQP MPC at scipy's default tolerance and at ``ftol`` 1e-12, stepped along their own closed
  loops (``gpcjax.experiments.timing``); the "× below SLSQP" column is against scipy's default;
* the default run's own timing (:func:`gpcjax.experiments.evaluation.timing_runs`, also
  ``experiment=timing``'s): our MPC and the GPC on the first ``gpc.timing_envs`` held-out
  environments for ``gpc.timing_steps`` steps, so the three timing paths can be compared.

The variance error of the approximate paths (predictive std against exact, N·m) is measured on
every held-out point, and the numpy runtime's torques and variances against the compiled JAX
decision on the timed observations. Usage: ``python benchmarks/gpc.py [--steps 300] [--slsqp-steps 40]
[--run RUN_DIR]`` (``--run``: time that run's controller, e.g. the default run's, instead of the fit below).
The data set and the GP fit are generated once (~3 min) and reused from ``runs/cache``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

import gpcjax
from gpcjax import barrier, controller, dataset, gpc, mpc, scenarios, sim, slsqp
from gpcjax.cli import composed
from gpcjax.config import parse
from gpcjax.cost import CostParams
from gpcjax.experiments.evaluation import timing_runs
from gpcjax.experiments.loops import row
from gpcjax.experiments.timing import time_calls, time_decider, time_policy, time_slsqp, us_stats
from gpcjax.experiments.training import split_rows
from gpcjax.features import FeatureSpec
from gpcjax.gp import checkpoint
from gpcjax.gp import fit as gpfit
from gpcjax.robot import ddmr
from gpcjax.runtime import NumpyController

OUT = Path(__file__).resolve().parent / "results"
CACHE = Path(__file__).resolve().parent.parent / "runs" / "cache"


def runtime_agreement(decide: dict, npc: dict, obs_np: tuple) -> dict[str, tuple[float, float]]:
    """Largest |torque| and |variance| difference, numpy runtime ``npc[k]`` vs the compiled JAX
    decision ``decide[k]`` (with variance), per exported path ``k``, over the observations ``obs_np``
    (x, ref, obstacle; one row per step)."""
    out = {}
    for k, c in npc.items():
        f = decide[k]
        dt, dv = 0.0, 0.0
        for x, ref, o in zip(*obs_np):
            tj, vj = (np.asarray(a) for a in f(x, ref, o))
            tn, vn = c.decide(x, ref, o)
            dt, dv = max(dt, float(np.abs(tj - tn).max())), max(dv, float(np.abs(vj - vn).max()))
        out[k] = (dt, dv)
    return out


def main() -> None:
    gpcjax.setup()  # the CLI's process settings: devices per core, BLAS threads, inline dispatch
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=300, help="decisions timed per controller (x3 passes for the GPC)")
    ap.add_argument("--slsqp-steps", type=int, default=40)
    ap.add_argument("--rank", type=int, default=32)
    ap.add_argument("--out", default="gpc.md", help="file name under benchmarks/results/")
    ap.add_argument("--run", type=Path, default=None, help="time this run's controller (its gp_checkpoint) instead")
    args = ap.parse_args()
    robot, cp = ddmr(), CostParams()
    mp = mpc.MPCParams()
    spec = dataset.DatasetSpec(robot=robot, scenario=scenarios.ScenarioParams(), cost=cp, mpc=mp)
    ds = dataset.generate(spec, CACHE / "datasets", progress=True)
    train, test = split_rows(ds, spec.scenario, "env", 0.2, 0)
    if args.run is not None:  # a run's controller, on the default data set (its features, its split)
        ctrl, model, meta = controller.restore(args.run / "gp_checkpoint")
        feat = ctrl.spec
        train = np.asarray(meta["metadata"]["train_rows"], int)
        test = np.setdiff1d(np.arange(ds.n_envs), train)
        print(f"timing the controller of {args.run}")
    else:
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
    f32 = controller.with_float32_mean(ctrl)  # the approximate mean path, alone and with the low-rank variance
    f32_lr = controller.with_float32_mean(paths[f"lowrank r={args.rank}"])
    mean_err = np.abs(
        np.asarray(controller.predict_batch(f32, Xte)[0]) - np.asarray(controller.predict_batch(ctrl, Xte)[0])
    )

    r = int(test[0])
    n = min(args.steps, ds.n_steps)
    obs_np = tuple(np.asarray(a[r, :n]) for a in (ds.x, ds.ref, ds.obstacle))
    obs = tuple([jax.device_put(row) for row in a] for a in obs_np)  # JAX arrays, one per step
    rows: list[tuple[str, np.ndarray, float | None]] = []

    def as_argument(c, with_variance):  # the controller a pytree argument of every call
        f = jax.jit(lambda c, x, ref, o: controller.decide(c, x, ref, o, with_variance))
        return lambda x, ref, o: f(c, x, ref, o)

    def compiled(c, with_variance):  # compile time reported apart
        t0 = time.perf_counter()
        f = controller.compile_decide(c, with_variance, obs_np[1].shape[1])
        return f, time.perf_counter() - t0

    single: list[tuple[str, object, tuple, float | str | None]] = []  # label, decide, observations, compile s
    f, comp = compiled(ctrl, False)
    single.append(("GPC JAX, mean only (compile_decide)", f, obs, comp))
    with_var = {}  # the compiled mean + variance decision of each path
    for k, c in paths.items():
        with_var[k], comp = compiled(c, True)
        single.append((f"GPC JAX, mean + variance {k} (compile_decide)", with_var[k], obs, comp))
    R = obs_np[1].shape[1]
    t0 = time.perf_counter()
    f_pk = controller.compile_decide(ctrl, False, R, packed=True)
    comp_pk = time.perf_counter() - t0
    packed_obs = ([jax.device_put(controller.pack_observation(*o)) for o in zip(*obs_np)],)
    single.append(("GPC JAX, mean only (compile_decide, packed: one array in)", f_pk, packed_obs, comp_pk))
    for label, c, wv in (("mean only", f32, False), (f"mean + variance lowrank r={args.rank}", f32_lr, True)):
        t0 = time.perf_counter()
        f = controller.compile_decide(c, wv, R, packed=True)
        single.append(
            (f"GPC JAX, float32 mean: {label} (compile_decide, packed)", f, packed_obs, time.perf_counter() - t0)
        )
    t0 = time.perf_counter()  # the mean through the barrier safety filter (gpcjax.barrier), one compiled call
    safety = barrier.torque_filter(barrier.BarrierParams(), robot, mp.tau_max)
    f_bar = controller.compile_decide(ctrl, False, R, packed=True, safety=safety)
    single.append(
        ("GPC JAX, mean only + barrier filter (compile_decide, packed)", f_bar, packed_obs, time.perf_counter() - t0)
    )
    f_np = single[0][1]
    single.append(  # a robot's loop on the packed entry: pack the numpy observation, numpy torque out
        (
            "GPC JAX, mean only (compile_decide, packed), numpy arrays packed in, numpy torque out",
            lambda *a: np.asarray(f_pk(controller.pack_observation(*a))[0]),
            obs_np,
            comp_pk,
        )
    )
    single.append(  # what a robot's loop does: numpy observation in, numpy torque out
        (
            "GPC JAX, mean only (compile_decide), numpy arrays in, numpy torque out",
            lambda *a: np.asarray(f_np(*a)[0]),
            obs_np,
            single[0][3],
        )
    )
    single.append(
        ("GPC JAX, mean only (jitted decide, controller as an argument)", as_argument(ctrl, False), obs, "first")
    )
    shapes = [jax.ShapeDtypeStruct(a.shape[1:], a.dtype) for a in obs_np]
    floor = jax.jit(lambda x, ref, o: x[:2] + o[:2]).lower(*shapes).compile()
    single.append(("dispatch floor: a trivial compiled call on the same three arrays (no GPC)", floor, obs, None))
    one = jax.ShapeDtypeStruct(packed_obs[0][0].shape, packed_obs[0][0].dtype)
    floor1 = jax.jit(lambda o: o[:2] + o[-4:-2]).lower(one).compile()
    single.append(("dispatch floor: the same on the one packed array (no GPC)", floor1, packed_obs, None))
    npc = {}
    for k in ("exact", f"lowrank r={args.rank}"):
        f = CACHE / "benchmarks" / f"gpc_{k.split()[0]}.npz"
        controller.export_npz(paths[k], f)
        npc[k] = NumpyController.load(f)
    single.append(
        ("GPC numpy runtime, mean only", lambda x, ref, o: npc["exact"].decide(x, ref, o, False), obs_np, None)
    )
    for k, c in npc.items():
        single.append(
            (f"GPC numpy runtime, mean + variance {k}", lambda x, ref, o, c=c: c.decide(x, ref, o), obs_np, None)
        )
    agree = runtime_agreement(with_var, npc, obs_np)
    timed = time_calls([(f, o) for _, f, o, _ in single])
    for (label, _, _, comp), (us, first) in zip(single, timed):
        rows.append((label, us, first if comp == "first" else comp))  # compile s; a plain jit: its first call

    env = jax.tree.map(lambda a: a[r], spec.make_envs())  # data-set rows are the environments in order
    spm = sim.SimParams(dt=spec.scenario.dt, n_steps=n, preview=mp.horizon, tau_max=mp.tau_max)
    for label, c, with_var in (
        ("mean only", ctrl, False),
        (f"mean + variance lowrank r={args.rank}", paths[f"lowrank r={args.rank}"], True),
        ("float32 mean only", f32, False),
    ):
        f, comp = compiled(c, with_var)
        ms, _ = time_decider(f, env, robot, spm, n)
        rows.append((f"GPC compile_decide ({label}), its closed loop (as `experiment=timing`)", 1000 * ms, comp))
    ms, first = time_policy(gpc.gpc_policy(False), ctrl, env, robot, spm, n)
    rows.append(("GPC policy (gpc_policy, mean only, compiled for it as the MPC), closed loop", 1000 * ms, first))
    for iters in (mp.iters, 8, 3):  # the default (a cap: most steps stop early), the old default, fewer
        m_i = mp._replace(iters=iters)
        ms, first = time_policy(mpc.mpc_policy(m_i), (robot, cp), env, robot, spm, n)
        rows.append((f"MPC JAX Gauss-Newton, {iters} iterations, closed loop", 1000 * ms, first))
    for ftol, tag in ((1e-6, "scipy's default ftol 1e-6"), (slsqp.SLSQP_FTOL, "ftol 1e-12")):
        ms = time_slsqp(mp, robot, cp, env, spm, args.slsqp_steps, ftol=ftol)
        rows.append((f"MPC scipy SLSQP (the paper's), {tag}, closed loop", 1000 * ms, None))

    # the default run's and experiment=timing's own timing (evaluation.timing_runs): the same function on the
    # same environments (the first gpc.timing_envs held-out ones) for the same steps
    rp = parse(composed())
    k_run, n_run = min(rp.gpc.timing_envs, len(test)), min(rp.gpc.timing_steps, ds.n_steps)
    heldout = scenarios.take(spec.make_envs(), test[:k_run])
    ts = timing_runs(rp, model, feat, [row(heldout, i) for i in range(k_run)], n_run)
    run_rows = [
        ("MPC JAX Gauss-Newton (default)", ts["mpc"]),
        ("GPC, mean only", ts["gpc"]),
        (f"GPC, mean + variance ({rp.gpc.variance})", ts["gpc_var"]),
    ]

    mean_of = {label: us.mean() for label, us, _ in rows}
    floor_med = float(np.median(next(us for label, us, _ in rows if label.startswith("dispatch floor: the same"))))
    mpc_mean = mean_of[f"MPC JAX Gauss-Newton, {mp.iters} iterations, closed loop"]
    slsqp_mean = mean_of["MPC scipy SLSQP (the paper's), scipy's default ftol 1e-6, closed loop"]
    lines = [
        f"# GPC decision latency ({time.strftime('%Y-%m-%d %H:%M')}, {jax.devices()[0].platform}, "
        f"{jax.device_count()} device(s), single-device dispatch "
        f"{'async' if jax.config.read('jax_cpu_enable_async_dispatch') else 'inline'}, one run)",
        "",
        f"Controller: SGPR m = {ctrl.n_support}, d = {ctrl.input_dim}, {ctrl.kernel}, 2 torques, fitted on the "
        f"{len(train)} training environments of data set `{spec.key}`"
        + (f" (the controller of `{args.run}`)" if args.run is not None else "")
        + f". Observations: the first {n} steps of "
        f"held-out environment {int(ds.env_id[r])}; single-call GPC rows: 3 passes interleaved across the rows, "
        "every call waited on. µs per decision. The call floor of this VM differs between processes (measured: "
        "5.6–5.9 or 8.2–8.8 µs, every row scaling with it), so rows compare within one run; the last column is "
        f"the median minus this run's packed-array floor ({floor_med:.1f} µs).",
        "",
        "| controller | median µs | mean µs | std µs | p99 µs | compile or first call s | mean × below our MPC "
        "| × below SLSQP | median − floor µs |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for label, us, first in rows:
        med, mean, std, p99 = us_stats(us)
        fc = "" if first is None else f"{first:.2f}"
        lines.append(
            f"| {label} | {med:.1f} | {mean:.1f} | {std:.1f} | {p99:.1f} | {fc} | "
            f"{mpc_mean / mean:.1f} | {slsqp_mean / mean:.0f} | {med - floor_med:.1f} |"
        )
    lines += [
        "",
        f"As the default run and `experiment=timing` time them (`evaluation.timing_runs`: the first {k_run} held-out "
        f"environments, {n_run} steps each, every controller along its own closed loop, compiled for it), ms per step:",
        "",
        "| controller | mean ms | median ms | std ms | mean × below the MPC |",
        "|---|---|---|---|---|",
        *[
            f"| {label} | {ms.mean():.4f} | {np.median(ms):.4f} | {ms.std():.4f} | {ts['mpc'].mean() / ms.mean():.1f} |"
            for label, ms in run_rows
        ],
    ]
    lines += [
        "",
        f"Variance paths against exact, predictive std (N·m) on all {len(Xte)} held-out points:",
        "",
        "| path | max abs error | median abs error | max relative error |",
        "|---|---|---|---|",
    ]
    for k, e in var_err.items():
        lines.append(f"| {k} | {e['std_err_max']:.3g} | {e['std_err_median']:.3g} | {e['std_err_rel_max']:.3g} |")
    lines += [
        "",
        f"float32 mean (`controller.with_float32_mean`) against the float64 one, torque before clipping (N·m) on all "
        f"{len(Xte)} held-out points: max abs error {mean_err.max():.3g}, median {np.median(mean_err):.3g} "
        f"(τ_max = {mp.tau_max:g}).",
    ]
    lines += [
        "",
        f"numpy runtime against the JAX controller (`compile_decide`) on the same {n} observations, largest "
        "absolute difference:",
        "",
        "| path | torque (N·m) | variance ((N·m)²) |",
        "|---|---|---|",
        *[f"| {k} | {a:.2e} | {b:.2e} |" for k, (a, b) in agree.items()],
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    OUT.mkdir(exist_ok=True)
    (OUT / args.out).write_text(text)


if __name__ == "__main__":
    main()
