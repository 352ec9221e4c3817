"""The default pipeline: environments → MPC data set → GPC trained and evaluated on both splits →
``metrics.json``, ``report.md`` and ``figures/*.png`` in ``run_dir``."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from gpcjax import controller, dataset, plots, scenarios
from gpcjax.config import RunParams
from gpcjax.experiments import report
from gpcjax.experiments.clock import clocked, stage, summary
from gpcjax.experiments.evaluation import evaluate
from gpcjax.experiments.loops import make_controller
from gpcjax.experiments.stages import SHOWCASE, build_envs, dataset_spec, dataset_stage, log, scenario_stage
from gpcjax.runio import update_metrics, write_npz, write_text

__all__ = ["run", "gpc_stage", "build_envs", "dataset_spec", "dataset_stage", "scenario_stage", "log"]


def gpc_stage(rp: RunParams, ds: dataset.Dataset, envs: scenarios.Envs, run_dir: Path) -> dict:
    """GP fit on the training environments, GPC and supervisor on held-out ones, timing."""
    res = evaluate(rp, ds, envs, rp.gp, rp.features, rp.gpc, dataset_spec(rp).key, log=log)
    ctrl = make_controller(rp, res["model"], rp.features, rp.gpc)
    extra = {"dataset": dataset_spec(rp).key, "train_rows": res["train"].tolist()}
    controller.save(res["model"], ctrl, run_dir / "gp_checkpoint", extra)  # controller.restore() runs it
    controller.export_npz(ctrl, run_dir / "gpc_controller.npz")  # for gpcjax.runtime (numpy only)
    for k in ("gp", "closed_loop", "timing"):
        if k in res:  # no timing with gpc.timing_envs=0
            update_metrics(run_dir, k, res[k])
    if rp.figures:
        _heldout_figures(rp, ds, res, run_dir)
    return res


def _heldout_figures(rp: RunParams, ds: dataset.Dataset, res: dict, run_dir: Path) -> None:
    with stage("figures"):
        figs = run_dir / "figures"
        names = scenarios.env_names(rp.scenario)
        test = res["test"]
        i = closest_encounter(ds, test)
        r = int(test[i])
        e = int(ds.env_id[r])
        rec = res["rec_gpc"]
        x_mpc = dataset.path(ds, r)
        plots.environment(
            ds.ref[r, :, 0],
            ds.obstacle[r],
            {"MPC": x_mpc, "GPC": np.asarray(rec.x[i])},
            f"held-out env {e}: {names[e]}",
            figs / "gpc_vs_mpc_heldout.png",
            rp.scenario.collision_radius,
        )
        t = ds.time
        sd = np.sqrt(np.asarray(rec.info["var"][i]))
        nu = ds.tau.shape[-1]  # the robot's inputs (the DDMR's torques in N·m)
        plots.time_series(
            t,
            [
                *((f"τ{j + 1}", {"MPC": ds.tau[r, :, j], "GPC": np.asarray(rec.tau[i, :, j])}) for j in range(nu)),
                ("GP variance", {f"τ{j + 1}": sd[:, j] ** 2 for j in range(nu)}),
            ],
            figs / "gpc_torques_heldout.png",
            f"held-out env {e}: {names[e]} (GPC in closed loop)",
        )
        if "t_mpc" in res:
            plots.histogram(
                {"MPC": res["t_mpc"], "GPC": res["t_gpc"]},
                "per-step compute (ms)",
                figs / "timing_hist.png",
                "per-step compute, one environment at a time",
            )


def closest_encounter(ds: dataset.Dataset, test: np.ndarray) -> int:
    """Index into ``test`` of the held-out environment the MPC passes closest to the obstacle."""
    return int(np.argmin(ds.min_obstacle_distance[test]))


def heldout_record(rp: RunParams, ds: dataset.Dataset, splits: dict[str, dict], run_dir: Path) -> dict[str, np.ndarray]:
    """``heldout.npz`` (written, and returned): per split (``splits``: split → :func:`evaluate`'s result)
    every held-out environment's total-cost ratio against the MPC of the GPC alone (``ratio_gpc_<split>``)
    and of the paper's supervisor (``ratio_sup_<split>``) with its data-set row (``rows_<split>``), and the
    first split's held-out encounter the MPC passes closest (``ref``, ``obstacle``, ``x_mpc``, ``x_gpc``,
    ``x_sup``: (T+1, ·) paths; ``name``; ``collision_radius``): what :func:`gpcjax.plots.heldout_summary` draws."""
    out: dict[str, np.ndarray] = {"splits": np.array(list(splits))}
    for s, res in splits.items():
        out[f"rows_{s}"] = np.asarray(res["test"])
        out[f"ratio_gpc_{s}"] = np.asarray(res["ratio"])
        out[f"ratio_sup_{s}"] = np.asarray(res["ratio_sup"])
    res = next(iter(splits.values()))
    i = closest_encounter(ds, res["test"])
    r = int(res["test"][i])
    out.update(
        ref=ds.ref[r, :, 0],
        obstacle=ds.obstacle[r],
        x_mpc=dataset.path(ds, r),
        x_gpc=np.asarray(res["rec_gpc"].x[i]),
        x_sup=np.asarray(res["rec_sup"].x[i]),
        name=np.array(f"env {int(ds.env_id[r])}: {scenarios.env_names(rp.scenario)[int(ds.env_id[r])]}"),
        collision_radius=np.array(rp.scenario.collision_radius),
    )
    write_npz(run_dir / "heldout.npz", out)
    return out


def run(rp: RunParams, run_dir: Path) -> dict:
    """The default run; ``metrics.json`` gets ``stages``: wall seconds per stage (``<split>/...``
    the fits, closed loops and timing of each split; ``total``)."""
    run_dir = Path(run_dir)
    t0 = time.perf_counter()
    with clocked() as seconds:
        with stage("scenario"):
            envs = build_envs(rp)
            out = {"scenario": scenario_stage(rp, envs, run_dir)}
        with stage("dataset"):
            ds, out["dataset"] = dataset_stage(rp, run_dir)
        with stage(rp.gpc.split):
            res = gpc_stage(rp, ds, envs, run_dir)
        out.update({k: res[k] for k in ("gp", "closed_loop", "timing") if k in res})
        second = rp.gpc.second_split
        if second is not None and second != rp.gpc.split:
            with stage(second):
                res2 = evaluate(
                    rp,
                    ds,
                    envs,
                    rp.gp,
                    rp.features,
                    rp.gpc,
                    dataset_spec(rp).key,
                    split=second,
                    with_timing=False,
                    log=log,
                )
            for k in ("gp", "closed_loop"):
                out[f"{k}_{second}"] = res2[k]
                update_metrics(run_dir, f"{k}_{second}", res2[k])
        splits = {rp.gpc.split: res, **({second: res2} if second is not None and second != rp.gpc.split else {})}
        rec = heldout_record(rp, ds, splits, run_dir)
        if rp.figures:
            plots.heldout_summary(rec, run_dir / "figures" / "heldout.png")
        with stage("report"):
            write_text(run_dir / "report.md", "\n".join(report_lines(rp, out, run_dir)))
    out["stages"] = {**{k: round(v, 3) for k, v in seconds.items()}, "total": round(time.perf_counter() - t0, 3)}
    update_metrics(run_dir, "stages", out["stages"])
    log(f"stages: {summary(seconds)}")
    log(f"done in {time.perf_counter() - t0:.1f} s -> {run_dir}")
    return out


HEADLINE = (  # (column, closed_loop key)
    ("GPC alone / MPC median", "cost_ratio_median"),
    ("p90", "cost_ratio_p90"),
    ("GPC collisions", "gpc_collisions"),
    ("supervisor / MPC median", "supervised_cost_ratio_median"),
    ("supervisor GPC share", "supervised_gpc_share"),
    ("supervisor collisions", "supervised_collisions"),
    ("GPC + filter / MPC median", "barrier_cost_ratio_median"),
    ("GPC + filter collisions", "barrier_collisions"),
)


def report_lines(rp: RunParams, out: dict, run_dir: Path) -> list[str]:
    """``report.md``: the headline (held-out closed loops per split, the speed-up, a held-out
    encounter), then every metrics section and figure."""
    lines = ["# gpcjax run", "", f"experiment: `{rp.experiment.name}`, seed {rp.seed}", "", "## Headline", ""]
    splits = [(out["closed_loop"], out["gp"])]
    second = rp.gpc.second_split
    if second is not None and f"closed_loop_{second}" in out:
        splits.append((out[f"closed_loop_{second}"], out[f"gp_{second}"]))
    lines += report.table(
        ["split", "held-out envs", *(c for c, _ in HEADLINE)],
        [[c["split"], c["test_envs"], *(c.get(k, "—") for _, k in HEADLINE)] for c, _ in splits],
    )
    if "timing" in out:
        t = out["timing"]
        lines += [
            f"Per-step decision: our MPC {t['mpc_step_ms_mean']:.3f} ms, the GPC {t['gpc_step_ms_mean']:.4f} ms "
            f"({t['speedup_mean']:.1f}× faster), one environment at a time.",
            "",
        ]
    if (run_dir / "figures" / "heldout.png").exists():
        lines += report.figure("heldout", "a held-out encounter and every held-out environment's cost ratio")
    if (run_dir / "figures" / "gpc_vs_mpc_heldout.png").exists():
        lines += report.figure("gpc_vs_mpc_heldout", "the held-out environment the MPC passes closest to the obstacle")
    lines += ["# Details", "", "## Scenario", ""]
    lines += report.kv(out["scenario"]) + report.figure("trajectories") + report.figure("environment_0")
    lines += ["## MPC data set", "", *report.kv(out["dataset"]), *report.figure("mpc_all_envs")]
    for n in SHOWCASE:
        lines += report.figure(f"mpc_{n.replace('|', '_vs_')}")
    for sec in ("gp", "closed_loop", "timing"):
        if sec in out:
            lines += [f"## {sec}", "", *report.kv(out[sec])]
    if len(splits) > 1:
        lines += [f"## The {second} split", "", "### gp", "", *report.kv(splits[1][1])]
        lines += ["### closed_loop", "", *report.kv(splits[1][0])]
    for name in ("gpc_torques_heldout", "timing_hist"):
        if (run_dir / "figures" / f"{name}.png").exists():
            lines += report.figure(name)
    return lines
