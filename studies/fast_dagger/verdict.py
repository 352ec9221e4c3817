"""The rule of ``RULE.md`` applied to the scores: ``python studies/fast_dagger/verdict.py`` prints the table of
every seed × split × set for the baseline and candidate 2 and each criterion's outcome.

Reads ``scores/baseline_s01.json``, ``scores/baseline_s2.json``, ``scores/candidate2_seed<k>.json`` and the runs'
supervisor figures from ``runs/{baseline,candidate2}_seed<k>_metrics.json`` (copies of the runs' metrics.json).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SEEDS, SPLITS, SETS = (0, 1, 2), ("env", "trajectory"), ("held out", "judge", "select")
SUP = {"env": "closed_loop", "trajectory": "closed_loop_trajectory"}


def cells(files: list[str]) -> dict:
    out = {}
    for f in files:
        p = HERE / "scores" / f
        if p.exists():
            out.update(json.loads(p.read_text())["cells"])
    return out


def supervisor(name: str, seed: int, split: str) -> tuple[float, int] | None:
    p = HERE / "runs" / f"{name}_seed{seed}_metrics.json"
    if not p.exists():
        return None
    c = json.loads(p.read_text()).get(SUP[split])
    return None if c is None else (c["supervised_cost_ratio_median"], c["supervised_collisions"])


def main() -> None:
    base = cells(["baseline_s01.json", "baseline_s2.json"])
    cand = cells([f"candidate2_seed{k}.json" for k in SEEDS])
    keys = [f"{k}/{s}" for k in SEEDS for s in SPLITS]
    lines = [
        "| seed/split | set | baseline median / p90 / collisions | candidate 2 |",
        "|---|---|---|---|",
    ]
    for key in keys:
        for st in SETS:
            b, c = base[key][st], cand.get(key, {}).get(st)
            fmt = lambda v: f"{v['cost_ratio_median']:.3f} / {v['cost_ratio_p90']:.3f} / {v['collisions']}"  # noqa: E731
            lines.append(f"| {key} | {st} | {fmt(b)} | {fmt(c) if c else '—'} |")
    print("\n".join(lines))
    done = [k for k in keys if k in cand]
    print(f"\ncandidate cells scored: {len(done)} of {len(keys)}")
    if len(done) < len(keys):
        print("the rule needs all six cells: not adopted")
        return
    ok = True
    for st in ("held out", "judge"):
        for sp in SPLITS:
            cm = float(np.median([cand[f"{k}/{sp}"][st]["cost_ratio_median"] for k in SEEDS]))
            bm = max(base[f"{k}/{sp}"][st]["cost_ratio_median"] for k in SEEDS)
            print(f"1. {st} {sp}: candidate median of medians {cm:.3f} <= baseline max {bm:.3f}: {cm <= bm}")
            ok &= cm <= bm
        cc, bc = (sum(d[k][st]["collisions"] for k in keys) for d in (cand, base))
        print(f"2. {st}: collisions {cc} <= {bc}: {cc <= bc}")
        cp, bp = (float(np.mean([d[k][st]["cost_ratio_p90"] for k in keys])) for d in (cand, base))
        print(f"3. {st}: mean p90 {cp:.3f} <= {bp:.3f} + 0.02: {cp <= bp + 0.02}")
        ok &= cc <= bc and cp <= bp + 0.02
    sup = {n: [supervisor(n, k, s) for k in SEEDS for s in SPLITS] for n in ("baseline", "candidate2")}
    if any(v is None for vs in sup.values() for v in vs):
        print("4. supervisor figures missing")
        ok = False
    else:
        cs, bs = (sum(v[1] for v in sup[n]) for n in ("candidate2", "baseline"))
        worst = max(v[0] for v in sup["candidate2"])
        passed = cs <= bs and worst <= 1.02
        print(f"4. supervisor collisions {cs} <= {bs} and every median <= 1.02 (largest {worst:.3f}): {passed}")
        ok &= passed
    print(f"\nadopt candidate 2: {ok}")


if __name__ == "__main__":
    main()
