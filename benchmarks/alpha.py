"""The supervisor's α trade-off from a full-size sweep over ``gpc.alpha`` (and seeds).

Usage (the sweeps may sit side by side under one folder; a job with ``gpc.split=trajectory``
counts for the trajectory split)::

    python -m gpcjax -m gpc.alpha=-1,-0.5,-0.25,0,0.25,0.5,1,2 seed=0,1,2 gpc.switch_quantile=null \\
        gpc.second_split=null figures=false hydra.sweep.dir=runs/alpha/env
    python -m gpcjax -m gpc.alpha=-1,-0.5,0 seed=0,1 gpc.split=trajectory gpc.switch_quantile=null \\
        gpc.second_split=null figures=false hydra.sweep.dir=runs/alpha/trajectory
    python benchmarks/alpha.py runs/alpha

Writes ``benchmarks/results/alpha.md`` (median [min–max] over the seeds per α and split; the
sweep's wall time and how many data sets and GP fits were built or reused) and
``benchmarks/results/alpha.png``: per split, the GPC share of the paper's supervisor
(``eq:switch_condition``) and of the look-ahead one against α, their cost ratio to the MPC, and
their collisions. The paper never studies α; the threshold is ``μ_m − α σ_m`` on the running
cost, so a larger α hands control to the MPC sooner.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from gpcjax import sweep  # noqa: E402

OUT = Path(__file__).resolve().parent / "results"
SPLITS = (("closed_loop", "env split"), ("closed_loop_trajectory", "trajectory split"))
RULES = (("supervised", "paper's rule"), ("lookahead", "look-ahead rule"))


def metrics_for(sec: str) -> list[str]:
    out = [f"{sec}.cost_ratio_median", f"{sec}.gpc_collisions"]
    for r, _ in RULES:
        out += [f"{sec}.{r}_gpc_share", f"{sec}.{r}_cost_ratio_median", f"{sec}.{r}_collisions"]
    return out


def build_counts(sweep_dir: Path) -> dict[str, int]:
    """Data sets and GP fits built vs reused over the jobs (from their logs and metrics)."""
    c = {"jobs": 0, "dataset_reused": 0, "gp_fits_reused": 0, "gp_fits_built": 0}
    for m in sweep_dir.glob("**/metrics.json"):
        d = json.loads(m.read_text())
        c["jobs"] += 1
        c["dataset_reused"] += int(bool(d.get("dataset", {}).get("reused", False)))
        for sec in ("gp", "gp_trajectory"):
            if sec in d and "reused" in d[sec]:
                c["gp_fits_reused" if d[sec]["reused"] else "gp_fits_built"] += 1
    return c


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("sweep_dir", type=Path)
    ap.add_argument("--wall", type=float, default=None, help="the sweep's wall time (s), for the table")
    ap.add_argument("--name", default="alpha", help="writes benchmarks/results/<name>.md and <name>.png")
    args = ap.parse_args(argv)
    ov, _, rows = sweep.collect(args.sweep_dir)
    if "gpc.alpha" not in ov:
        raise SystemExit(f"{args.sweep_dir}: no gpc.alpha override in its jobs (overrides: {ov})")
    for r in rows:  # a job whose own split is by trajectory reports it as its first split
        if r.get("gpc.split") == "trajectory":
            for k in [k for k in r if k.startswith("closed_loop.")]:
                r["closed_loop_trajectory." + k[len("closed_loop.") :]] = r.pop(k)
    ov = [c for c in ov if c != "gpc.split"]
    keep = ("seed", "gpc.alpha")
    common = {f"{c}={rows[0].get(c)}" for c in ov if c not in keep and len({r.get(c) for r in rows}) == 1}
    ov = [c for c in ov if c in keep or len({r.get(c) for r in rows}) > 1]  # constant overrides: not columns
    wanted = [m for sec, _ in SPLITS for m in metrics_for(sec)]
    agg = sorted(sweep.over_seeds(rows, ov, wanted), key=lambda a: float(a["gpc.alpha"]))
    others = [c for c in ov if c not in ("gpc.alpha", "seed")]  # e.g. horizon, kernel: one line each
    settings = sorted({tuple(a.get(c) for c in others) for a in agg}, key=str)

    splits = [(sec, t) for sec, t in SPLITS if any(f"{sec}.supervised_gpc_share" in a for a in agg)]
    fig, axes = plt.subplots(2, len(splits), figsize=(5.5 * len(splits), 7), sharex=True, squeeze=False)
    for j, (sec, title) in enumerate(splits):
        for (r, label), style in zip(RULES, ("-", "--")):  # line style: the rule; colour: the setting
            for i, st in enumerate(settings):
                sel = [a for a in agg if tuple(a.get(c) for c in others) == st]
                alphas = np.array([float(a["gpc.alpha"]) for a in sel])
                share, ratio, coll = (
                    [a.get(f"{sec}.{r}_{k}") for a in sel] for k in ("gpc_share", "cost_ratio_median", "collisions")
                )
                if not any(share):
                    continue
                name = ", ".join([label, *(f"{c.split('.')[-1]}={v}" for c, v in zip(others, st))])
                for ax, vals in ((axes[0, j], share), (axes[1, j], ratio)):
                    med = np.array([v[0] if v else np.nan for v in vals])
                    lo = np.array([v[1] if v else np.nan for v in vals])
                    hi = np.array([v[2] if v else np.nan for v in vals])
                    ax.errorbar(
                        alphas,
                        med,
                        yerr=[med - lo, hi - med],
                        marker="o",
                        capsize=3,
                        label=name,
                        ls=style,
                        color=f"C{i}",
                    )
                for x, v, c in zip(alphas, ratio, coll):  # collisions (median over seeds) beside the ratio
                    if v and c and c[2] > 0:
                        axes[1, j].annotate(f"{c[0]:.0f} coll.", (x, v[0]), textcoords="offset points", xytext=(4, 6))
        axes[0, j].set_title(title)
        axes[0, j].set_ylabel("GPC share of the steps")
        axes[1, j].set_ylabel("cost / MPC cost (median env)")
        axes[1, j].set_xlabel("α (threshold μ_m − α σ_m)")
        axes[0, j].legend(fontsize="small")
    fig.suptitle("Supervisor α trade-off: median over seeds, bars min–max")
    fig.tight_layout()
    OUT.mkdir(exist_ok=True)
    fig.savefig(OUT / f"{args.name}.png", dpi=110)

    counts = build_counts(args.sweep_dir)
    lines = [
        "# The supervisor's α trade-off (`benchmarks/alpha.py`)",
        "",
        f"Sweep `{args.sweep_dir}`: {counts['jobs']} jobs"
        + (f", wall {args.wall:.0f} s" if args.wall else "")
        + f"; data set reused by {counts['dataset_reused']} jobs; GP fits built {counts['gp_fits_built']}, "
        f"reused {counts['gp_fits_reused']} (both splits counted).",
        "",
        f"Overrides common to every job: {', '.join(sorted(common)) or 'none'}. Cells: median [min–max] over seeds.",
        "",
        *sweep.seeds_table(rows, ov, wanted),
        "",
        f"![{args.name}]({args.name}.png)",
    ]
    (OUT / f"{args.name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
