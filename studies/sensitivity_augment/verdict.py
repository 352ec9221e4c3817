"""The rule of ``RULE.md`` applied to the scores: ``python studies/sensitivity_augment/verdict.py``.

Baseline: ``studies/fast_dagger/scores/baseline_s01.json``, ``baseline_s2.json`` (the default GPC, GPC alone) and the
supervisor of ``studies/fast_dagger/runs/baseline_seed<k>_metrics.json``; candidate: ``scores/candidate_seed<k>.json``
and ``runs/candidate_seed<k>_metrics.json`` (copies of the runs' metrics.json). Prints the table of every scored
seed × split × set and, with all six cells, each criterion; with fewer, the pilot's comparison on the scored cells.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
BASE = HERE.parent / "fast_dagger"
SEEDS, SPLITS, SETS = (0, 1, 2), ("env", "trajectory"), ("held out", "judge", "select")
SUP = {"env": "closed_loop", "trajectory": "closed_loop_trajectory"}


def load_cells(paths: list[Path]) -> dict:
    out = {}
    for p in paths:
        if p.exists():
            out.update(json.loads(p.read_text())["cells"])
    return out


def supervisor(path: Path, split: str) -> tuple[float, int] | None:
    if not path.exists():
        return None
    c = json.loads(path.read_text()).get(SUP[split])
    return None if c is None else (c["supervised_cost_ratio_median"], c["supervised_collisions"])


def fmt(v: dict) -> str:
    return f"{v['cost_ratio_median']:.3f} / {v['cost_ratio_p90']:.3f} / {v['collisions']} / {v['closest_p10']:.3f}"


def main() -> None:
    base = load_cells([BASE / "scores" / "baseline_s01.json", BASE / "scores" / "baseline_s2.json"])
    cand = load_cells([HERE / "scores" / f"candidate_seed{k}.json" for k in SEEDS])
    keys = [f"{k}/{s}" for k in SEEDS for s in SPLITS]
    sup = {
        key: (
            supervisor(BASE / "runs" / f"baseline_seed{key[0]}_metrics.json", key[2:]),
            supervisor(HERE / "runs" / f"candidate_seed{key[0]}_metrics.json", key[2:]),
        )
        for key in keys
    }
    print("| seed/split | set | baseline median / p90 / collisions / closest p10 | candidate (4 copies) |")
    print("|---|---|---|---|")
    for key in keys:
        for st in SETS:
            c = cand.get(key, {}).get(st)
            print(f"| {key} | {st} | {fmt(base[key][st])} | {fmt(c) if c else '—'} |")
        b, c = sup[key]
        show = lambda v: "—" if v is None else f"{v[0]:.3f} / {v[1]}"  # noqa: E731
        print(f"| {key} | supervisor, held out (median / collisions) | {show(b)} | {show(c)} |")
    done = [k for k in keys if k in cand]
    print(f"\ncandidate cells scored: {len(done)} of {len(keys)}")
    if not done:
        return
    seeds = sorted({int(k[0]) for k in done})
    for st in ("held out", "judge"):
        for sp in SPLITS:
            ks = [f"{k}/{sp}" for k in seeds if f"{k}/{sp}" in cand]
            if not ks:
                continue
            cm = float(np.median([cand[k][st]["cost_ratio_median"] for k in ks]))
            bm = max(base[f"{k}/{sp}"][st]["cost_ratio_median"] for k in SEEDS)
            print(f"1. {st} {sp}: candidate median of medians {cm:.3f} <= baseline max {bm:.3f}: {cm <= bm}")
        cc, bc = (sum(d[k][st]["collisions"] for k in done) for d in (cand, base))
        print(f"2. {st}: collisions {cc} <= {bc} (the same cells; the rule compares all six): {cc <= bc}")
        cp, bp = (float(np.mean([d[k][st]["cost_ratio_p90"] for k in done])) for d in (cand, base))
        print(f"3. {st}: mean p90 {cp:.3f} <= {bp:.3f} + 0.02: {cp <= bp + 0.02}")
    cq, bq = (float(np.mean([d[k]["held out"]["closest_p10"] for k in done])) for d in (cand, base))
    print(f"5. held out: mean closest p10 {cq:.3f} >= {bq:.3f}: {cq >= bq}")
    pairs = [sup[k] for k in done if None not in sup[k]]
    if pairs:
        cs, bs = sum(p[1][1] for p in pairs), sum(p[0][1] for p in pairs)
        worst = max(p[1][0] for p in pairs)
        passed = cs <= bs and worst <= 1.02
        print(f"4. supervisor collisions {cs} <= {bs}, every median <= 1.02 (largest {worst:.3f}): {passed}")
    failed = False
    for st in ("held out", "judge"):  # the stopping rule: already above the baseline's six-cell sum
        cc, bc = sum(cand[k][st]["collisions"] for k in done), sum(base[k][st]["collisions"] for k in keys)
        if cc > bc:
            failed = True
            print(f"stopping rule: {st} collisions in the scored cells {cc} > the baseline's six-cell sum {bc}: fails")
    if failed:
        print("\nrejected (criterion 2, whatever the remaining cells give); the default stays")
    elif len(done) < len(keys):
        print("\nthe rule needs all six cells: a pilot, the default stays")


if __name__ == "__main__":
    main()
