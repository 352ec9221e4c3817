"""The GPC against the old (8-iteration) and the new (40-iteration) expert, per seed and split.

``python studies/expert_converged/downstream.py`` reads ``before/ablation.json`` (the default rows of seeds 0-2
measured on 2026-12-20 with ``mpc.iters=8``, `benchmarks/ablation.py`'s collection) and the new default runs'
``runs/ablation/default/seed<k>/metrics.json``, and writes ``downstream.md`` beside this file.
"""

from __future__ import annotations

import json
from pathlib import Path

HERE = Path(__file__).resolve().parent
RUNS = HERE.parents[1] / "runs" / "ablation" / "default"
SPLITS = (("closed_loop", "env"), ("closed_loop_trajectory", "trajectory"))
KEYS = (
    ("mpc_total_cost", "MPC total cost (held out)", ".0f"),
    ("cost_ratio_median", "GPC alone median", ".3f"),
    ("cost_ratio_p90", "p90", ".3f"),
    ("gpc_collisions", "collisions", "d"),
    ("gpc_min_obstacle_distance", "closest (m)", ".3f"),
    ("supervised_cost_ratio_median", "supervisor median", ".3f"),
    ("supervised_gpc_share", "GPC share", ".3f"),
    ("supervised_collisions", "supervisor collisions", "d"),
)


def main() -> None:
    before = json.loads((HERE / "before" / "ablation.json").read_text())["rows"]["default"]["seeds"]
    head = "| seed | split | expert | " + " | ".join(label for _, label, _ in KEYS) + " |"
    lines = [
        "# The GPC against the old and the new expert",
        "",
        "`python studies/expert_converged/downstream.py`: the default pipeline, seeds 0-2, old expert `mpc.iters=8`",
        "(`before/ablation.json`) and new `mpc.iters=40` (`runs/ablation/default/seed<k>`). Ratios are against",
        "each run's own MPC: the new expert's held-out closed loops cost less, so an equal GPC has a higher ratio.",
        "",
        head,
        "|---|---|---|" + "---|" * len(KEYS),
    ]
    datasets = []
    for seed in ("0", "1", "2"):
        f = RUNS / f"seed{seed}" / "metrics.json"
        new = json.loads(f.read_text()) if f.exists() else None
        if new is not None and "closed_loop_trajectory" not in new:
            new = None  # unfinished
        if new is not None:
            datasets.append(new["dataset"]["mpc_total_cost_mean"])
        for sec, split in SPLITS:
            old = before[seed]["splits"][split]
            rows = [("8 it.", old)] + ([("40 it.", new[sec])] if new is not None else [])
            for name, m in rows:
                cells = [format(m[k], fmt) if k in m else "—" for k, _, fmt in KEYS]
                lines.append(f"| {seed} | {split} | {name} | " + " | ".join(cells) + " |")
    old_ds = before["0"]["dataset_mpc_total_cost_mean"]
    lines += ["", f"Data set (all 90 environments) mean total cost: {old_ds:.1f} (8 it.)"]
    if datasets:
        lines[-1] += f", {datasets[0]:.1f} (40 it.)."
    (HERE / "downstream.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
