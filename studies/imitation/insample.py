"""In-sample imitation by kernel: an exact GP of all the MPC's decisions in six short environments
through their encounters, driving those same environments (:mod:`gpcjax.experiments.insample`).

``python benchmarks/insample.py [--kernels rbf,matern52,matern32,rq]`` writes
``benchmarks/results/insample.md``: per kernel the GPC/MPC total-cost ratio of every environment,
collisions and the closest approach. No held-out data and no sparse approximation are involved,
so a kernel that loses here cannot imitate the expert even where it has every label.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import gpcjax  # noqa: F401  (float64)
from gpcjax.experiments.insample import SCENARIO, in_sample
from gpcjax.runio import write_text

OUT = Path(__file__).resolve().parent / "results" / "insample.md"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kernels", default="rbf,matern52,matern32,rq")
    args = ap.parse_args(argv)
    kernels = args.kernels.split(",")
    lines = [
        "# In-sample imitation by kernel (`benchmarks/insample.py`)",
        "",
        f"`python benchmarks/insample.py --kernels {args.kernels}` on this 2-core CPU. Environments: the "
        f"{2 * len(SCENARIO.trajectories)} of trajectories {', '.join(SCENARIO.trajectories)} (robot and obstacle "
        f"pairs), {SCENARIO.n_steps} steps each through the encounter; exact GP (ML-II, 50 Adam steps) on every "
        "MPC decision there, the features' defaults (body frame, encounter features); the GPC alone then drives "
        "the same environments from the same states. s: wall seconds of the kernel's row (fit, closed loops, "
        "compile; a shared machine's)",
        "",
        "| kernel | GPC/MPC total cost per environment | median | max | collisions | closest (m) | s |",
        "|---|---|---|---|---|---|---|",
    ]
    for k in kernels:
        t0 = time.perf_counter()
        r = in_sample(k)
        ratio = r["ratio"]
        lines.append(
            f"| {k} | {', '.join(f'{v:.4f}' for v in ratio)} | {np.median(ratio):.4f} | {ratio.max():.4f} | "
            f"{int(r['gpc_collision'].sum())} | {r['gpc_min_distance'].min():.3f} | {time.perf_counter() - t0:.0f} |"
        )
        print(lines[-1], flush=True)
    write_text(OUT, "\n".join(lines) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
