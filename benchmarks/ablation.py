"""The default GPC against the paper's GPC on today's code, over seeds 0–2 and both splits, and the
headline table of the README.

``python benchmarks/ablation.py``            run what is missing, then collect and write the results
``python benchmarks/ablation.py --collect``  only collect the runs that are there
``python benchmarks/ablation.py --readme``   also rewrite the README's headline block from the results

Collecting refuses to write while a run of a row or seed is missing (it names them): a clone has no
``runs/``, and a table of the rows that happen to be there is not the headline. ``--allow-missing``
writes the results of what is there (never the README).

Each row is the default pipeline (``python -m gpcjax``) with some overrides, one run per seed into
``runs/ablation/<row>/seed<k>`` (a finished run is not rerun unless its saved configuration differs from what the
row composes today, e.g. after a default changed: it is then kept beside as ``seed<k>.before-<time>`` and rerun,
and collecting never reads it); the ``timing`` row is
``experiment=timing`` on seed 0 (the same fit, SLSQP timed beside our MPC and the GPC). Collecting
reads the runs' ``metrics.json`` only, never a committed table, and writes
``benchmarks/results/ablation.json`` (every number) and ``ablation.md``; ``--readme`` fills the
README's headline from that JSON, so every number there comes from a run's metrics. One default run
took 507 s from empty caches on a 2-core AMD EPYC (2026-12-25).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RUNS = ROOT / "runs" / "ablation"
OUT = Path(__file__).resolve().parent / "results"
README = ROOT / "README.md"
SEEDS = (0, 1, 2)
SPLITS = (("closed_loop", "env"), ("closed_loop_trajectory", "trajectory"))

ROWS: dict[str, list[str]] = {
    "default": [],
    # the paper's GPC as close as this package comes to it (gpcjax/conf/gpc/paper.yaml): purely off-policy (no
    # DAgger), gain 1, the RBF kernel, the paper's inputs (state and reference preview, d = 24); the SGPR
    "paper": ["gpc=paper"],
}
TIMING = ["experiment=timing"]  # seed 0, beside the default row's seed 0 (the same GP, from the cache)

# The paper's Table III (total cost over six unseen environments, MPC and GPC) and Table II (mean
# computation per scenario, s), as printed in the paper's LaTeX source.
PAPER_TABLE3 = {
    "MPC": (106.1, 196.9, 2059.2, 1024.5, 1301.4, 3772.5),
    "GPC": (109.7, 204.2, 2142.5, 1068.8, 1356.1, 3925.4),
}
PAPER_TABLE2_S = {"MPC": 65.8, "GPC": 30.13}

# per split: (metric key in closed_loop*, column name)
CELLS = (
    ("cost_ratio_median", "GPC alone median"),
    ("cost_ratio_p90", "GPC alone p90"),
    ("gpc_collisions", "GPC alone collisions"),
    ("gpc_min_obstacle_distance", "GPC alone closest (m)"),
    ("barrier_cost_ratio_median", "GPC + filter median"),
    ("barrier_collisions", "GPC + filter collisions"),
    ("supervised_cost_ratio_median", "supervisor median"),
    ("supervised_gpc_share", "supervisor GPC share"),
    ("supervised_collisions", "supervisor collisions"),
    ("mpc_total_cost", "MPC total cost (held out)"),
)
TIMES = ("mpc_step_ms_mean", "gpc_step_ms_mean", "barrier_gpc_step_ms_mean", "speedup_mean")


def run_dir(row: str, seed: int) -> Path:
    return RUNS / row / f"seed{seed}"


def finished(path: Path) -> dict | None:
    """A run's metrics if it finished (both splits evaluated, or the timing section written)."""
    f = path / "metrics.json"
    if not f.exists():
        return None
    m = json.loads(f.read_text())
    return m if ("closed_loop_trajectory" in m or "slsqp_step_ms_mean" in m.get("timing", {})) else None


IGNORED = ("cache_dir", "figures")  # paths and drawing: not what a run computes


def stale_keys(path: Path, overrides: list[str], seed: int) -> list[str]:
    """The config keys in which the run at ``path`` (its ``.hydra/config.yaml``) differs from what the row
    composes today (a default changed since it ran, e.g.), dotted; empty where it is today's configuration."""
    from omegaconf import OmegaConf

    from gpcjax.cli import composed

    saved = OmegaConf.to_container(OmegaConf.load(path / ".hydra" / "config.yaml"))
    want = composed(f"seed={seed}", *overrides)

    def diff(a: dict, b: dict, pre: str = "") -> list[str]:
        out = []
        for k in sorted(set(a) | set(b)):
            if not pre and k in IGNORED:
                continue
            if isinstance(a.get(k), dict) and isinstance(b.get(k), dict):
                out += diff(a[k], b[k], f"{pre}{k}.")
            elif a.get(k) != b.get(k):
                out.append(f"{pre}{k}")
        return out

    return diff(saved, want)


def current(name: str, seed: int) -> dict | None:
    """The run of row ``name`` and ``seed`` if it finished with today's configuration of that row."""
    path = run_dir(name, seed)
    m = finished(path)
    return m if m is not None and not stale_keys(path, TIMING if name == "timing" else ROWS[name], seed) else None


def run(name: str, overrides: list[str], seed: int) -> None:
    path = run_dir(name, seed)
    if finished(path) is not None:
        if not (keys := stale_keys(path, overrides, seed)):
            print(f"[ablation] {path.relative_to(ROOT)}: finished, not rerun", flush=True)
            return
        old = path.with_name(f"{path.name}.before-{time.strftime('%Y%m%d-%H%M%S')}")
        path.rename(old)
        print(
            f"[ablation] {path.relative_to(ROOT)}: made with another configuration ({', '.join(keys)}); "
            f"kept as {old.name}, rerun",
            flush=True,
        )
    cmd = [sys.executable, "-m", "gpcjax", f"seed={seed}", f"hydra.run.dir={path}", *overrides]
    print(f"[ablation] {' '.join(cmd[1:])}", flush=True)
    subprocess.run(cmd, cwd=ROOT, check=True)


def collect() -> dict:
    """Every row's per-seed, per-split cells and the timing row, from the runs' metrics."""
    out: dict = {"rows": {}, "paper": paper_figures()}
    for name, overrides in ROWS.items():
        seeds = {}
        for s in SEEDS:
            m = current(name, s)
            if m is None:
                continue
            cells = {split: {k: m[sec][k] for k, _ in CELLS if k in m[sec]} for sec, split in SPLITS}
            seeds[str(s)] = {
                "splits": cells,
                "timing": {k: m["timing"][k] for k in TIMES if k in m.get("timing", {})},
                "dataset_mpc_total_cost_mean": m["dataset"]["mpc_total_cost_mean"],
            }
        if seeds:
            out["rows"][name] = {"overrides": overrides, "seeds": seeds}
    m = current("timing", 0)
    if m is not None:
        out["timing"] = {"seed": 0, **m["timing"]}
    return out


def missing_runs() -> list[str]:
    """The runs :func:`collect` needs that have not finished with today's configuration (``row/seed<k>``)."""
    out = [f"{name}/seed{s}" for name in ROWS for s in SEEDS if current(name, s) is None]
    return out + ([] if current("timing", 0) is not None else ["timing/seed0"])


def paper_figures() -> dict:
    ratio = np.asarray(PAPER_TABLE3["GPC"]) / np.asarray(PAPER_TABLE3["MPC"])
    return {
        "table3_ratio_median": float(np.median(ratio)),
        "table3_ratio_max": float(ratio.max()),
        "table3_envs": len(ratio),
        "table2_mean_s": PAPER_TABLE2_S,
    }


def spread(values: list[float], fmt: str) -> str:
    """median [min–max] of per-seed values."""
    v = np.asarray(values, float)
    if v.size == 1:
        return format(v[0], fmt)
    return f"{format(np.median(v), fmt)} [{format(v.min(), fmt)}–{format(v.max(), fmt)}]"


def counts(values: list[int]) -> str:
    """per-seed counts and their sum."""
    return f"{'/'.join(str(int(v)) for v in values)} (Σ {int(sum(values))})"


def cell(seeds: dict, split: str, key: str) -> str:
    vals = [s["splits"][split][key] for s in seeds.values() if key in s["splits"][split]]
    if not vals:
        return "—"
    if key.endswith("collisions"):
        return counts(vals)
    return spread(vals, ".0f" if key == "mpc_total_cost" else ".3f")


def headline(res: dict) -> list[str]:
    """The README's headline table (markdown lines) from :func:`collect`'s result."""
    cols = [
        ("cost_ratio_median", "median"),
        ("cost_ratio_p90", "p90"),
        ("gpc_collisions", "collisions"),
        ("supervised_cost_ratio_median", "median"),
        ("supervised_gpc_share", "GPC share"),
        ("supervised_collisions", "collisions"),
        ("barrier_cost_ratio_median", "median"),
        ("barrier_collisions", "collisions"),
    ]
    lines = [
        "| GPC | split | GPC alone / MPC: median | p90 | collisions | supervisor / MPC: median | GPC share "
        "| collisions | GPC + safety filter / MPC: median | collisions |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    label = {"default": "**default** (DAgger, Matérn-5/2, d = 45)", "paper": "the paper's, on today's code"}
    for name, row in res["rows"].items():
        for _, split in SPLITS:
            lines.append(
                f"| {label.get(name, name)} | {split} | "
                + " | ".join(cell(row["seeds"], split, k) for k, _ in cols)
                + " |"
            )
    p = res["paper"]
    lines.append(
        f"| the paper's own (Table III, {p['table3_envs']} unseen envs) | — | {p['table3_ratio_median']:.3f} "
        f"(max {p['table3_ratio_max']:.3f}) | — | not reported | not reported | — | — | — | — |"
    )
    seeds = ", ".join(res["rows"]["default"]["seeds"]) if "default" in res["rows"] else ""
    lines += ["", f"Median [min–max] over seeds {seeds} (collisions: per seed and their sum); 18 held-out"]
    lines[-1] += (
        " environments per split and seed (env split: random; trajectory split: two held-out reference curves)."
    )
    lines += timing_lines(res)
    return lines


def timing_lines(res: dict) -> list[str]:
    out = [""]
    d = res["rows"].get("default")
    if d:
        t = [s["timing"] for s in d["seeds"].values() if "mpc_step_ms_mean" in s["timing"]]
        if t:
            mpc = spread([x["mpc_step_ms_mean"] for x in t], ".3f")
            g = spread([x["gpc_step_ms_mean"] for x in t], ".4f")
            out.append(
                f"Per-step decision time in the default runs (ms, one environment at a time, mean per seed): "
                f"our MPC {mpc}, the GPC {g}."
            )
    t = res.get("timing")
    if t and "slsqp_step_ms_mean" in t:
        out.append(
            f"`experiment=timing` (seed 0, {t['envs_timed']} environments × {t['steps_per_env']} steps): our MPC "
            f"{t['mpc_step_ms_mean']:.3f} ms, the GPC {t['gpc_step_ms_mean']:.4f} ms ({t['speedup_mean']:.0f}×), "
            f"SLSQP (the paper's solver) {t['slsqp_step_ms_mean']:.1f} ms at `ftol` {t['slsqp_ftol']:g}, scipy's "
            f"default ({t['speedup_vs_slsqp_mean']:.0f}× the GPC's)"
            + (f", {t['slsqp_tight_step_ms_mean']:.1f} ms at `ftol` 1e-12" if "slsqp_tight_step_ms_mean" in t else "")
            + "."
        )
    p = res["paper"]["table2_mean_s"]
    out.append(f"The paper's Table II: mean computation {p['MPC']} s (MPC) against {p['GPC']} s (GPC), as printed.")
    return out


def table(res: dict) -> list[str]:
    lines = ["# The default GPC against the paper's GPC on today's code (`benchmarks/ablation.py`)", ""]
    lines += [
        "Each row: `python -m gpcjax seed=k` with the overrides below, seeds 0–2; cells are median "
        "[min–max] over the seeds, collisions per seed and their sum. Generated from the runs' `metrics.json`.",
        "",
    ]
    for name, row in res["rows"].items():
        lines += [f"## {name}: `{' '.join(row['overrides']) or '(defaults)'}`", ""]
        lines += ["| split | " + " | ".join(c for _, c in CELLS) + " |", "|---|" + "---|" * len(CELLS)]
        for _, split in SPLITS:
            lines.append(f"| {split} | " + " | ".join(cell(row["seeds"], split, k) for k, _ in CELLS) + " |")
        lines += ["", "Per seed:", "", "| seed | split | " + " | ".join(c for _, c in CELLS) + " |"]
        lines.append("|---|---|" + "---|" * len(CELLS))
        for s, v in row["seeds"].items():
            for _, split in SPLITS:
                c = v["splits"][split]
                lines.append(f"| {s} | {split} | " + " | ".join(fmt(c.get(k)) for k, _ in CELLS) + " |")
        lines.append("")
    lines += ["## Headline (as in the README)", "", *headline(res), ""]
    return lines


def fmt(v) -> str:
    if v is None:
        return "—"
    return str(v) if isinstance(v, int) else f"{v:.4g}"


def write_readme(lines: list[str]) -> None:
    start, end = "<!-- headline: benchmarks/ablation.py --readme -->", "<!-- /headline -->"
    text = README.read_text()
    if start not in text or end not in text:
        raise SystemExit(f"README.md: no {start} ... {end} block to fill")
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    README.write_text(head + start + "\n" + "\n".join(lines) + "\n" + end + tail)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--collect", action="store_true", help="only collect the finished runs")
    ap.add_argument("--readme", action="store_true", help="also rewrite the README's headline block")
    ap.add_argument("--rows", default=",".join([*ROWS, "timing"]), help="rows to run (default: all)")
    ap.add_argument("--allow-missing", action="store_true", help="write the results of the finished runs only")
    a = ap.parse_args(argv)
    if not a.collect:
        for name in a.rows.split(","):
            if name == "timing":
                run("timing", TIMING, 0)
            else:
                for s in SEEDS:
                    run(name, ROWS[name], s)
    missing = missing_runs()
    if missing and (a.readme or not a.allow_missing):
        raise SystemExit(
            f"[ablation] not written: {len(missing)} runs missing under {RUNS.relative_to(ROOT)}/: "
            f"{', '.join(missing)}; run `python benchmarks/ablation.py` (a default run about 25 min, the paper's "
            "about half, on 2 cores) or pass --allow-missing to write the finished ones (never the README)"
        )
    res = collect()
    OUT.mkdir(exist_ok=True)
    (OUT / "ablation.json").write_text(json.dumps(res, indent=1, sort_keys=True) + "\n")
    (OUT / "ablation.md").write_text("\n".join(table(res)))
    print(f"[ablation] wrote {OUT / 'ablation.md'} and ablation.json")
    if a.readme:
        write_readme(headline(res))
        print("[ablation] README headline rewritten")


if __name__ == "__main__":
    main()
