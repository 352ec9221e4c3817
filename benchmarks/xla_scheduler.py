"""The GPC's decision latency with XLA:CPU's concurrency-optimized HLO scheduler on (JAX's default) and off.

Found on 2026-12-17: the mean-only decision through the barrier safety filter, compiled into one call
(``compile_decide(..., packed=True, safety=...)``), took ~3x the unfiltered decision, although the filter alone is a
few µs of arithmetic. With XLA:CPU's concurrency-optimized scheduler off it takes less than twice the unfiltered call
(presumably the scheduler's concurrent order of the program's many small fused kernels costs more in hand-offs
between XLA's threads than it saves on 2 cores; not traced). The setting is per process
(``XLA_FLAGS=--xla_cpu_enable_concurrency_optimized_scheduler=false``; passed as a compile option to one
``Lowered.compile`` it changed nothing, measured), so each setting runs in its own child process, the two
alternating ``--repeats`` times, so that a shared machine's drift falls on both alike.

Each child times, on the same observations (the first ``--steps`` states of a held-out environment's MPC closed
loop of the default data set), the compiled decisions of ``--run``'s controller (mean only; mean + exact variance;
mean only through the barrier filter; a trivial compiled call as the dispatch floor; compilation apart), then
generates a small MPC data set (10 environments, 150 steps, no cache) and times it. The parent checks that the
decisions' torques and the data set are bit-identical under both settings (a scheduler orders operations, it does
not change them) and writes ``benchmarks/results/<--out>``: per row the median over the repeats of each child's
median µs.

``python benchmarks/xla_scheduler.py --run runs/<default run> [--repeats 3] [--steps 300]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
SETTINGS = {"scheduler on (default)": "", "scheduler off": FLAG}
OUT = Path(__file__).resolve().parent / "results"
CACHE = Path(__file__).resolve().parent.parent / "runs" / "cache"
ROWS = ("dispatch floor", "GPC mean only", "GPC mean + exact variance", "GPC mean only + barrier filter")


def child(run: Path, steps: int, npz: Path) -> dict:
    """One setting's measurements (in this process's XLA_FLAGS); arrays for the bit check into ``npz``."""
    import jax

    import gpcjax  # noqa: F401
    from gpcjax import barrier, controller, dataset, mpc, scenarios
    from gpcjax.cost import CostParams
    from gpcjax.experiments.timing import time_calls
    from gpcjax.robot import ddmr

    robot, cp, mp = ddmr(), CostParams(), mpc.MPCParams()
    ds = dataset.generate(
        dataset.DatasetSpec(robot=robot, scenario=scenarios.ScenarioParams(), cost=cp, mpc=mp),
        CACHE / "datasets",
        progress=False,
    )
    ctrl, _, meta = controller.restore(run / "gp_checkpoint")
    test = np.setdiff1d(np.arange(ds.n_envs), np.asarray(meta["metadata"]["train_rows"], int))
    r, n = int(test[0]), min(steps, ds.n_steps)
    R = ds.ref.shape[2]
    packed = [
        (jax.device_put(controller.pack_observation(ds.x[r, t], ds.ref[r, t], ds.obstacle[r, t])),) for t in range(n)
    ]
    obs = ([p[0] for p in packed],)
    safety = barrier.torque_filter(barrier.BarrierParams(), robot, mp.tau_max)
    shape = jax.ShapeDtypeStruct((controller.packed_size(R),), np.float64)
    compiled, compile_s = {}, {}
    for name, make in (
        (ROWS[0], lambda: jax.jit(lambda o: o[:2] + o[-4:-2]).lower(shape).compile()),
        (ROWS[1], lambda: controller.compile_decide(ctrl, False, R, packed=True)),
        (ROWS[2], lambda: controller.compile_decide(ctrl, True, R, packed=True)),
        (ROWS[3], lambda: controller.compile_decide(ctrl, False, R, packed=True, safety=safety)),
    ):
        t0 = time.perf_counter()
        compiled[name] = make()
        compile_s[name] = time.perf_counter() - t0
    timed = time_calls([(f, obs) for f in compiled.values()])
    torques = {k: np.stack([np.asarray(f(p[0])[0]) for p in packed]) for k, f in compiled.items() if k != ROWS[0]}
    spec = dataset.DatasetSpec(
        robot=robot, scenario=scenarios.ScenarioParams(run_steps=150), cost=cp, mpc=mp, envs=tuple(range(0, 90, 9))
    )
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        small = dataset.generate(spec, Path(d), chunk_steps=50, progress=False)
        ds_s = time.perf_counter() - t0
    np.savez(npz, x=small.x, tau=small.tau, **{f"torque_{i}": torques[k] for i, k in enumerate(ROWS[1:])})
    return {
        "us_median": {k: float(np.median(us)) for k, (us, _) in zip(compiled, timed)},
        "compile_s": compile_s,
        "dataset_s": ds_s,
        "devices": jax.device_count(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="a run directory with gp_checkpoint/ (the controller)")
    ap.add_argument("--repeats", type=int, default=3, help="child processes per setting, alternating")
    ap.add_argument("--steps", type=int, default=300, help="observations timed per decision (x3 passes)")
    ap.add_argument(
        "--out", default="xla_scheduler.md", help="file name under benchmarks/results/, or an absolute path"
    )
    ap.add_argument("--child", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if not (args.run / "gp_checkpoint").is_dir():
        raise SystemExit(f"--run {args.run}: no gp_checkpoint/ there (a finished run directory is needed)")
    if args.child is not None:
        print("RESULT " + json.dumps(child(args.run, args.steps, args.child)), flush=True)
        return
    results: dict[str, list[dict]] = {k: [] for k in SETTINGS}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for i, (name, flag) in enumerate(SETTINGS.items()):
                env = {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} {flag}".strip()}
                npz = Path(tmp) / f"{rep}_{i}.npz"
                cmd = [sys.executable, __file__, "--run", str(args.run), "--steps", str(args.steps)]
                cmd += ["--child", str(npz)]
                res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
                line = next(v for v in res.stdout.splitlines() if v.startswith("RESULT "))
                results[name].append(json.loads(line[len("RESULT ") :]))
                print(f"repeat {rep + 1}/{args.repeats}, {name}: {results[name][-1]['us_median']}", flush=True)
        arrays = [np.load(p) for p in sorted(Path(tmp).glob("*.npz"))]
        identical = all(all(np.array_equal(a[k], arrays[0][k]) for k in a.files) for a in arrays[1:])
    med = {s: {k: float(np.median([r["us_median"][k] for r in rs])) for k in ROWS} for s, rs in results.items()}
    ds_s = {s: float(np.median([r["dataset_s"] for r in rs])) for s, rs in results.items()}
    on, off = SETTINGS
    lines = [
        "# The GPC's decision, XLA:CPU's concurrency-optimized scheduler on and off (`benchmarks/xla_scheduler.py`)",
        "",
        f"`python benchmarks/xla_scheduler.py --run {args.run} --repeats {args.repeats} --steps {args.steps}`; "
        f"off = `XLA_FLAGS={FLAG}`. {args.repeats} child processes per setting, alternating; every cell the median "
        f"over them of each child's median µs per call ({args.steps} observations x 3 passes, interleaved; compile "
        "apart). "
        f"{results[on][0]['devices']} CPU devices.",
        "",
        f"| row (µs per call) | {on} | {off} | off / on |",
        "|---|---|---|---|",
        *[f"| {k} | {med[on][k]:.1f} | {med[off][k]:.1f} | {med[off][k] / med[on][k]:.2f} |" for k in ROWS],
        "| small MPC data set (10 envs x 150 steps), s | "
        + f"{ds_s[on]:.1f} | {ds_s[off]:.1f} | {ds_s[off] / ds_s[on]:.2f} |",
        "| compile, GPC mean only + barrier filter, s | "
        + " | ".join(f"{np.median([r['compile_s'][ROWS[3]] for r in results[s]]):.2f}" for s in SETTINGS)
        + " | |",
        "",
        f"Decisions' torques and the data set bit-identical under both settings: **{identical}**.",
        "",
        "Every child's medians (µs), in order: "
        + "; ".join(
            f"{s}: " + ", ".join(str([round(r["us_median"][k], 1) for k in ROWS]) for r in rs)
            for s, rs in results.items()
        ),
    ]
    dest = Path(args.out) if Path(args.out).is_absolute() else OUT / args.out
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = dest.with_name(f".{dest.name}.tmp")
    tmp_out.write_text("\n".join(lines) + "\n")
    tmp_out.replace(dest)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
