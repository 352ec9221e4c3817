"""The three MPC→GPC supervisors on a finished run's training and held-out environments.

``python benchmarks/supervisors.py RUN_DIR [RUN_DIR ...] [--quantiles 0,0.9] [--rules paper,...] [--training-only]
[--out FILE]``

For each run (its checkpointed GPC, the env split it trained on) and each threshold — α = 0
(``gpc.alpha``, the paper's) or the α of ``gpc.switch_quantile`` = q — it runs, on the 72
*training* environments (in sample: where a choice between the rules may be made) and on the 18
held-out ones (which must reproduce the run's own ``metrics.json``, checked):

* the paper's rule (``eq:switch_condition`` on ``C_g`` now);
* the look-ahead supervisor checking the predicted *running* cost ``J_x + J_c`` over
  ``gpc.lookahead`` steps (``gpc.lookahead_cost=running``);
* the look-ahead supervisor checking the predicted *collision* term ``J_c`` alone
  (``gpc.lookahead_cost=collision``; ``C_g`` now as the paper's rule).

Reported per rule: GPC share of the steps, median supervised/MPC total-cost ratio, collisions and
the closest approach.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from imitation import RESULTS, load_run  # noqa: E402

from gpcjax import gpc, scenarios, sim  # noqa: E402
from gpcjax.experiments import closed_loop, pipeline  # noqa: E402
from gpcjax.runio import write_text  # noqa: E402

RULES = ("paper", "look-ahead running", "look-ahead collision")


def policy(rule: str, rp):
    if rule == "paper":
        return gpc.supervisor_policy(rp.mpc)
    return gpc.lookahead_supervisor_policy(rp.mpc, rp.gpc.lookahead, rule.split()[-1])


def run_rules(run_dir: Path, quantiles: list[float], rules=RULES, training_only: bool = False) -> list[dict]:
    rp, ctrl, _, ds, train, test = load_run(run_dir)
    envs_all = pipeline.build_envs(rp)
    spm = closed_loop.sim_params(rp, ctrl.spec)
    r = rp.scenario.collision_radius
    metrics = json.loads((run_dir / "metrics.json").read_text())["closed_loop"]
    out = []
    for q in quantiles:
        gp_params = replace(rp.gpc, switch_quantile=None if q == 0 else q, alpha=0.0, std_gate=None)
        sup_p = closed_loop.supervisor_params(rp, ctrl, ds.cost[train], gp_params)
        for where, rows in (("training", train), ("held out", test))[: 1 if training_only else 2]:
            envs = scenarios.take(envs_all, rows)
            for rule in rules:
                rec = sim.rollout(policy(rule, rp), sup_p, envs, rp.robot, rp.cost, spm)
                s = {k: np.asarray(v) for k, v in sim.summarize(rec, r).items()}
                share = np.asarray(rec.info["use_gpc"]).mean(axis=1)
                ratio = s["total_cost"] / ds.total_cost[rows]
                row = {
                    "run": run_dir.name,
                    "seed": rp.seed,
                    "q": q,
                    "alpha": float(sup_p.alpha),
                    "where": where,
                    "rule": rule,
                    "share": float(share.mean()),
                    "median": float(np.median(ratio)),
                    "p90": float(np.percentile(ratio, 90)),
                    "collisions": int(s["collision"].sum()),
                    "closest": float(s["min_obstacle_distance"].min()),
                }
                # the held-out paper rule at the run's own threshold must repeat the run's metrics
                if where == "held out" and rule == "paper" and np.isclose(row["alpha"], metrics["supervisor_alpha"]):
                    if not np.isclose(row["share"], metrics["supervised_gpc_share"], rtol=1e-12):
                        raise AssertionError(f"{run_dir}: the rerun supervisor does not reproduce the run's share")
                out.append(row)
                print(row, flush=True)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dirs", type=Path, nargs="+")
    ap.add_argument("--quantiles", default="0,0.9", help="0: α = 0; q in (0, 1): gpc.switch_quantile = q")
    ap.add_argument("--rules", default=",".join(RULES), help=f"comma-separated, of {list(RULES)}")
    ap.add_argument("--training-only", action="store_true", help="only the training environments (for a choice)")
    ap.add_argument("--out", type=Path, default=RESULTS / "supervisors.md")
    args = ap.parse_args(argv)
    qs = [float(q) for q in args.quantiles.split(",")]
    rules = tuple(args.rules.split(","))
    if bad := [r for r in rules if r not in RULES]:
        ap.error(f"--rules: unknown {bad}; choose from {list(RULES)}")
    rows = [row for d in args.run_dirs for row in run_rules(d, qs, rules, args.training_only)]
    wheres = ("training",) if args.training_only else ("training", "held out")
    lines = [
        "# The MPC→GPC supervisors in and out of sample (`benchmarks/supervisors.py`)",
        "",
        "`python benchmarks/supervisors.py " + " ".join(str(d) for d in args.run_dirs) + f" --quantiles "
        f"{args.quantiles} --rules '{args.rules}'{' --training-only' if args.training_only else ''}` "
        "on this 2-core CPU: each run's checkpointed GPC (env split), on its "
        f"{'training' if args.training_only else 'training and its held-out'} environments; "
        "threshold μ_m − α σ_m with α = 0 (q = 0) or from `gpc.switch_quantile` = q. "
        "Share: GPC steps / all steps; median, p90: supervised / MPC total cost over the environments.",
        "",
        "| seed | q | α | environments | rule | GPC share | median | p90 | collisions | closest (m) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['seed']} | {r['q']:g} | {r['alpha']:.3f} | {r['where']} | {r['rule']} | {r['share']:.3f} | "
            f"{r['median']:.4f} | {r['p90']:.3f} | {r['collisions']} | {r['closest']:.3f} |"
        )
    lines += ["", "Over seeds, median [min–max]:", ""]
    lines += ["| q | environments | rule | GPC share | median | collisions in all |", "|---|---|---|---|---|---|"]
    for q in qs:
        for where in wheres:
            for rule in rules:
                sel = [r for r in rows if r["q"] == q and r["where"] == where and r["rule"] == rule]
                sh, md = np.array([r["share"] for r in sel]), np.array([r["median"] for r in sel])
                lines.append(
                    f"| {q:g} | {where} | {rule} | {np.median(sh):.3f} [{sh.min():.3f}–{sh.max():.3f}] | "
                    f"{np.median(md):.4f} [{md.min():.4f}–{md.max():.4f}] | {sum(r['collisions'] for r in sel)} |"
                )
    write_text(args.out, "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
