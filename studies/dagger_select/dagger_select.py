"""Which of DAgger's models should be the GPC? Selection on validation environments (2026-12-16).

``python benchmarks/dagger_select.py [--seeds 0,1,2] [--splits env,trajectory] [--rounds 4]
[--select-seed 1000] [--judge-seed 2000] [--cache-dir runs/cache] [--out FILE] [OVERRIDE ...]``

For each seed and split: the pipeline's first fit and DAgger rounds
(:func:`gpcjax.experiments.closed_loop.dagger_iterates`, the same code as ``python -m gpcjax``), and
every model of the sequence (0 = the first fit, r = after round r) as the GPC alone, mean only, on

* the training environments themselves (where DAgger collected its data; model r < R's rollout
  here is DAgger round r + 1's);
* **select**: validation environments, the training (robot, obstacle) pairs in the modified
  scenario :func:`gpcjax.scenarios.modified` with ``--select-seed`` — what ``gpc.dagger_select=
  validation`` chooses on (:func:`gpcjax.experiments.closed_loop.selection_key`: fewest collisions,
  then lowest median ratio);
* **judge**: a second, independent set of the same kind (``--judge-seed``; several seeds separated
  by commas pool their sets): where the rule "select on the first set" is compared with "take the
  last model" — a choice scored on the set it was made on would be flattered by the selection itself;
* the held-out environments (reported only: no choice here looks at them).

Every cell: GPC / MPC total-cost ratio median / p90 / collisions. ``OVERRIDE``: Hydra overrides of
the pipeline's config (e.g. ``gp.steps=100``). Writes ``--out`` (default
``benchmarks/results/dagger_select.md``) after each seed and split, so a long run shows its progress.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import gpcjax  # noqa: F401  (float64)
from gpcjax import dataset, scenarios
from gpcjax.cli import composed, enable_compilation_cache
from gpcjax.config import parse
from gpcjax.experiments import closed_loop, pipeline
from gpcjax.runio import write_text

RESULTS = Path(__file__).resolve().parent / "results"
SETS = ("training", "select", "judge", "held out")


def cell(s: dict) -> str:
    return f"{s['cost_ratio_median']:.3f} / {s['cost_ratio_p90']:.2f} / {s['collisions']}"


def seed_list(v: str) -> tuple[int, ...]:
    """``--judge-seed``'s value: one seed, or several separated by commas (their sets pooled)."""
    try:
        seeds = tuple(int(s) for s in v.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"want integer seeds separated by commas, got {v!r}") from None
    if len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"the seeds must differ, got {v!r}")
    return seeds


def pooled(*sets: closed_loop.Validation) -> closed_loop.Validation:
    """Validation sets as one (one set: itself)."""
    if len(sets) == 1:
        return sets[0]
    envs = closed_loop.concat_envs(*(s.envs for s in sets))
    return closed_loop.Validation(envs, np.concatenate([s.mpc_total_cost for s in sets]))


def four_sets(rp, split: str, select_seed: int, judge_seeds: tuple[int, ...]):
    """``(data set, environments, train rows, {set name: Validation})`` of one seed (``rp``) and split
    (:data:`SETS`); *judge* pools the validation sets of every seed of ``judge_seeds``: with ~2
    collisions in 72 environments a judge set of one seed cannot tell a halved collision rate from chance."""
    envs = pipeline.build_envs(rp)
    ds = dataset.generate(pipeline.dataset_spec(rp), rp.cache_dir / "datasets", progress=False)
    train, test = closed_loop.split_rows(ds, rp.scenario, split, rp.gpc.test_fraction, rp.seed)
    sets = {
        "training": closed_loop.Validation(scenarios.take(envs, train), ds.total_cost[train]),
        "select": closed_loop.validation_set(rp, ds, train, select_seed),
        "judge": pooled(*(closed_loop.validation_set(rp, ds, train, s) for s in judge_seeds)),
        "held out": closed_loop.Validation(scenarios.take(envs, test), ds.total_cost[test]),
    }
    return ds, envs, train, sets


def dagger_sequence(rp, ds, train, sets: dict, rounds: int):
    """The pipeline's first fit on the ``train`` rows and ``rounds`` DAgger rounds on ``sets["training"]``
    (:func:`gpcjax.experiments.closed_loop.dagger_iterates`: an iterator over the models)."""
    feat, cfg = rp.features, rp.gp
    model, _, (X, Y, F) = closed_loop.first_fit(rp, ds, train, cfg, feat, pipeline.dataset_spec(rp).key)
    gp_params = replace(rp.gpc, dagger_rounds=rounds)
    return closed_loop.dagger_iterates(rp, model, X, Y, F, sets["training"].envs, cfg, feat, gp_params)


def one(rp, split: str, rounds: int, select_seed: int, judge_seeds: tuple[int, ...]) -> list[dict]:
    """Scores of every DAgger model of one seed and split on the four sets (:data:`SETS`)."""
    ds, _, train, sets = four_sets(rp, split, select_seed, judge_seeds)
    feat = rp.features
    rows = []
    for i, (m, out, _, _) in enumerate(dagger_sequence(rp, ds, train, sets, rounds)):
        t0 = time.perf_counter()
        ctrl = closed_loop.make_controller(rp, m, feat)
        row = {"model": i, **{s: closed_loop.gpc_alone_score(rp, ctrl, sets[s]) for s in SETS}}
        if i:  # DAgger round i drove model i - 1 on the training environments: the same closed loop
            rows[-1]["dagger_round_collisions"] = out[f"dagger_{i}_train_collisions"]
        print(
            f"seed {rp.seed} {split} model {i}: "
            + ", ".join(f"{s} {cell(row[s])}" for s in SETS)
            + f" ({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
        rows.append(row)
    return rows


def chosen(rows: list[dict], upto: int) -> int:
    """The model ``gpc.dagger_select=validation`` takes among models 0..``upto``."""
    return closed_loop.chosen_model([r["select"] for r in rows[: upto + 1]])


def tables(results: dict, rounds: int, head: list[str]) -> list[str]:
    lines = [
        *head,
        "",
        "## Every model",
        "",
        "| seed | split | model | " + " | ".join(SETS) + " | its DAgger round's collisions |",
        "|---|---|---|" + "---|" * (len(SETS) + 1),
    ]
    for (seed, split), rows in results.items():
        for r in rows:
            rc = r.get("dagger_round_collisions", "—")
            lines.append(f"| {seed} | {split} | {r['model']} | " + " | ".join(cell(r[s]) for s in SETS) + f" | {rc} |")
    lines += [
        "",
        "## The rule against the last model, per number of rounds R",
        "",
        "Chosen: the model `selection_key` picks on the *select* set among 0..R; scored on the *judge* set "
        "(and held out, reported only).",
        "",
        "| R | seed | split | chosen | judge: last | judge: chosen | held out: last | held out: chosen |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for R in range(1, rounds + 1):
        tot = {"last": [0, []], "chosen": [0, []]}
        for (seed, split), rows in results.items():
            c = chosen(rows, R)
            lines.append(
                f"| {R} | {seed} | {split} | {c} | {cell(rows[R]['judge'])} | {cell(rows[c]['judge'])} | "
                f"{cell(rows[R]['held out'])} | {cell(rows[c]['held out'])} |"
            )
            for k, i in (("last", R), ("chosen", c)):
                tot[k][0] += rows[i]["judge"]["collisions"]
                tot[k][1].append(rows[i]["judge"]["cost_ratio_median"])
        if results:
            lines.append(
                f"| {R} | all | | | {tot['last'][0]} coll., median of medians "
                f"{np.median(tot['last'][1]):.3f} | {tot['chosen'][0]} coll., "
                f"{np.median(tot['chosen'][1]):.3f} | | |"
            )
    return lines


def set_arguments(ap: argparse.ArgumentParser, out: Path) -> None:
    """The options of a benchmark over seeds, splits and the four sets (this one, ``gain.py``)."""
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--splits", default="env,trajectory")
    ap.add_argument("--select-seed", type=int, default=1000)
    ap.add_argument(
        "--judge-seed", type=seed_list, default=(2000,), help="one seed or several, comma-separated: their sets pooled"
    )
    ap.add_argument("--cache-dir", default="runs/cache")
    ap.add_argument("--out", type=Path, default=out)
    ap.add_argument("overrides", nargs="*")


def sets_note(a: argparse.Namespace) -> str:
    """The header sentence naming the four sets."""
    return (
        "Sets: *training* = the DAgger environments; *select* / *judge* = the training pairs in the modified "
        f"scenario (seeds {a.select_seed} / {'+'.join(map(str, a.judge_seed))}); *held out* = the split's test "
        "environments (reported only)."
    )


def header(script: str, title: str, note: str, argv: list[str] | None) -> list[str]:
    """A results file's first lines: ``# title (`benchmarks/<script>`)``, the command that wrote it (``argv``;
    default the process's arguments) and ``Machine: this 2-core CPU. <note>``."""
    cmd = f"python benchmarks/{script} " + " ".join(argv if argv is not None else sys.argv[1:])
    return [f"# {title} (`benchmarks/{script}`)", "", f"`{cmd}`", "", "Machine: this 2-core CPU. " + note]


def over_seeds_and_splits(a: argparse.Namespace, score, render, extra: tuple[str, ...] = ()) -> None:
    """``score(rp, split)`` for every seed and split of ``a`` (the pipeline's config with ``a.overrides``, then
    ``extra``), ``render(results)`` written to ``a.out`` after each (a long run shows its progress), then printed."""
    cache = Path(a.cache_dir).resolve()
    enable_compilation_cache(cache / "jax")
    results: dict = {}
    t0 = time.perf_counter()
    for seed in (int(s) for s in a.seeds.split(",")):
        for split in a.splits.split(","):
            rp = parse(composed(f"seed={seed}", "figures=false", f"cache_dir={cache}", *a.overrides, *extra))
            results[(seed, split)] = score(rp, split)
            wall = f"Wall so far: {time.perf_counter() - t0:.0f} s."
            write_text(a.out, "\n".join([*render(results), "", wall]) + "\n")
    print("\n".join(render(results)))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    set_arguments(ap, RESULTS / "dagger_select.md")
    ap.add_argument("--rounds", type=int, default=4)
    a = ap.parse_args(argv)
    note = "Cells: GPC alone / MPC total-cost ratio median / p90 / collisions. " + sets_note(a)
    head = header("dagger_select.py", "Which DAgger model is the GPC?", note, argv)
    over_seeds_and_splits(
        a,
        lambda rp, split: one(rp, split, a.rounds, a.select_seed, a.judge_seed),
        lambda results: tables(results, a.rounds, head),
    )


if __name__ == "__main__":
    main()
