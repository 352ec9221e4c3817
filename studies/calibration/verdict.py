"""The rule's verdict (RULE.md) on ``scores.json`` (``calibrate.py``): each candidate's criteria.

python studies/calibration/verdict.py [studies/calibration/scores.json]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

NOMINAL = {1: 0.6827, 2: 0.9545}
SETS = ("held out", "judge")
CLASSES = ("tracking", "encounter")
CANDIDATES = ("quantile", "likelihood")


def mean_over_cells(cells: dict, s: str, which: str, key) -> float:
    return float(np.mean([key(c[s][which]) for c in cells.values()]))


def main() -> None:
    path = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).parent / "scores.json")
    cells = json.loads(path.read_text())["cells"]
    print(f"{len(cells)} cells: {', '.join(cells)}")
    nll_total = {}
    for cand in CANDIDATES:
        ok = {1: True, 2: True, 3: True}
        print(f"\ncandidate {cand}")
        for s in SETS:
            for cl in CLASSES:
                e1, e2 = (
                    [
                        mean_over_cells(cells, s, w, lambda d, k=k: abs(d[f"coverage_{k}sigma_{cl}"] - NOMINAL[k]))
                        for w in ("before", cand)
                    ]
                    for k in (1, 2)
                )
                nll = [mean_over_cells(cells, s, w, lambda d: d[f"nll_{cl}"]) for w in ("before", cand)]
                worst = max(c[s][cand][f"nll_{cl}"] - c[s]["before"][f"nll_{cl}"] for c in cells.values())
                c1, c2 = e1[1] < e1[0], e2[1] < e2[0] + 0.01
                c3 = nll[1] < nll[0] and worst <= 0.1
                ok[1] &= c1
                ok[2] &= c2
                ok[3] &= c3
                print(
                    f"  {s:>8} {cl:>9}: |cov1-0.683| {e1[0]:.3f} -> {e1[1]:.3f} {'ok' if c1 else 'FAIL'}; "
                    f"|cov2-0.954| {e2[0]:.3f} -> {e2[1]:.3f} {'ok' if c2 else 'FAIL'}; "
                    f"NLL {nll[0]:.3f} -> {nll[1]:.3f} (worst cell {worst:+.3f}) {'ok' if c3 else 'FAIL'}"
                )
        nll_total[cand] = float(
            np.mean([c[s][cand][f"nll_{cl}"] for c in cells.values() for s in SETS for cl in CLASSES])
        )
        verdict = "PASSES" if all(ok.values()) else "FAILS " + ", ".join(str(k) for k, v in ok.items() if not v)
        print(f"  criteria 1-3: {verdict}; mean NLL over cells, sets and classes {nll_total[cand]:.3f}")
        nll_total[cand] = (all(ok.values()), nll_total[cand])
    passing = [c for c in CANDIDATES if nll_total[c][0]]
    adopted = min(passing, key=lambda c: nll_total[c][1]) if passing else None
    print(f"\nadopted: {adopted or 'none'}")


if __name__ == "__main__":
    main()
