"""On which side of the obstacle the GPC alone passes, against the MPC on the same environment.

``python studies/side_of_passing/sides.py [--seeds 0,1,2] [--cache-dir runs/cache] [--out FILE] [-- OVERRIDES]``

For each seed × split the pipeline's GPC (DAgger, the validation choice and the gain: the gate's training,
from the cache when the gate ran before) drives every held-out environment alone. At each closed loop's
closest approach to the obstacle the side is the sign of ``t × (p_o − p)``, ``t`` the reference's tangent
there: +1 the obstacle on the robot's left (the robot passes right of it), −1 on its right. The MPC's side is
read off its own closed loop in the data set. Encounters only: environments where the MPC passes within
``--near`` m (default 1.0) of the obstacle's centre. Writes per-environment rows (side of each, closest
distances, cost ratio, collision) and prints the agreement and where the collisions are.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SPLITS = ("env", "trajectory")


def closest_side(p: np.ndarray, po: np.ndarray, theta_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per environment: the step of closest approach, the distance then and the side (±1) of the obstacle
    relative to the reference direction. ``p``, ``po``: (E, T, 2); ``theta_ref``: (E, T)."""
    d = np.hypot(*(po - p).transpose(2, 0, 1))
    k = np.argmin(d, axis=1)
    e = np.arange(len(k))
    r = po[e, k] - p[e, k]
    t = np.stack([np.cos(theta_ref[e, k]), np.sin(theta_ref[e, k])], axis=1)
    return k, d[e, k], np.sign(t[:, 0] * r[:, 1] - t[:, 1] * r[:, 0])


def cell_rows(rp, split: str, near: float) -> list[dict]:
    from gpcjax import dataset, scenarios
    from gpcjax.experiments import loops, training
    from gpcjax.experiments.stages import build_envs, dataset_spec

    envs = build_envs(rp)
    spec = dataset_spec(rp)
    ds = dataset.generate(spec, rp.cache_dir / "datasets", progress=False)
    train, test = training.split_rows(ds, rp.scenario, split, rp.gpc.test_fraction, rp.seed)
    quiet = lambda *_: None  # noqa: E731
    model, _ = training.train_gpc(rp, ds, envs, train, rp.gp, rp.features, rp.gpc, spec.key, log=quiet)
    held = scenarios.take(envs, test)
    out = loops.closed_loops(rp, model, ds.cost[train], held, rp.features, rp.gpc, supervised=False)
    rec = out["rec_gpc"]
    pl = rp.robot.planar
    xg, og, rg = (np.asarray(a) for a in (rec.x, rec.obstacle, rec.ref))
    kg, dg, sg = closest_side(xg[..., pl[:2]], og[..., :2], rg[..., 2])
    xm, om, rm = ds.x[test], ds.obstacle[test], ds.ref[test][:, :, 0, :]
    km, dm, sm = closest_side(xm[..., pl[:2]], om[..., :2], rm[..., 2])
    ratio = np.asarray(out["gpc"]["total_cost"]) / ds.total_cost[test]
    coll = np.asarray(out["gpc"]["collision"])
    return [
        {
            "env": int(ds.env_id[test][i]),
            "mpc_side": int(sm[i]),
            "gpc_side": int(sg[i]),
            "mpc_closest": float(dm[i]),
            "gpc_closest": float(dg[i]),
            "mpc_step": int(km[i]),
            "gpc_step": int(kg[i]),
            "ratio": float(ratio[i]),
            "collision": bool(coll[i]),
            "encounter": bool(dm[i] < near),
        }
        for i in range(len(test))
    ]


def summary(cells: dict[str, list[dict]]) -> list[str]:
    rows = [r for rs in cells.values() for r in rs if r["encounter"]]
    far = sum(r["collision"] for rs in cells.values() for r in rs if not r["encounter"])
    lines = [
        f"{len(rows)} encounters (MPC within the --near distance) in {len(cells)} cells; collisions elsewhere: {far}"
    ]
    for split in SPLITS:
        sub = [r for c, rs in cells.items() if c.endswith(split) for r in rs if r["encounter"]]
        if not sub:
            continue
        other = [r for r in sub if r["gpc_side"] != r["mpc_side"]]
        same = [r for r in sub if r["gpc_side"] == r["mpc_side"]]
        med = lambda rs: float(np.median([r["ratio"] for r in rs])) if rs else float("nan")  # noqa: E731
        lines.append(
            f"{split}: {len(other)} of {len(sub)} pass on the other side than the MPC "
            f"(cost ratio median {med(other):.3f}, collisions {sum(r['collision'] for r in other)}); "
            f"same side: median {med(same):.3f}, collisions {sum(r['collision'] for r in same)}; "
            f"GPC closest approach median {np.median([r['gpc_closest'] for r in sub]):.3f} m "
            f"(MPC {np.median([r['mpc_closest'] for r in sub]):.3f} m)"
        )
    return lines


def main(argv: list[str]) -> int:
    cut = argv.index("--") if "--" in argv else len(argv)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--cache-dir", default="runs/cache")
    ap.add_argument("--near", type=float, default=1.0)
    ap.add_argument("--out", type=Path, default=None)
    opts = ap.parse_args(argv[:cut])
    overrides = argv[cut + 1 :]
    import gpcjax

    gpcjax.setup()
    from gpcjax.cli import composed, enable_compilation_cache
    from gpcjax.config import parse
    from gpcjax.runio import write_text

    cache = Path(opts.cache_dir).resolve()
    enable_compilation_cache(cache / "jax")
    cells = {}
    for seed in (int(s) for s in opts.seeds.split(",")):
        for split in SPLITS:
            rp = parse(composed(f"seed={seed}", f"cache_dir={cache}", "figures=false", *overrides))
            cells[f"{seed}/{split}"] = cell_rows(rp, split, opts.near)
            print("\n".join(summary({f"{seed}/{split}": cells[f"{seed}/{split}"]})), flush=True)
    lines = summary(cells)
    print("\n".join(lines))
    if opts.out is not None:
        write_text(
            opts.out,
            json.dumps({"overrides": overrides, "near": opts.near, "cells": cells, "summary": lines}, indent=1),
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
