"""GPC/MPC cost ratios of finished runs under one reference cost, whatever cost they trained with.

A run with a softer collision term (``cost.k`` below 20) scores both controllers with that cost,
whose collision term is large at moderate distances that both pay: the denominator grows and
every ratio moves towards 1 by construction, not only by better imitation. This re-runs each
run's GPC alone (its checkpointed controller, the env split it trained on) on its held-out
environments and scores the same trajectories under a reference cost (default: the run's cost
with ``k = 20``), beside the run's own cost:

* ``own``: GPC / MPC under the run's cost (equal to the run's ``cost_ratio_median``, checked);
* ``ref, same expert``: GPC / the run's own MPC, both rescored under the reference cost;
* ``ref, k-ref expert``: GPC rescored / the MPC that optimises the reference cost itself (its data
  set generated or reused from the cache) — is the GPC a better controller *for the reference
  task* than another run's GPC, whatever its expert optimised;
* collisions and the GPC's tracking RMSE over the MPC's (cost-free).

Costs are summed over the 400 decision steps (the final state left out, for both controllers).

``python benchmarks/rescore.py RUN_DIR [RUN_DIR ...] [--k-ref 20] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from collision_steepness import ds_rescored, rescored  # noqa: E402
from imitation import RESULTS, load_run  # noqa: E402

from gpcjax import dataset, gpc, scenarios, sim  # noqa: E402
from gpcjax.experiments import closed_loop, pipeline  # noqa: E402
from gpcjax.runio import write_text  # noqa: E402


def rescore_run(run_dir: Path, k_ref: float) -> dict:
    rp, ctrl, _, ds, train, test = load_run(run_dir)
    ref_cost = rp.cost._replace(k=k_ref)
    envs = scenarios.take(pipeline.build_envs(rp), test)
    spm = closed_loop.sim_params(rp, ctrl.spec)
    rec = sim.rollout(gpc.gpc_policy(False), ctrl, envs, rp.robot, rp.cost, spm)
    T = spm.n_steps
    g_ref = rescored(ref_cost, rec.x[:, :T], rec.ref[:, :T], rec.obstacle[:, :T])
    g_own = np.asarray(rec.cost[:, :T]).sum(axis=1)
    m_own = ds.cost[test].sum(axis=1)
    m_ref = ds_rescored(ds, ref_cost, test)
    ds_ref = dataset.generate(replace(pipeline.dataset_spec(rp), cost=ref_cost), rp.cache_dir / "datasets")
    m_refexp = ds_rescored(ds_ref, ref_cost, test)
    s = {k: np.asarray(v) for k, v in sim.summarize(rec, rp.scenario.collision_radius).items()}
    metrics = json.loads((run_dir / "metrics.json").read_text())
    full_ratio = s["total_cost"] / ds.total_cost[test]
    if not np.isclose(np.median(full_ratio), metrics["closed_loop"]["cost_ratio_median"], rtol=1e-9):
        raise AssertionError(f"{run_dir}: the rerun GPC closed loop does not reproduce the run's ratio")
    return {
        "run": str(run_dir),
        "k": rp.cost.k,
        "seed": rp.seed,
        "own": float(np.median(g_own / m_own)),
        "own_p90": float(np.percentile(g_own / m_own, 90)),
        "ref_same": float(np.median(g_ref / m_ref)),
        "ref_same_p90": float(np.percentile(g_ref / m_ref, 90)),
        "ref_expert": float(np.median(g_ref / m_refexp)),
        "ref_expert_p90": float(np.percentile(g_ref / m_refexp, 90)),
        "mpc_vs_ref_expert": float(np.median(m_ref / m_refexp)),
        "collisions": int(s["collision"].sum()),
        "rmse_ratio": float(np.median(s["tracking_rmse"] / ds.tracking_rmse[test])),
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dirs", type=Path, nargs="+")
    ap.add_argument("--k-ref", type=float, default=20.0, help="collision steepness of the reference cost (1/m)")
    ap.add_argument("--out", type=Path, default=RESULTS / "rescore.md")
    args = ap.parse_args(argv)
    rows = []
    for d in args.run_dirs:
        r = rescore_run(d, args.k_ref)
        rows.append(r)
        print(r, flush=True)
    lines = [
        f"# GPC/MPC ratios under one reference cost (k = {args.k_ref:g}; `benchmarks/rescore.py`)",
        "",
        "`python benchmarks/rescore.py " + " ".join(str(d) for d in args.run_dirs) + f" --k-ref {args.k_ref:g}` on "
        "this 2-core CPU: each run's checkpointed GPC alone on its held-out environments (env split), medians and "
        "p90 over them; costs summed over the 400 decision steps. own: GPC / MPC under the run's cost; ref, same "
        "expert: both rescored under the reference cost; ref, k-ref expert: the GPC rescored over the MPC that "
        "optimises the reference cost; MPC / k-ref expert: the run's expert itself against that MPC, under the "
        "reference cost; RMSE: GPC tracking RMSE / MPC's.",
        "",
        "| run | k | seed | own | own p90 | ref, same expert | p90 | ref, k-ref expert | p90 | MPC / k-ref expert "
        "| GPC collisions | RMSE GPC / MPC |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['run']} | {r['k']:g} | {r['seed']} | {r['own']:.3f} | {r['own_p90']:.3f} | {r['ref_same']:.3f} | "
            f"{r['ref_same_p90']:.3f} | {r['ref_expert']:.3f} | {r['ref_expert_p90']:.3f} | "
            f"{r['mpc_vs_ref_expert']:.3f} | {r['collisions']} | {r['rmse_ratio']:.3f} |"
        )
    write_text(args.out, "\n".join(lines) + "\n")
    print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
