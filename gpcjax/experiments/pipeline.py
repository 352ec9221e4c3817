"""The default pipeline: environments → closed loops → report.

Stages write into ``run_dir``: ``figures/*.png``, ``metrics.json`` (only computed keys) and
``report.md``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from gpcjax import plots, scenarios, sim
from gpcjax.config import RunParams
from gpcjax.policies import TRACKER, TrackerParams
from gpcjax.runio import update_metrics, write_text


def log(msg: str) -> None:
    print(f"[gpcjax {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def build_envs(rp: RunParams) -> scenarios.Envs:
    envs = scenarios.make_envs(rp.scenario, rp.robot)
    if rp.envs is not None:
        envs = scenarios.select(envs, rp.envs, rp.scenario)
    return envs


def scenario_stage(rp: RunParams, envs: scenarios.Envs, run_dir: Path) -> dict:
    """Figures of the references and an environment; the obstacle-interaction share."""
    sp = rp.scenario
    d_min = np.asarray(scenarios.obstacle_interaction(envs, sp))
    share = float(np.mean(d_min < sp.collision_radius))
    log(
        f"{envs.n_envs} environments, {sp.n_steps} steps each; obstacle within "
        f"{sp.collision_radius} m of the reference in {100 * share:.0f}% of them"
    )
    metrics = {"n_envs": envs.n_envs, "n_steps": sp.n_steps, "obstacle_interaction_share": share}
    if rp.figures:
        n = sp.n_steps + 1
        refs = [
            np.asarray(scenarios.reference(t, sp.dt, sp.n_steps, 0, sp.duration)) for t in scenarios._trajectories(sp)
        ]
        plots.trajectories(refs, sp.trajectories, run_dir / "figures" / "trajectories.png")
        # a baseline closed loop (the feedback-linearising tracker, which ignores the obstacle)
        spm = sim.SimParams(dt=sp.dt, n_steps=sp.n_steps, preview=0, tau_max=rp.tau_max)
        rec = sim.rollout(TRACKER, TrackerParams(robot=rp.robot), envs, rp.robot, rp.cost, spm)
        names = scenarios.env_names(sp)
        e0 = 0
        plots.environment(
            np.asarray(envs.ref[e0, :n]),
            np.asarray(envs.obstacle[e0, :n]),
            {"tracker (ignores obstacle)": np.asarray(rec.x[e0])},
            f"environment {int(envs.env_id[e0])}: {names[int(envs.env_id[e0])]}",
            run_dir / "figures" / "environment_0.png",
            sp.collision_radius,
        )
        s = sim.summarize(rec, sp.collision_radius)
        metrics["tracker_tracking_rmse_mean"] = float(np.mean(s["tracking_rmse"]))
    update_metrics(run_dir, "scenario", metrics)
    return metrics


def run(rp: RunParams, run_dir: Path) -> dict:
    run_dir = Path(run_dir)
    t0 = time.perf_counter()
    envs = build_envs(rp)
    out = {"scenario": scenario_stage(rp, envs, run_dir)}
    lines = [
        "# gpcjax run",
        "",
        f"experiment: `{rp.experiment}`",
        "",
        "## Scenario",
        "",
        "| key | value |",
        "|---|---|",
    ]
    lines += [f"| {k} | {v:.4g} |" if isinstance(v, float) else f"| {k} | {v} |" for k, v in out["scenario"].items()]
    lines += ["", "![trajectories](figures/trajectories.png)", "", "![environment](figures/environment_0.png)", ""]
    write_text(run_dir / "report.md", "\n".join(lines))
    log(f"done in {time.perf_counter() - t0:.1f} s -> {run_dir}")
    return out
