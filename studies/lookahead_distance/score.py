"""A look-ahead supervisor with a clearance threshold of its own, scored by RULE.md in this folder.

    python studies/lookahead_distance/score.py select    # the four clearances on select, every seed × split
    python studies/lookahead_distance/score.py judge     # the chosen clearance and both references on judge
    python studies/lookahead_distance/score.py verdict   # the rule's choice and verdict from the scores

The GPCs are those of the baseline runs ``runs/ablation/default/seed{0,1,2}`` (``--runs``): the env split's
from the run's checkpoint, the trajectory split's from the run's GP cache entry times the run's gain (the
env split's rebuilt the same way must reproduce the checkpoint). Scores: ``scores/<set>_seed<s>_<split>.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import gpcjax  # noqa: F401  (float64)
from gpcjax import dataset, gpc, sim
from gpcjax.cli import composed
from gpcjax.config import parse
from gpcjax.experiments.loops import make_controller, sim_params, supervisor_params
from gpcjax.experiments.training import split_rows, validation_set
from gpcjax.gp import checkpoint
from gpcjax.gp import fit as gpfit

HERE = Path(__file__).parent
SCORES = HERE / "scores"
CLEARANCES = (0.4, 0.5, 0.6, 0.7)
SETS = {"select": 1000, "judge": 2000}
SEEDS = (0, 1, 2)
SPLITS = ("env", "trajectory")
STEPS = 10  # the default look-ahead


def baseline_model(cache: Path, rows: np.ndarray, code: str | None) -> tuple[gpfit.GPModel, str]:
    """The default DAgger fit of ``rows`` in the GP cache (4 rounds of 50 steps, kept until the first
    collision, chosen on validation seed 1000), at fingerprint ``code`` if given."""
    hits = []
    for cfg_path in sorted((cache / "gp").glob("*/gp_config.json")):
        m = json.loads(cfg_path.read_text())["metadata"].get("material", {})
        dagger = m.get("dagger") or []
        if m.get("rows") == rows.tolist() and dagger[:3] == [4, 50, "until_collision"] and len(dagger) == 3:
            if code is None or m["code"] == code:
                hits.append((cfg_path.parent, m["code"]))
    if len(hits) != 1:
        raise SystemExit(f"expected one cached default fit of these rows (code {code}), found {len(hits)}")
    return checkpoint.restore(hits[0][0])[0], hits[0][1]


def gpcs(rp, ds: dataset.Dataset, run: Path, seed: int) -> dict[str, tuple[gpfit.GPModel, np.ndarray]]:
    """``{split: (the run's deployed GP, training rows)}``; the env split rebuilt from the cache is
    checked against the run's checkpoint."""
    metrics = json.loads((run / "metrics.json").read_text())
    saved, _ = checkpoint.restore(run / "gp_checkpoint")
    out, code = {}, None
    for split, section in (("env", "gp"), ("trajectory", "gp_trajectory")):
        train, _ = split_rows(ds, rp.scenario, split, rp.gpc.test_fraction, seed)
        model, code = baseline_model(rp.cache_dir, train, code)
        model = gpfit.with_output_gain(model, float(metrics[section]["gain"]))
        out[split] = (model, train)
    X = dataset.training_arrays(ds, rp.features, out["env"][1][:2], slice(0, 50))[0]
    a, b = (np.asarray(gpfit.predict(m, X)[0]) for m in (out["env"][0], saved))
    if not np.allclose(a, b, rtol=0, atol=1e-12):
        raise SystemExit(f"{run}: the cached env-split fit times the gain does not reproduce the checkpoint")
    return out


def cell(rp, ds, model, train, set_seed: int, rules: dict[str, tuple[str, float]]) -> dict:
    """Supervised closed loops of every rule (name → (look-ahead cost or 'paper', clearance)) on the
    training pairs in the modified scenario ``set_seed``."""
    val = validation_set(rp, ds, train, set_seed)
    spm = sim_params(rp, rp.features)
    ctrl = make_controller(rp, model, rp.features, rp.gpc)
    out = {"envs": int(val.envs.n_envs)}
    for name, (cost, d) in rules.items():
        t0 = time.perf_counter()
        p = supervisor_params(rp, ctrl, ds.cost[train], replace(rp.gpc, lookahead_distance=d))
        pol = gpc.supervisor_policy(rp.mpc) if cost == "paper" else gpc.lookahead_supervisor_policy(rp.mpc, STEPS, cost)
        rec = sim.rollout(pol, p, val.envs, rp.robot, rp.cost, spm)
        s = sim.summarize(rec, rp.scenario.collision_radius)
        ratio = np.asarray(s["total_cost"]) / val.mpc_total_cost
        dist = np.asarray(s["min_obstacle_distance"])
        out[name] = {
            "collisions": int(np.asarray(s["collision"]).sum()),
            "share": float(np.asarray(rec.info["use_gpc"]).mean()),
            "cost_ratio_median": float(np.median(ratio)),
            "cost_ratio_p90": float(np.quantile(ratio, 0.9)),
            "closest": dist.round(4).tolist(),
            "threshold": float(p.mu_m - p.alpha * p.sigma_m),
            "seconds": round(time.perf_counter() - t0, 1),
        }
        print(f"  {name}: {json.dumps({k: v for k, v in out[name].items() if k != 'closest'})}", flush=True)
    return out


def load(set_name: str) -> dict[tuple[int, str], dict]:
    return {(s, sp): json.loads((SCORES / f"{set_name}_seed{s}_{sp}.json").read_text()) for s in SEEDS for sp in SPLITS}


def choose(select: dict) -> float | None:
    """RULE.md's choice on select: share ≥ 0.9 everywhere, then fewest collisions, largest p10 of
    the closest distance, largest mean share."""
    ok = [d for d in CLEARANCES if all(c[f"d{d}"]["share"] >= 0.9 for c in select.values())]
    if not ok:
        return None

    def key(d):
        cs = [c[f"d{d}"] for c in select.values()]
        p10 = np.quantile(np.concatenate([c["closest"] for c in cs]), 0.1)
        return (sum(c["collisions"] for c in cs), -p10, -np.mean([c["share"] for c in cs]))

    return min(ok, key=key)


def verdict() -> None:
    select = load("select")
    d = choose(select)
    print(f"chosen on select: d = {d}")
    for dd in CLEARANCES:
        cs = [c[f"d{dd}"] for c in select.values()]
        p10 = np.quantile(np.concatenate([c["closest"] for c in cs]), 0.1)
        print(
            f"  select d = {dd}: collisions {sum(c['collisions'] for c in cs)}, closest p10 {p10:.3f}, "
            f"share min {min(c['share'] for c in cs):.3f} mean {np.mean([c['share'] for c in cs]):.3f}"
        )
    if d is None:
        print("no clearance keeps the share >= 0.9 in every select cell: not adopted")
        return
    if not all((SCORES / f"judge_seed{s}_{sp}.json").exists() for s in SEEDS for sp in SPLITS):
        print("judge not scored yet: python studies/lookahead_distance/score.py judge")
        return
    judge = load("judge")
    name = f"d{d}"
    summary = {}
    for rule in ("paper", "collision", name):
        cs = [c[rule] for c in judge.values()]
        summary[rule] = {
            "collisions": sum(c["collisions"] for c in cs),
            "p10": float(np.quantile(np.concatenate([c["closest"] for c in cs]), 0.1)),
            "min": float(min(min(c["closest"]) for c in cs)),
            "median": float(np.median([c["cost_ratio_median"] for c in cs])),
            "share_min": min(c["share"] for c in cs),
        }
        print(f"  judge {rule}: {summary[rule]}")
    print("\n| seed | split | rule | collisions | GPC share | median | p90 | closest p10 / min |")
    print("|---|---|---|---|---|---|---|---|")
    for (seed, split), c in judge.items():
        for rule in ("paper", "collision", name):
            r = c[rule]
            q = np.quantile(r["closest"], 0.1)
            print(
                f"| {seed} | {split} | {rule} | {r['collisions']} | {r['share']:.4f} | {r['cost_ratio_median']:.4f} | "
                f"{r['cost_ratio_p90']:.4f} | {q:.3f} / {min(r['closest']):.3f} |"
            )
    print()
    acts = any(c[name]["share"] != c["paper"]["share"] for c in judge.values())
    noop = all(c["collision"]["share"] == c["paper"]["share"] for c in judge.values())
    p, cur, new = summary["paper"], summary["collision"], summary[name]
    checks = {
        "acts (a share differs from the paper rule's)": acts,
        f"1. collisions {new['collisions']} <= paper {p['collisions']} and <= current {cur['collisions']}": new[
            "collisions"
        ]
        <= min(p["collisions"], cur["collisions"]),
        f"2. closest p10 {new['p10']:.3f} >= paper {p['p10']:.3f}": new["p10"] >= p["p10"],
        f"3. median of medians {new['median']:.4f} <= paper {p['median']:.4f} + 0.005": new["median"]
        <= p["median"] + 0.005,
        f"4. share >= 0.9 in every cell (min {new['share_min']:.3f})": new["share_min"] >= 0.9,
    }
    for k, v in checks.items():
        print(f"{k}: {v}")
    print(f"current look-ahead a no-op on judge (identical shares to the paper rule in every cell): {noop}")
    print("ADOPTED" if all(checks.values()) else "NOT ADOPTED")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("phase", choices=("select", "judge", "verdict"))
    ap.add_argument("--runs", type=Path, default=Path("runs/ablation/default"))
    args = ap.parse_args()
    if args.phase == "verdict":
        verdict()
        return
    rp = parse(composed())
    ds = dataset.load(Path(json.loads((args.runs / "seed0" / "dataset.json").read_text())["path"]))
    if args.phase == "select":
        rules = {f"d{d}": ("distance", d) for d in CLEARANCES}
    else:
        d = choose(load("select"))
        if d is None:
            raise SystemExit("no clearance was chosen on select (see verdict)")
        rules = {"paper": ("paper", 0.0), "collision": ("collision", 0.0), f"d{d}": ("distance", d)}
    SCORES.mkdir(parents=True, exist_ok=True)
    for seed in SEEDS:
        rp_s = replace(rp, seed=seed)
        for split, (model, train) in gpcs(rp_s, ds, args.runs / f"seed{seed}", seed).items():
            path = SCORES / f"{args.phase}_seed{seed}_{split}.json"
            if path.exists():
                print(f"{path} exists: kept")
                continue
            print(f"{args.phase} seed {seed} {split}", flush=True)
            out = cell(rp_s, ds, model, train, SETS[args.phase], rules)
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(out, indent=1) + "\n")
            tmp.replace(path)


if __name__ == "__main__":
    main()
