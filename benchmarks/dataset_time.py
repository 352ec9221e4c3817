"""Wall time of the default MPC data set (90 environments x 400 steps) from an empty cache.

Usage: ``GPCJAX_CPU_DEVICES=2 python benchmarks/dataset_time.py 20 [key=value ...]`` (the horizon, then
``MPCParams`` fields, e.g. ``starts=1`` or ``encounter_dist=null``; ``null`` is ``None``). Prints one JSON line:
horizon, devices, wall / compute / compile seconds (the last two from the data set's manifest) and the MPC's own
quality (collisions, mean tracking RMSE, mean total cost, minimum obstacle distance), which must not depend on
the number of devices. The one- against two-device timings (2026-12-14) were measured with this script, one
process per (horizon, devices).
"""

import json
import shutil
import sys
import tempfile
import time

import jax

import gpcjax
from gpcjax import dataset as DS
from gpcjax import mpc
from gpcjax import scenarios as S
from gpcjax.cost import CostParams
from gpcjax.robot import ddmr


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] in (["-h"], ["--help"]):
        print(__doc__)
        return
    gpcjax.setup()  # the CLI's process settings: devices per core (GPCJAX_CPU_DEVICES), BLAS threads, dispatch
    H = int(argv[0]) if argv else 10
    overrides = dict(a.split("=", 1) for a in argv[1:])
    mp = mpc.replace_from_text(mpc.MPCParams(horizon=H), overrides)
    spec = DS.DatasetSpec(robot=ddmr(), scenario=S.ScenarioParams(), cost=CostParams(), mpc=mp)
    root = tempfile.mkdtemp(prefix="gpcjax-dstime-")
    try:
        t0 = time.perf_counter()
        ds = DS.generate(spec, root, progress=False)
        wall = time.perf_counter() - t0
        m = DS.manifest(f"{root}/{spec.key}")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print(
        json.dumps(
            dict(
                H=H,
                **overrides,
                devices=jax.device_count(),
                wall=round(wall, 1),
                compute=round(m["compute_seconds_this_run"], 1),
                compile=round(m["compile_seconds_this_run"], 1),
                collisions=int(ds.collision.sum()),
                rmse=float(ds.tracking_rmse.mean()),
                total_cost_mean=float(ds.total_cost.mean()),
                min_dist=float(ds.min_obstacle_distance.min()),
            )
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()
