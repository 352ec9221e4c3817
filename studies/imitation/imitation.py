"""Where the GPC fails to imitate the MPC: a diagnosis of one finished pipeline run.

``python benchmarks/imitation.py RUN_DIR [RUN_DIR ...] [--out benchmarks/results/imitation.md]``

``RUN_DIR`` is a run folder of ``python -m gpcjax`` (or one job of a multirun): its
``gp_checkpoint`` (the controller and the training rows), ``dataset.json`` (the MPC data set) and
``.hydra/config.yaml``. For each run it measures, on the env split the run trained on:

1. **Offline torque error by state class**: the GP mean against the MPC's labels, in sample (the
   training environments' MPC data) and held out, for *tracking* states and *encounter* states
   (robot–obstacle distance below ``--near`` m), with the share of saturated labels
   (|τ| ≥ 0.9 τ_max) in each class and the *gain*: the least-squares slope of the GP's torque on
   the MPC's (1: the GP reproduces the size of the MPC's actions; below 1: it shrinks them, as a
   smoother with a large noise variance does to the sharp evasive pulses).
2. **Are the labels a function of the GP's inputs?** Every encounter state's nearest neighbour
   among the training states of *other* environments, in the GP's own metric (standardised
   inputs divided by the learnt ARD length scales of that torque). If neighbours at a small
   distance carry very different torques (the MPC swerving left in one environment and right in
   another from nearly the same input), no smooth regression of these inputs can imitate it: a GP
   averages them. Reported: the median label difference |Δτ|/τ_max of neighbour pairs and the
   share of *opposite saturated* pairs (both |τ| ≥ 0.5 τ_max, opposite signs), binned by
   distance, beside the same for tracking states.
3. **Where closed loops fail**: the GPC alone on the held-out environments; its excess running
   cost over the MPC's closed loop, split into before the meeting (t < t* − 2 s), the approach
   (t* − 2 … t*), the return (t* … t* + 2 s), late (… t* + 4 s) and after; when each controller is
   farthest from the reference in that window; the time its path first leaves the MPC's by 0.3 m,
   relative to t*; collisions.

Figures go to ``benchmarks/results/imitation/``; the table to ``--out`` (and stdout).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

import gpcjax  # noqa: F401  (float64)
from gpcjax import controller, dataset, features, gpc, scenarios, sim
from gpcjax.config import parse
from gpcjax.experiments import closed_loop, pipeline
from gpcjax.gp import fit as gpfit
from gpcjax.runio import write_text

RESULTS = Path(__file__).resolve().parent / "results"
BINS = (0.0, 0.5, 1.0, 2.0, 4.0, np.inf)  # neighbour distance bins, in ARD length-scale units


def load_run(run_dir: Path):
    """(RunParams, controller, GP model, data set, train rows, test rows) of a finished run."""
    cfg = OmegaConf.to_container(OmegaConf.load(run_dir / ".hydra" / "config.yaml"), resolve=True)
    rp = parse(cfg)
    ctrl, model, meta = controller.restore(run_dir / "gp_checkpoint")
    ds = dataset.load(Path(json.loads((run_dir / "dataset.json").read_text())["path"]))
    train = np.asarray(meta["metadata"]["train_rows"], int)
    test = np.setdiff1d(np.arange(ds.n_envs), train)
    return rp, ctrl, model, ds, train, test


def states(ds: dataset.Dataset, spec: features.FeatureSpec, rows: np.ndarray):
    """Features (n, d), labels (n, 2), robot–obstacle distance (n,), environment row (n,)."""
    X, Y = dataset.training_arrays(ds, spec, rows)
    d = np.linalg.norm(ds.x[rows, :, :2] - ds.obstacle[rows, :, :2], axis=-1).ravel()
    env = np.repeat(rows, ds.x.shape[1])
    return X, Y, d, env


def near_rows(ds: dataset.Dataset, rows: np.ndarray, near_m: float) -> np.ndarray:
    """(n,) mask of the ``rows``' states (environment-major) with the obstacle within ``near_m`` m."""
    return np.linalg.norm(ds.x[rows, :, :2] - ds.obstacle[rows, :, :2], axis=-1).ravel() < near_m


def gpc_alone(
    rp,
    ctrl,
    ds: dataset.Dataset,
    envs_all: scenarios.Envs,
    rows: np.ndarray,
    policy: sim.Policy | None = None,
    spec: features.FeatureSpec | None = None,
) -> str:
    """``median / p90 / collisions`` of the GPC-alone / MPC total-cost ratio on the data set's ``rows``
    (``envs_all``: the run's environments, ``pipeline.build_envs(rp)``). ``policy`` (default: the
    GPC, mean only) runs with ``ctrl`` as its params; ``spec``: its features (default ``ctrl.spec``)."""
    val = closed_loop.Validation(scenarios.take(envs_all, rows), ds.total_cost[rows])
    s = closed_loop.gpc_alone_score(rp, ctrl, val, policy, spec)
    return f"{s['cost_ratio_median']:.3f} / {s['cost_ratio_p90']:.2f} / {s['collisions']}"


def gain(pred: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least-squares slope of ``pred`` on ``y`` per column (n, o) → (o,): 1 = the size of the MPC's
    actions, below 1 = shrunk (as a smoother with a large noise variance shrinks evasive pulses)."""
    yc, pc = y - y.mean(0), pred - pred.mean(0)
    return np.sum(yc * pc, 0) / np.sum(yc * yc, 0)


def error_table(model, X, Y, near, tau_max) -> dict[str, dict[str, float]]:
    mu = np.asarray(gpfit.predict(model, X)[0])
    out = {}
    for name, m in (("tracking", ~near), ("encounter", near)):
        e = mu[m] - Y[m]
        out[name] = {
            "share": float(m.mean()),
            "rmse": float(np.sqrt(np.mean(e**2))),
            "saturated": float(np.mean(np.abs(Y[m]) >= 0.9 * tau_max)),
            "gain": [float(g) for g in gain(mu[m], Y[m])],
        }
    return out


def neighbours(ctrl, X, Y, env, query: np.ndarray, k_out: int, chunk: int = 512):
    """For each query row: distance (GP metric of torque ``k_out``) to its nearest training state
    of another environment, and that neighbour's label."""
    s = (X - np.asarray(ctrl.x_mean)) / np.asarray(ctrl.x_std) * np.asarray(ctrl.inv_ls)[k_out]
    sq = np.sum(s * s, axis=1)
    dist, lab = np.empty(len(query)), np.empty(len(query))
    for a in range(0, len(query), chunk):
        q = query[a : a + chunk]
        d2 = sq[q, None] + sq[None, :] - 2.0 * s[q] @ s.T
        d2[env[q, None] == env[None, :]] = np.inf  # not the same environment's own trajectory
        j = np.argmin(d2, axis=1)
        dist[a : a + chunk] = np.sqrt(np.maximum(d2[np.arange(len(q)), j], 0.0))
        lab[a : a + chunk] = Y[j, k_out]
    return dist, lab


def consistency(ctrl, X, Y, env, near, tau_max, n_query: int, seed: int = 0) -> dict:
    """Label disagreement of nearest neighbours, binned by their distance, per state class."""
    rng = np.random.default_rng(seed)
    out = {}
    for name, m in (("tracking", ~near), ("encounter", near)):
        idx = np.flatnonzero(m)
        q = np.sort(rng.choice(idx, min(n_query, idx.size), replace=False))
        rows = []
        for k in range(Y.shape[1]):
            dist, lab = neighbours(ctrl, X, Y, env, q, k)
            a, b = Y[q, k], lab
            diff = np.abs(a - b) / tau_max
            opp = (np.abs(a) >= 0.5 * tau_max) & (np.abs(b) >= 0.5 * tau_max) & (a * b < 0)
            rows.append((dist, diff, opp))
        dist = np.concatenate([r[0] for r in rows])
        diff = np.concatenate([r[1] for r in rows])
        opp = np.concatenate([r[2] for r in rows])
        bins = []
        for lo, hi in zip(BINS[:-1], BINS[1:]):
            sel = (dist >= lo) & (dist < hi)
            if sel.any():
                bins.append((lo, hi, int(sel.sum()), float(np.median(diff[sel])), float(opp[sel].mean())))
        out[name] = {
            "median_distance": float(np.median(dist)),
            "median_diff": float(np.median(diff)),
            "opposite_share": float(opp.mean()),
            "bins": bins,
        }
    return out


def closed_loop_failures(rp, ctrl, ds, test) -> dict:
    """The GPC alone on the held-out environments against the MPC's closed loop there."""
    envs = scenarios.take(pipeline.build_envs(rp), test)
    rec = sim.rollout(gpc.gpc_policy(False), ctrl, envs, rp.robot, rp.cost, closed_loop.sim_params(rp, ctrl.spec))
    T = ds.x.shape[1]
    c_g = np.asarray(rec.cost)[:, :T]
    c_m = ds.cost[test]
    t = ds.time[None, :] - np.asarray(envs.t_meet)[:, None]  # time relative to the meeting
    excess = c_g - c_m
    win = {
        "before": t < -2.0,
        "approach": (t >= -2.0) & (t < 0.0),
        "return": (t >= 0.0) & (t < 2.0),
        "late": (t >= 2.0) & (t <= 4.0),
        "after": t > 4.0,
    }
    total = excess.sum()
    shares = {k: float(excess[m].sum() / total) if total != 0 else float("nan") for k, m in win.items()}
    dev = np.linalg.norm(np.asarray(rec.x)[:, :T, :2] - ds.x[test, :, :2], axis=-1)
    first = np.array([t[i, np.argmax(dev[i] > 0.3)] if (dev[i] > 0.3).any() else np.nan for i in range(len(test))])
    # when each controller is farthest from the reference within the encounter window (t* − 2 … t* + 4 s)
    ref = np.asarray(rec.ref)[:, :T, :2]
    near = (t >= -2.0) & (t <= 4.0)
    peak = {}
    for k, x in (("gpc", np.asarray(rec.x)[:, :T, :2]), ("mpc", ds.x[test, :, :2])):
        off = np.where(near, np.linalg.norm(x - ref, axis=-1), -np.inf)
        peak[k] = t[np.arange(len(test)), np.argmax(off, axis=1)]
    summ = {k: np.asarray(v) for k, v in sim.summarize(rec, rp.scenario.collision_radius).items()}
    ratio = summ["total_cost"] / ds.total_cost[test]
    return {
        "excess_share": shares,
        "ratio": ratio,
        "collisions": int(summ["collision"].sum()),
        "min_distance": float(summ["min_obstacle_distance"].min()),
        "first_departure": first,
        "peak_deviation_time": peak,
        "t_rel": t,
        "excess": excess,
    }


def figures(name: str, cons: dict, fail: dict, out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    for cls, c in cons.items():
        mid = [min(lo + 0.5 * (hi - lo), lo + 1.0) if np.isfinite(hi) else lo + 1.0 for lo, hi, *_ in c["bins"]]
        ax[0].plot(mid, [b[3] for b in c["bins"]], "o-", label=f"{cls}: median |Δτ|/τ_max")
        ax[0].plot(mid, [b[4] for b in c["bins"]], "s--", label=f"{cls}: opposite saturated share")
    ax[0].set_xlabel("distance to the nearest state of another env (ARD length scales)")
    ax[0].set_title("are the labels a function of the inputs?")
    ax[0].legend(fontsize=7)
    t, ex = fail["t_rel"], fail["excess"]
    grid = np.arange(-6.0, 12.01, 0.1)
    curves = np.stack([np.interp(grid, t[i], np.cumsum(ex[i]), left=np.nan, right=np.nan) for i in range(len(t))])
    for c in curves:
        ax[1].plot(grid, c, color="0.7", lw=0.7)
    ax[1].plot(grid, np.nanmedian(curves, axis=0), color="C3", lw=2, label="median over held-out envs")
    ax[1].axvspan(-2, 4, color="C1", alpha=0.15, label="encounter window")
    ax[1].set_xlabel("time relative to the meeting t* (s)")
    ax[1].set_ylabel("cumulative excess running cost, GPC − MPC")
    ax[1].legend(fontsize=7)
    fig.suptitle(name)
    fig.tight_layout()
    path = out_dir / f"{name}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


def diagnose(run_dir: Path, near_m: float, n_query: int) -> tuple[list[str], dict]:
    rp, ctrl, model, ds, train, test = load_run(run_dir)
    tau = rp.tau_max
    Xtr, Ytr, dtr, etr = states(ds, ctrl.spec, train)
    Xte, Yte, dte, _ = states(ds, ctrl.spec, test)
    err_in = error_table(model, Xtr, Ytr, dtr < near_m, tau)
    err_out = error_table(model, Xte, Yte, dte < near_m, tau)
    cons = consistency(ctrl, Xtr, Ytr, etr, dtr < near_m, tau, n_query)
    fail = closed_loop_failures(rp, ctrl, ds, test)
    name = f"{run_dir.parent.name}_{run_dir.name}".replace("=", "").replace(",", "_")
    figs = figures(name, cons, fail, RESULTS / "imitation")
    feat = ctrl.spec
    lines = [
        f"## `{run_dir}`",
        "",
        f"features: preview {list(feat.preview)}, frame {feat.frame}, obstacle_scale {feat.obstacle_scale}, "
        f"encounter {feat.encounter} (d = {feat.dim}); GP: {ctrl.kernel}, m = {ctrl.n_support}; "
        f"MPC horizon {rp.mpc.horizon}, r_du {rp.mpc.r_du}; seed {rp.seed}; "
        f"{len(train)} training / {len(test)} held-out environments; encounter = obstacle within {near_m} m.",
        "",
        "| data | class | share of states | torque RMSE (N·m) | RMSE / τ_max | saturated labels "
        "| gain: slope of GP torque on MPC torque (left / right) |",
        "|---|---|---|---|---|---|---|",
    ]
    for where, err in (("in sample (MPC data)", err_in), ("held out", err_out)):
        for cls, e in err.items():
            rel = e["rmse"] / tau
            gain = " / ".join(f"{g:.2f}" for g in e["gain"])
            lines.append(
                f"| {where} | {cls} | {e['share']:.3f} | {e['rmse']:.4f} | {rel:.3f} | {e['saturated']:.3f} | {gain} |"
            )
    lines += [
        "",
        "Nearest training state of another environment (GP metric), both torques pooled:",
        "",
        "| class | distance bin (ℓ units) | pairs | median abs(Δτ)/τ_max | opposite saturated share |",
        "|---|---|---|---|---|",
    ]
    for cls, c in cons.items():
        for lo, hi, n, md, op in c["bins"]:
            lines.append(f"| {cls} | {lo:g}–{hi:g} | {n} | {md:.3f} | {op:.3f} |")
        lines.append(f"| {cls} | all | — | {c['median_diff']:.3f} | {c['opposite_share']:.3f} |")
    fd = fail["first_departure"]
    sh = fail["excess_share"]
    lines += [
        "",
        f"GPC alone on the held-out environments: median cost ratio {np.median(fail['ratio']):.3f}, "
        f"p90 {np.percentile(fail['ratio'], 90):.3f}, {fail['collisions']} collisions "
        f"(closest {fail['min_distance']:.3f} m). Excess cost before the encounter window (t < t* − 2 s) / "
        f"approach (t* − 2 … t*) / return (t* … t* + 2) / late (… t* + 4) / after: {sh['before']:.1%} / "
        f"{sh['approach']:.1%} / {sh['return']:.1%} / {sh['late']:.1%} / {sh['after']:.1%}. Farthest from the "
        f"reference in the window at t − t* = median {np.median(fail['peak_deviation_time']['gpc']):.2f} s (GPC) / "
        f"{np.median(fail['peak_deviation_time']['mpc']):.2f} s (MPC). "
        f"Path leaves the MPC's by 0.3 m at t − t* = median {np.nanmedian(fd):.2f} s "
        f"({int(np.isnan(fd).sum())} of {len(fd)} never).",
        "",
        *[f"![{p.stem}](imitation/{p.name})" for p in figs],
        "",
    ]
    summary = {
        "encounter_rmse_in": err_in["encounter"]["rmse"],
        "encounter_rmse_out": err_out["encounter"]["rmse"],
        "tracking_rmse_in": err_in["tracking"]["rmse"],
        "opposite_share_encounter": cons["encounter"]["opposite_share"],
        "ratio_median": float(np.median(fail["ratio"])),
        "collisions": fail["collisions"],
    }
    return lines, summary


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--near", type=float, default=1.5, help="encounter: obstacle within this (m)")
    ap.add_argument("--queries", type=int, default=2000, help="neighbour queries per class")
    ap.add_argument("--out", type=Path, default=RESULTS / "imitation.md")
    args = ap.parse_args(argv)
    intro = "\n\n".join(__doc__.split("\n\n")[1:4])  # usage and what is measured
    lines = ["# Imitation diagnosis (`benchmarks/imitation.py`)", "", intro, "", "Machine: this 2-core CPU.", ""]
    for r in args.runs:
        part, _ = diagnose(r, args.near, args.queries)
        lines += part
        print("\n".join(part), flush=True)
    write_text(args.out, "\n".join(lines))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
