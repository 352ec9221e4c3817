"""The GPC and its MPC in absolute terms: closed-loop cost against IPOPT's on the gate's held-out sets.

The gate judges each arm's GPC against its own MPC. Here both arms' closed loops are divided by the
paper-class MPC's instead: IPOPT on the OCP written independently in CasADi (:mod:`gpcjax.ipopt`,
warm-started from the shifted plan like the paper's solver), stepped in closed loop on the project's
plant, on every environment held out by some cell of the arms. Per arm: the MPC's data-set closed loop
and the GPC alone (the gate's rows, pooled over the cells' held-out sets) over IPOPT's, median and p90,
with the paired bootstrap of :mod:`gpcjax.gate` for candidate − baseline.

``python studies/multistart/absolute.py BASE_SCORES CAND_SCORES [--base-overrides ...] [--cand-overrides ...]
[--jobs 2] [--out FILE]``: the arms' gate JSON (``benchmarks/gate.py`` writes them to ``runs/gate/``); a row
without its total cost (the gate keeps it since 2026-12-24) is its ratio times its MPC's cost. Each arm's
MPC data set is composed from the overrides it was scored with, or from ``--*-overrides`` where the
default has changed since (``none`` for no override). IPOPT's closed loops are cached under
``runs/cache/expert/`` (one file per environment); ``--ipopt-from FILE`` reads them from an earlier result's
JSON instead (its ``ipopt`` entry: IPOPT's closed loop does not depend on either arm), and refuses where an
environment is missing. The encounter rows: those of the environments of
``benchmarks/expert.py``'s encounter set that some cell held out.
"""

from __future__ import annotations

import argparse
import json
import sys
from functools import partial
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))


def mpc_costs(overrides: list[str], cache: Path) -> dict[int, float]:
    """The arm's MPC data set (from the cache when there): total closed-loop cost per environment id."""
    from gpcjax import dataset
    from gpcjax.cli import composed
    from gpcjax.config import parse
    from gpcjax.experiments.stages import dataset_spec

    rp = parse(composed(f"cache_dir={cache}", "figures=false", *overrides))
    ds = dataset.generate(dataset_spec(rp), cache / "datasets", progress=False)
    return {int(e): float(c) for e, c in zip(np.asarray(ds.env_id), np.asarray(ds.total_cost))}


def ipopt_cost(env_id: int) -> dict[str, float]:
    """IPOPT's closed loop (tol 1e-8) on one default environment: total cost and closest approach."""
    import expert

    import gpcjax
    from gpcjax import ipopt, mpc, scenarios, sim
    from gpcjax.cost import CostParams
    from gpcjax.robot import ddmr

    gpcjax.setup()
    sp, robot, cp = scenarios.ScenarioParams(), ddmr(), CostParams()
    mp = mpc.MPCParams(dt=sp.dt)
    spm = sim.SimParams(dt=sp.dt, n_steps=sp.n_steps, preview=mp.horizon, tau_max=mp.tau_max)
    envs = scenarios.take(scenarios.make_envs(sp, robot), np.array([env_id]))
    key = f"{expert.reference_key(mp, robot, cp, spm)}|default env {env_id}"
    solver = ipopt.IpoptMPC(mp, robot, cp, tol=expert.IPOPT_TOLS[0])
    out = expert.cached(
        f"ipopt-env{env_id}",
        key,
        lambda: expert.stepped_quality(
            partial(ipopt.ipopt_decide, solver), mp, robot, cp, envs, spm, sp.collision_radius
        ),
    )
    return {"total_cost": float(out["total_cost"][0]), "min_dist": float(out["min_dist"][0])}


def encounter_ids() -> np.ndarray:
    """Environment ids of ``benchmarks/expert.py``'s encounter set (the 8 default environments whose
    reference passes closest to the obstacle)."""
    import expert

    from gpcjax import scenarios
    from gpcjax.robot import ddmr

    return np.asarray(expert.environment_sets(scenarios.ScenarioParams(), ddmr())["encounter"].env_id)


def held_out_rows(arm: dict, mpc: dict[int, float]) -> dict[str, np.ndarray]:
    """The arm's GPC-alone rows on every cell's held-out set (cells sorted): env, total cost, collision."""
    env, cost, coll, split = [], [], [], []
    for cell in sorted(arm["cells"]):
        rows = arm["cells"][cell]["gpc"]["held out"]
        total = rows.get("total_cost") or [r * mpc[e] for r, e in zip(rows["ratio"], rows["env"])]
        env += rows["env"]
        cost += total
        coll += rows["collision"]
        split += [cell.split("/")[1]] * len(rows["env"])
    return {
        "env": np.asarray(env),
        "total_cost": np.asarray(cost, float),
        "collision": np.asarray(coll),
        "split": np.asarray(split),
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("base", type=Path)
    ap.add_argument("cand", type=Path)
    ap.add_argument("--base-overrides", nargs="+", default=None)
    ap.add_argument("--cand-overrides", nargs="+", default=None)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--ipopt-from", type=Path, default=None)
    ap.add_argument("--cache-dir", type=Path, default=ROOT / "runs" / "cache")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "absolute.md")
    args = ap.parse_args(argv)
    from joblib import Parallel, delayed

    import gpcjax
    from gpcjax import gate
    from gpcjax.runio import write_text
    from gpcjax.scenarios import ScenarioParams

    gpcjax.setup()
    arms = {"baseline": json.loads(args.base.read_text()), "candidate": json.loads(args.cand.read_text())}
    given = {"baseline": args.base_overrides, "candidate": args.cand_overrides}
    overrides = {
        k: a["overrides"] if given[k] is None else [o for o in given[k] if o != "none"] for k, a in arms.items()
    }
    mpc = {k: mpc_costs(overrides[k], args.cache_dir.resolve()) for k in arms}
    rows = {k: held_out_rows(a, mpc[k]) for k, a in arms.items()}
    if not np.array_equal(rows["baseline"]["env"], rows["candidate"]["env"]):
        raise SystemExit("absolute: the arms were not scored on the same held-out environments")
    envs = sorted(set(rows["baseline"]["env"].tolist()))
    if args.ipopt_from is not None:
        saved = json.loads(args.ipopt_from.read_text())["ipopt"]
        if missing := [e for e in envs if str(e) not in saved]:
            raise SystemExit(f"absolute: {args.ipopt_from} has no IPOPT closed loop of the environments {missing}")
        ref = {e: saved[str(e)] for e in envs}
    else:
        ref = dict(zip(envs, Parallel(n_jobs=args.jobs)(delayed(ipopt_cost)(e) for e in envs)))
    ip_rows = np.array([ref[e]["total_cost"] for e in rows["baseline"]["env"]])
    ip_env = np.array([ref[e]["total_cost"] for e in envs])
    rule = gate.Rule()
    radius = ScenarioParams().collision_radius
    lines = [
        "# Absolute closed-loop cost against IPOPT's (the paper-class MPC)",
        "",
        f"`python studies/multistart/absolute.py {args.base} {args.cand}"
        + "".join(f" --{k[:4]}-overrides {' '.join(v)}" for k, v in given.items() if v is not None)
        + (f" --ipopt-from {args.ipopt_from}" if args.ipopt_from is not None else "")
        + "`."
        f" Baseline MPC `{' '.join(overrides['baseline']) or '(default)'}`,"
        f" candidate MPC `{' '.join(overrides['candidate']) or '(default)'}`."
        f" {len(envs)} distinct held-out environments; {ip_rows.size} GPC-alone rows (every cell's held-out set)."
        f" IPOPT: {sum(r['min_dist'] < radius for r in ref.values())} collisions.",
        "",
        "| figure | baseline | candidate | candidate − baseline (90 % paired interval) |",
        "|---|---|---|---|",
    ]
    for name, b, c in (
        ("MPC / IPOPT, per environment", [mpc["baseline"][e] for e in envs], [mpc["candidate"][e] for e in envs]),
        ("GPC alone / IPOPT, pooled rows", rows["baseline"]["total_cost"], rows["candidate"]["total_cost"]),
    ):
        den = ip_env if len(b) == len(envs) else ip_rows
        for q, label in ((0.5, "median"), (0.9, "p90")):
            s = gate.paired_bootstrap(np.asarray(b) / den, np.asarray(c) / den, q, rule)
            lines.append(
                f"| {name}: {label} | {s['baseline']:.4f} [{s['baseline_ci'][0]:.4f}, {s['baseline_ci'][1]:.4f}] "
                f"| {s['candidate']:.4f} [{s['candidate_ci'][0]:.4f}, {s['candidate_ci'][1]:.4f}] "
                f"| {s['diff']:+.4f} [{s['diff_ci'][0]:+.4f}, {s['diff_ci'][1]:+.4f}] |"
            )
    subsets = {f"the {split} split's rows": rows["baseline"]["split"] == split for split in ("env", "trajectory")}
    subsets["the encounter-set rows"] = np.isin(rows["baseline"]["env"], encounter_ids())
    for label, pick in subsets.items():
        b, c = (rows[k]["total_cost"][pick] / ip_rows[pick] for k in ("baseline", "candidate"))
        s = gate.paired_bootstrap(b, c, 0.5, rule)
        coll = "/".join(str(int(rows[k]["collision"][pick].sum())) for k in ("baseline", "candidate"))
        lines.append(
            f"| GPC alone / IPOPT, {label} ({int(pick.sum())}; collisions {coll}): median | {s['baseline']:.4f} "
            f"[{s['baseline_ci'][0]:.4f}, {s['baseline_ci'][1]:.4f}] | {s['candidate']:.4f} "
            f"[{s['candidate_ci'][0]:.4f}, {s['candidate_ci'][1]:.4f}] "
            f"| {s['diff']:+.4f} [{s['diff_ci'][0]:+.4f}, {s['diff_ci'][1]:+.4f}] |"
        )
    lines.append(
        f"| GPC alone: collisions | {int(rows['baseline']['collision'].sum())} | "
        f"{int(rows['candidate']['collision'].sum())} | |"
    )
    text = "\n".join(lines) + "\n"
    print(text)
    write_text(args.out, text)
    by_env = lambda d: {str(e): v for e, v in d.items()}  # noqa: E731
    figures = {"ipopt": by_env(ref), "mpc": {k: by_env(v) for k, v in mpc.items()}}
    write_text(args.out.with_suffix(".json"), json.dumps(figures, indent=1))


if __name__ == "__main__":
    main()
