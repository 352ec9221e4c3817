"""DAgger's MPC labels: the shadow's time scan against one batch over every visited state.

Usage: ``python benchmarks/dagger_labels.py RUN_DIR [--blocks 8,64,256] [--envs 72]`` with ``RUN_DIR`` a
default run (its ``gp_checkpoint`` drives; its training rows are the environments). For each way it prints
the wall seconds (first call, compile included, and a second call) and the label difference against the
sequential shadow (:func:`gpcjax.gpc.shadow_policy` inside :func:`gpcjax.sim.rollout`, as DAgger labelled
until 2026-12-24): the median, p99 and largest absolute difference (N·m) and whether the states and labels
are bit for bit equal. Writes ``benchmarks/results/dagger_labels.json``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

import gpcjax
from gpcjax import controller, dataset, devices, gpc, scenarios, sim
from gpcjax.cli import composed
from gpcjax.config import parse
from gpcjax.experiments import stages, training
from gpcjax.experiments.loops import sim_params
from gpcjax.runio import write_json

OUT = Path(__file__).resolve().parent / "results" / "dagger_labels.json"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--blocks", default="8,64,256")
    ap.add_argument("--envs", type=int, default=72, help="the first this many training environments")
    args = ap.parse_args(argv)
    gpcjax.setup()
    rp = parse(composed())
    ctrl, _, meta = controller.restore(args.run_dir / "gp_checkpoint")
    train = np.asarray(meta["metadata"]["train_rows"])[: args.envs]
    envs = scenarios.take(stages.build_envs(rp), train)
    spm = sim_params(rp, ctrl.spec)
    B = dataset.DatasetSpec.block
    T = spm.n_steps

    def timed(f):
        t0 = time.perf_counter()
        out = jax.block_until_ready(f())
        return out, time.perf_counter() - t0

    shadow = lambda p, robot, cost, e: sim.rollout(gpc.shadow_policy(rp.mpc), p, e, robot, cost, spm, B)  # noqa: E731
    params = gpc.ShadowParams(gp=ctrl, mpc=(rp.robot, rp.cost))
    seq = lambda: devices.run_split(shadow, (params, rp.robot, rp.cost), (envs,), envs.n_envs, B)  # noqa: E731
    rec_s, first = timed(seq)
    _, second = timed(seq)
    ref = np.asarray(rec_s.info["tau_mpc"])
    rows = [{"way": "shadow (time scan)", "first_s": first, "second_s": second}]
    print(rows[-1], flush=True)
    g = lambda c, robot, cost, e: sim.rollout(gpc.gpc_policy(False), c, e, robot, cost, spm, B)  # noqa: E731
    drive = lambda: devices.run_split(g, (ctrl, rp.robot, rp.cost), (envs,), envs.n_envs, B)  # noqa: E731
    rec_g, first = timed(drive)
    _, second = timed(drive)
    same_x = bool(np.array_equal(np.asarray(rec_g.x), np.asarray(rec_s.x)))
    rows.append(
        {"way": "GPC alone (the batch's rollout)", "first_s": first, "second_s": second, "states_equal": same_x}
    )
    print(rows[-1], flush=True)
    for block in (int(b) for b in args.blocks.split(",")):
        lab, first = timed(lambda b=block: training.shadow_labels(rp, rec_g, b))
        _, second = timed(lambda b=block: training.shadow_labels(rp, rec_g, b))
        d = np.abs(lab - ref)[np.isfinite(ref).all(-1)]
        rows.append(
            {
                "way": f"batch, blocks of {block}",
                "first_s": first,
                "second_s": second,
                "labels_equal": bool(np.array_equal(lab, ref, equal_nan=True)),
                "diff_median": float(np.median(d)),
                "diff_p99": float(np.percentile(d, 99)),
                "diff_max": float(d.max()),
            }
        )
        print(rows[-1], flush=True)
    write_json(OUT, {"run_dir": str(args.run_dir), "envs": int(envs.n_envs), "steps": T, "rows": rows})


if __name__ == "__main__":
    main()
