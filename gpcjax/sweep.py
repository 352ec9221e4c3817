"""Collect a Hydra multirun's results into one table.

``python -m gpcjax.sweep runs/multirun/<date>/<time>`` reads every job's ``metrics.json`` and
``.hydra/overrides.yaml`` under the sweep folder and writes ``summary.csv`` and ``summary.md``
there: one row per job, its overrides as columns, then every scalar metric as
``section.key``. A job that failed (no ``metrics.json``) gets a row with ``status = missing``.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from gpcjax.runio import write_text


def flatten(metrics: dict[str, Any]) -> dict[str, Any]:
    """``{"gp": {"seconds": 1}}`` → ``{"gp.seconds": 1}``; lists and nested tables are left out."""
    out: dict[str, Any] = {}
    for sec, vals in metrics.items():
        if not isinstance(vals, dict):
            continue
        for k, v in vals.items():
            if isinstance(v, (int, float, str, bool)) or v is None:
                out[f"{sec}.{k}"] = v
    return out


def overrides(job: Path) -> dict[str, str]:
    f = job / ".hydra" / "overrides.yaml"
    if not f.exists():
        return {}
    items = [line.strip()[2:] for line in f.read_text().splitlines() if line.strip().startswith("- ")]
    return dict(item.split("=", 1) for item in items if "=" in item)


def _job_order(job: Path) -> tuple[int, str]:
    """Hydra's job number first (``10_…`` after ``9_…``), then the name."""
    head = job.name.split("_", 1)[0]
    return (int(head) if head.isdigit() else 1 << 30, job.name)


def collect(sweep_dir: Path) -> tuple[list[str], list[str], list[dict[str, Any]]]:
    """(override columns, metric columns, rows) of every job folder (one holding ``.hydra/``)
    under ``sweep_dir``."""
    jobs = sorted({p.parent.parent for p in Path(sweep_dir).glob("**/.hydra/overrides.yaml")}, key=_job_order)
    if not jobs:
        raise FileNotFoundError(f"no Hydra job folders (.hydra/overrides.yaml) under {sweep_dir}")
    rows, ov_cols, m_cols = [], [], []
    for job in jobs:
        ov = overrides(job)
        row: dict[str, Any] = {"job": str(job.relative_to(sweep_dir)), **ov}
        mfile = job / "metrics.json"
        if mfile.exists():
            row["status"] = "ok"
            row.update(flatten(json.loads(mfile.read_text())))
        else:
            row["status"] = "missing"
        rows.append(row)
        ov_cols += [k for k in ov if k not in ov_cols]
        m_cols += [k for k in row if k not in ov_cols and k not in ("job", "status") and k not in m_cols]
    return ov_cols, m_cols, rows


def fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "" if v is None else str(v)


def write(sweep_dir: Path, key_metrics: list[str] | None = None) -> tuple[Path, Path]:
    """Write ``summary.csv`` (all columns) and ``summary.md`` (overrides + ``key_metrics``)."""
    ov_cols, m_cols, rows = collect(sweep_dir)
    cols = ["job", *ov_cols, "status", *m_cols]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols)
    w.writeheader()
    w.writerows(rows)
    csv_path = write_text(Path(sweep_dir) / "summary.csv", buf.getvalue())
    shown = ["job", *ov_cols, "status", *[c for c in (key_metrics or []) if c in m_cols]]
    lines = [f"# Sweep {sweep_dir}", "", "| " + " | ".join(shown) + " |", "|" + "---|" * len(shown)]
    lines += ["| " + " | ".join(fmt(r.get(c)) for c in shown) + " |" for r in rows]
    if "seed" in ov_cols:
        lines += ["", "## Over seeds: median [min–max]", "", *seeds_table(rows, ov_cols, key_metrics or [])]
    md_path = write_text(Path(sweep_dir) / "summary.md", "\n".join(lines) + "\n")
    return csv_path, md_path


def over_seeds(rows: list[dict[str, Any]], ov_cols: list[str], metrics: list[str]) -> list[dict[str, Any]]:
    """Group ``rows`` by every override but ``seed``; per group and metric the median, min and
    max over its seeds (``n`` jobs with that metric). Closed loops through an obstacle
    encounter are chaotic, so a setting is judged by this, not by one seed."""
    keys = [c for c in ov_cols if c != "seed"]
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r.get(k) for k in keys), []).append(r)
    out = []
    for g, members in groups.items():
        agg: dict[str, Any] = dict(zip(keys, g))
        agg["seeds"] = ",".join(str(r.get("seed", "")) for r in members)
        for m in metrics:
            vals = [float(r[m]) for r in members if isinstance(r.get(m), (int, float))]
            if vals:
                agg[m] = (float(np.median(vals)), float(min(vals)), float(max(vals)), len(vals))
        out.append(agg)
    return out


def seeds_table(rows: list[dict[str, Any]], ov_cols: list[str], metrics: list[str]) -> list[str]:
    """Markdown of :func:`over_seeds`: ``median [min–max]`` per metric."""
    agg = over_seeds(rows, ov_cols, metrics)
    keys = [c for c in ov_cols if c != "seed"]
    shown = [m for m in metrics if any(m in a for a in agg)]
    lines = ["| " + " | ".join([*keys, "seeds", *shown]) + " |", "|" + "---|" * (len(keys) + 1 + len(shown))]
    for a in agg:
        cells = [fmt(a.get(k)) for k in keys] + [a["seeds"]]
        for m in shown:
            v = a.get(m)
            cells.append("" if v is None else f"{v[0]:.4g} [{v[1]:.4g}–{v[2]:.4g}]")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


KEY_METRICS = [
    "closed_loop.cost_ratio_median",
    "closed_loop.cost_ratio_p90",
    "closed_loop.gpc_collisions",
    "closed_loop.supervisor_alpha",
    "closed_loop.supervised_gpc_share",
    "closed_loop.supervised_cost_ratio_median",
    "closed_loop.supervised_collisions",
    "closed_loop.lookahead_gpc_share",
    "closed_loop.lookahead_cost_ratio_median",
    "closed_loop.lookahead_collisions",
    "closed_loop.barrier_cost_ratio_median",
    "closed_loop.barrier_cost_ratio_p90",
    "closed_loop.barrier_collisions",
    "closed_loop_trajectory.cost_ratio_median",
    "closed_loop_trajectory.cost_ratio_p90",
    "closed_loop_trajectory.gpc_collisions",
    "closed_loop_trajectory.supervised_gpc_share",
    "closed_loop_trajectory.supervised_cost_ratio_median",
    "closed_loop_trajectory.supervised_collisions",
    "closed_loop_trajectory.lookahead_gpc_share",
    "closed_loop_trajectory.lookahead_cost_ratio_median",
    "closed_loop_trajectory.lookahead_collisions",
    "closed_loop_trajectory.barrier_cost_ratio_median",
    "closed_loop_trajectory.barrier_cost_ratio_p90",
    "closed_loop_trajectory.barrier_collisions",
    "gp.test_nrmse",
    "gp.test_coverage_2sigma",
    "gp.seconds",
    "dataset.mpc_collisions",
    "timing.speedup_mean",
]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep_dir", type=Path)
    ap.add_argument("--metrics", default=",".join(KEY_METRICS), help="comma list of section.key for summary.md")
    args = ap.parse_args(argv)
    csv_path, md_path = write(args.sweep_dir, args.metrics.split(","))
    print(md_path.read_text())
    print(f"wrote {csv_path} and {md_path}")


if __name__ == "__main__":
    main()
