"""The gate: a candidate configuration against the default, judged by paired intervals.

``python benchmarks/gate.py [OPTIONS] [BASE OVERRIDES] -- CANDIDATE OVERRIDES``

Each arm is the pipeline's own training (:func:`gpcjax.experiments.training.train_gpc`: first fit,
DAgger, the validation choice, the output gain) per seed and split, then the GPC alone on the
split's held-out environments and on the judge set (the training pairs in
``scenarios.modified(seed=--judge-seed)``, which no choice looks at), and the paper's supervisor on
the held-out environments. Every environment's cost ratio against the MPC and its collision flag
are kept, so the arms can be compared row by row (:mod:`gpcjax.gate`: the rule and the paired
bootstrap). The verdict, both arms' pooled figures with intervals, the per-cell figures and the
wall seconds per stage are printed and written to ``<out>/report.md``.

An arm's scores go to ``<out>/<arm>.json`` after every cell (written to a temporary name and
renamed): an interrupted gate resumes at its first missing cell, and a later gate with the same
arm reuses it. ``--base-scores FILE`` takes the baseline from a file instead (e.g. the committed
``benchmarks/results/gate_baseline.json``: today's default, scored once). Stage seconds are those
of this process: a model loaded from the GP cache (``--cache-dir``) costs no fit, so time a
configuration from an empty cache.

Options: ``--seeds 0,1,2`` ``--judge-seed 2000`` ``--cache-dir runs/cache`` ``--out runs/gate``
``--resamples 2000`` ``--min-loops 500``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SPLITS = ("env", "trajectory")


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str], list[str]]:
    """Options and base overrides before ``--``, candidate overrides after it."""
    if "--" not in argv:
        raise SystemExit("gate: give the candidate's overrides after '--' (none: the baseline against itself: '--')")
    cut = argv.index("--")
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], usage=__doc__.split("\n\n")[1])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--judge-seed", type=int, default=2000)
    ap.add_argument("--cache-dir", default="runs/cache")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "gate")
    ap.add_argument("--base-scores", type=Path, default=None)
    ap.add_argument("--resamples", type=int, default=2000)
    ap.add_argument("--min-loops", type=int, default=500)
    opts, base = ap.parse_known_args(argv[:cut])
    for o in base:
        if o.startswith("-"):
            ap.error(f"unknown option {o}")
    return opts, base, argv[cut + 1 :]


def arm_name(overrides: list[str], judge_seed: int) -> str:
    """A file name for an arm: its overrides (sorted) and the judge seed."""
    key = json.dumps({"overrides": sorted(overrides), "judge_seed": judge_seed})
    label = "default" if not overrides else "_".join(o.replace("/", "-").replace("=", "-") for o in overrides)[:60]
    return f"{label}-{hashlib.sha256(key.encode()).hexdigest()[:10]}"


def rows_of(summary: dict, mpc_total_cost: np.ndarray, env: np.ndarray) -> dict[str, list]:
    """One set's per-environment rows: the environment's label, the cost ratio, the collision flag and
    the closed loop's total cost (for comparisons across experts)."""
    return {
        "env": [int(e) for e in env],
        "ratio": (np.asarray(summary["total_cost"]) / np.asarray(mpc_total_cost)).tolist(),
        "total_cost": np.asarray(summary["total_cost"], float).tolist(),
        "collision": [bool(c) for c in np.asarray(summary["collision"])],
    }


def score_cell(rp, split: str, judge_seed: int) -> dict:
    """One seed × split of an arm: its rows (held out and judge for the GPC alone, held out for the
    supervisor), the stage seconds and the training's choices."""
    from gpcjax import dataset, scenarios
    from gpcjax.experiments import loops, training
    from gpcjax.experiments.clock import clocked, stage
    from gpcjax.experiments.stages import build_envs, dataset_spec

    t0 = time.perf_counter()
    with clocked() as seconds:
        with stage("dataset"):
            envs = build_envs(rp)
            spec = dataset_spec(rp)
            ds = dataset.generate(spec, rp.cache_dir / "datasets", progress=False)
        train, test = training.split_rows(ds, rp.scenario, split, rp.gpc.test_fraction, rp.seed)
        quiet = lambda *_: None
        model, metrics = training.train_gpc(rp, ds, envs, train, rp.gp, rp.features, rp.gpc, spec.key, log=quiet)
        with stage("judge_set"):
            judge = training.validation_set(rp, ds, train, judge_seed, log=quiet)
        with stage("closed_loops"):
            cost = ds.cost[train]
            held = loops.closed_loops(
                rp, model, cost, scenarios.take(envs, test), rp.features, rp.gpc, lookahead=False, filtered=False
            )
            jud = loops.closed_loops(rp, model, cost, judge.envs, rp.features, rp.gpc, supervised=False)
    seconds["total"] = time.perf_counter() - t0
    judge_env = np.arange(int(judge.envs.n_envs))  # the training pairs in the modified scenario, in order
    return {
        "gpc": {
            "held out": rows_of(held["gpc"], ds.total_cost[test], ds.env_id[test]),
            "judge": rows_of(jud["gpc"], judge.mpc_total_cost, judge_env),
        },
        "supervisor": {"held out": rows_of(held["sup"], ds.total_cost[test], ds.env_id[test])},
        "supervisor_share": float(np.mean(held["share"])),
        "stages": {k: round(v, 3) for k, v in seconds.items()},
        "dagger_selected": metrics.get("dagger_selected"),
        "gain": metrics.get("gain"),
    }


def machine() -> dict:
    """What the scores were computed on: the commit, the CPU, the core count."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    except OSError:
        commit = ""
    cpu = platform.processor()
    try:
        cpu = next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"commit": commit, "cpu": cpu, "cores": os.cpu_count()}


def package_code() -> str:
    """What a cell was scored with: :func:`gpcjax.fingerprint.package` (the package's sources, its shipped
    configuration and the bit-changing process settings)."""
    from gpcjax import fingerprint

    return fingerprint.package()


def resumable(arm: dict, code: str) -> tuple[dict, list[str]]:
    """``arm`` without the cells another package code scored (or that do not say which): ``(kept, dropped cells)``.
    An arm's file in ``--out`` is resumed cell by cell, and a cell of other code would mix two codes' scores."""
    dropped = sorted(c for c, v in arm["cells"].items() if v.get("code") != code)
    return {**arm, "cells": {c: v for c, v in arm["cells"].items() if c not in dropped}}, dropped


def score_arm(overrides: list[str], seeds: list[int], judge_seed: int, cache: Path, path: Path, log=print) -> dict:
    """Every missing cell of the arm ``overrides`` (resumed from ``path``: the cells the same package code scored)."""
    from gpcjax.cli import composed
    from gpcjax.config import parse
    from gpcjax.runio import write_text

    code = package_code()
    arm = json.loads(path.read_text()) if path.exists() else None
    if arm is None or arm.get("overrides") != overrides or arm.get("judge_seed") != judge_seed:
        arm = {"overrides": overrides, "judge_seed": judge_seed, "machine": machine(), "cells": {}}
    arm, dropped = resumable(arm, code)
    if dropped:
        log(f"gate: {path.name}: not resuming {dropped}, scored by other package code than this ({code})")
        arm["machine"] = machine()
    for seed in seeds:
        for split in SPLITS:
            cell = f"{seed}/{split}"
            if cell in arm["cells"]:
                continue
            rp = parse(composed(f"seed={seed}", f"cache_dir={cache}", "figures=false", *overrides))
            log(f"gate: {path.stem} {cell} ...")
            arm["cells"][cell] = {**score_cell(rp, split, judge_seed), "code": code}
            log(f"gate: {path.stem} {cell} done in {arm['cells'][cell]['stages']['total']:.0f} s")
            write_text(path, json.dumps(arm, indent=1))  # a temporary name, renamed
    return arm


def main(argv: list[str] | None = None) -> int:
    opts, base, cand = parse_args(sys.argv[1:] if argv is None else argv)
    import gpcjax
    from gpcjax import gate
    from gpcjax.cli import enable_compilation_cache
    from gpcjax.runio import write_text

    gpcjax.setup()
    rule = gate.Rule(resamples=opts.resamples, min_loops=opts.min_loops)
    seeds = [int(s) for s in opts.seeds.split(",")]
    cache = Path(opts.cache_dir).resolve()
    enable_compilation_cache(cache / "jax")
    if opts.base_scores is not None:
        base_arm = json.loads(opts.base_scores.read_text())
        missing = [f"{s}/{p}" for s in seeds for p in SPLITS if f"{s}/{p}" not in base_arm["cells"]]
        if missing:
            raise SystemExit(f"gate: --base-scores {opts.base_scores} lacks the cells {missing}")
        base_arm["cells"] = {f"{s}/{p}": base_arm["cells"][f"{s}/{p}"] for s in seeds for p in SPLITS}
    else:
        base_arm = score_arm(base, seeds, opts.judge_seed, cache, opts.out / f"{arm_name(base, opts.judge_seed)}.json")
    cand_arm = score_arm(
        base + cand, seeds, opts.judge_seed, cache, opts.out / f"{arm_name(base + cand, opts.judge_seed)}.json"
    )
    v = gate.verdict(base_arm, cand_arm, rule)
    lines = [
        f"# Gate: `{' '.join(cand) or '(none)'}` against `{' '.join(base) or 'the default'}`",
        "",
        f"Seeds {opts.seeds}, splits {', '.join(SPLITS)}, judge seed {opts.judge_seed}; baseline computed at "
        f"{base_arm.get('machine', {}).get('commit', '?')[:10]} on {base_arm.get('machine', {}).get('cpu', '?')}, "
        f"candidate at {cand_arm['machine']['commit'][:10]} on {cand_arm['machine']['cpu']}.",
        "",
        *gate.report_lines(v, base_arm, cand_arm),
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    write_text(opts.out / "report.md", text)
    return 0 if v.passed else 1


if __name__ == "__main__":
    sys.exit(main())
