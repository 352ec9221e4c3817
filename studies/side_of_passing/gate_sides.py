"""The side of passing of the default GPC alone against the MPC's, on all the gate's loops (``README.md``).

``PYTHONPATH=<worktree of a1ea32d> python studies/side_of_passing/gate_sides.py [--cache-dir runs/cache] [--seeds 0,1,2]
[--out studies/side_of_passing]`` writes ``gate_loops.json`` (one row per loop, resumed cell by cell) and
``gate_result.md``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np

import gpcjax

gpcjax.setup()

from sides import closest_side  # noqa: E402  (this folder's first diagnostic)

from gpcjax import dataset, scenarios  # noqa: E402
from gpcjax.cli import composed, enable_compilation_cache  # noqa: E402
from gpcjax.config import parse  # noqa: E402
from gpcjax.experiments import loops, training  # noqa: E402
from gpcjax.experiments.stages import build_envs, dataset_spec  # noqa: E402
from gpcjax.runio import write_text  # noqa: E402

SPLITS = ("env", "trajectory")
JUDGE_SEED = 2000  # the gate's


def passing(x: np.ndarray, obstacle: np.ndarray, planar) -> dict[str, np.ndarray]:
    """Per loop (leading axis E) of states ``x`` (E, T, nx) and obstacle states (E, T, 4): the closest approach's
    step, distance and side (:func:`sides.closest_side` against the robot's own direction of motion)."""
    p, v = x[..., [planar[0], planar[1]]], x[..., [planar[3], planar[4]]]
    t, dist, side = closest_side(p, obstacle[..., :2], np.arctan2(v[..., 1], v[..., 0]))
    return {"t": t, "dist": dist, "side": side.astype(int)}


def cell_rows(rp, split: str) -> list[dict]:
    quiet = lambda *_: None  # noqa: E731
    envs = build_envs(rp)
    spec = dataset_spec(rp)
    ds = dataset.generate(spec, rp.cache_dir / "datasets", progress=False)
    train, test = training.split_rows(ds, rp.scenario, split, rp.gpc.test_fraction, rp.seed)
    model, _ = training.train_gpc(rp, ds, envs, train, rp.gp, rp.features, rp.gpc, spec.key, log=quiet)
    judge = training.validation_set(rp, ds, train, JUDGE_SEED, log=quiet)
    jds = dataset.generate(replace(spec, modified_seed=JUDGE_SEED), rp.cache_dir / "datasets", progress=False)
    jrows = np.nonzero(np.isin(jds.env_id, ds.env_id[train]))[0]
    planar = tuple(rp.robot.planar)
    out = []
    for name, loop_envs, mpc_x, mpc_obs, mpc_cost, env_id in (
        ("held out", scenarios.take(envs, test), ds.x[test], ds.obstacle[test], ds.total_cost[test], ds.env_id[test]),
        ("judge", judge.envs, jds.x[jrows], jds.obstacle[jrows], judge.mpc_total_cost, np.arange(len(jrows))),
    ):
        res = loops.closed_loops(rp, model, ds.cost[train], loop_envs, rp.features, rp.gpc, supervised=False)
        rec = res["rec_gpc"]
        T = mpc_x.shape[1]
        g = passing(np.asarray(rec.x)[:, :T], np.asarray(rec.obstacle)[:, :T], planar)
        m = passing(mpc_x, mpc_obs, planar)
        for i in range(len(env_id)):
            out.append({
                "cell": f"{rp.seed}/{split}", "set": name, "env": int(env_id[i]),
                "ratio": float(res["gpc"]["total_cost"][i] / mpc_cost[i]),
                "collision": bool(res["gpc"]["collision"][i]),
                "gpc_side": int(g["side"][i]), "gpc_dist": float(res["gpc"]["min_obstacle_distance"][i]),
                "gpc_t": int(g["t"][i]), "mpc_side": int(m["side"][i]), "mpc_dist": float(m["dist"][i]),
                "mpc_t": int(m["t"][i]),
            })  # fmt: skip
    return out


def summary(rows: list[dict]) -> dict:
    r = np.array([x["ratio"] for x in rows])
    other = np.array([x["gpc_side"] != x["mpc_side"] for x in rows])
    coll = np.array([x["collision"] for x in rows])
    d = np.array([x["gpc_dist"] for x in rows])
    out = {"loops": len(rows), "other_side": int(other.sum()), "collisions": int(coll.sum())}
    for name, mask in (("same", ~other), ("other", other)):
        out[name] = {
            "loops": int(mask.sum()),
            "median": float(np.median(r[mask])) if mask.any() else None,
            "p90": float(np.quantile(r[mask], 0.9)) if mask.any() else None,
            "collisions": int((coll & mask).sum()),
            "closest_median_m": float(np.median(d[mask])) if mask.any() else None,
        }
    return out


def report(rows: list[dict], commit: str) -> str:
    lines = [
        "# The side of passing: result",
        "",
        f"Computed at `{commit}` (`gate_sides.py`, the gate's models from `runs/cache`).",
        "",
    ]
    lines += [
        "| population | loops | other side | GPC-alone collisions | same side: median / p90 / coll. "
        "| other side: median / p90 / coll. | closest (m), same / other |",
        "|---|---|---|---|---|---|---|",
    ]
    groups = [("pooled", rows)] + [(s, [x for x in rows if x["cell"].endswith(s)]) for s in SPLITS]
    groups += [(n, [x for x in rows if x["set"] == n]) for n in ("held out", "judge")]
    fmt = lambda v: "–" if v is None else f"{v:.3f}"  # noqa: E731
    for name, rs in groups:
        s = summary(rs)
        a, b = s["same"], s["other"]
        lines.append(
            f"| {name} | {s['loops']} | {s['other_side']} ({100 * s['other_side'] / s['loops']:.1f} %) "
            f"| {s['collisions']} "
            f"| {fmt(a['median'])} / {fmt(a['p90'])} / {a['collisions']} | {fmt(b['median'])} / {fmt(b['p90'])} / "
            f"{b['collisions']} | {fmt(a['closest_median_m'])} / {fmt(b['closest_median_m'])} |"
        )
    lines += [
        "",
        "Sides (loops; +1: the obstacle on the robot's left as it passes, −1 on its right; in brackets those with a",
        "cost ratio above 1.5):",
        "",
    ]
    lines += ["| GPC \\ MPC | +1 | −1 |", "|---|---|---|"]
    for g in (1, -1):
        cells = []
        for m in (1, -1):
            sel = [x for x in rows if x["gpc_side"] == g and x["mpc_side"] == m]
            cells.append(f"{len(sel)} ({sum(x['ratio'] > 1.5 for x in sel)})")
        lines.append(f"| {g:+d} | {cells[0]} | {cells[1]} |")
    lines += ["", "GPC-alone collisions (a collision is a closest distance under 0.3 m):", ""]
    lines += [
        "| cell | set | env | ratio | side GPC / MPC | closest GPC (m) | MPC's clearance (m) "
        "| meeting step GPC / MPC |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for x in rows:
        if x["collision"]:
            lines.append(
                f"| {x['cell']} | {x['set']} | {x['env']} | {x['ratio']:.2f} | {x['gpc_side']:+d} / {x['mpc_side']:+d} "
                f"| {x['gpc_dist']:.3f} | {x['mpc_dist']:.3f} | {x['gpc_t']} / {x['mpc_t']} |"
            )
    worst = sorted(rows, key=lambda x: -x["ratio"])[:10]
    lines += [
        "",
        "The ten costliest loops:",
        "",
        "| cell | set | env | ratio | side GPC / MPC | closest GPC (m) | MPC's clearance (m) |",
        "|---|---|---|---|---|---|---|",
    ]
    for x in worst:
        lines.append(
            f"| {x['cell']} | {x['set']} | {x['env']} | {x['ratio']:.2f} | {x['gpc_side']:+d} / {x['mpc_side']:+d} "
            f"| {x['gpc_dist']:.3f} | {x['mpc_dist']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def check(rows: list[dict], cells: dict) -> None:
    """Every loop is the gate's: the same environments, cost ratios and collisions as the scores ``cells``."""
    for cell in {x["cell"] for x in rows}:
        for name in ("held out", "judge"):
            mine = [x for x in rows if x["cell"] == cell and x["set"] == name]
            gate = cells[cell]["gpc"][name]
            assert [x["env"] for x in mine] == gate["env"], (cell, name)
            np.testing.assert_allclose([x["ratio"] for x in mine], gate["ratio"], rtol=1e-12, err_msg=f"{cell} {name}")
            assert [x["collision"] for x in mine] == gate["collision"], (cell, name)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cache-dir", default="runs/cache")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent))
    ap.add_argument("--scores", default="studies/training_cost/gradient_scores.json", help="the gate's scores to match")
    a = ap.parse_args()
    cache, out = Path(a.cache_dir).resolve(), Path(a.out)
    enable_compilation_cache(cache / "jax")
    path = out / "gate_loops.json"
    done = json.loads(path.read_text()) if path.exists() else {"cells": {}}
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=Path(gpcjax.__file__).parent, capture_output=True, text=True
    ).stdout.strip()
    done["commit"] = commit
    for seed in [int(s) for s in a.seeds.split(",")]:
        for split in SPLITS:
            cell = f"{seed}/{split}"
            if cell in done["cells"]:
                continue
            rp = parse(composed(f"seed={seed}", f"cache_dir={cache}", "figures=false"))
            done["cells"][cell] = cell_rows(rp, split)
            print(cell, json.dumps(summary(done["cells"][cell])), flush=True)
            write_text(path, json.dumps(done, indent=1))
    rows = [x for c in done["cells"].values() for x in c]
    check(rows, json.loads(Path(a.scores).read_text())["cells"])
    write_text(out / "gate_result.md", report(rows, commit))
    print(json.dumps(summary(rows)))


if __name__ == "__main__":
    main()
