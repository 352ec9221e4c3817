"""The rule's verdict (RULE.md) on ``scores.json`` (``study.py``), and the per-cell table.

python studies/closed_loop_refine/verdict.py [studies/closed_loop_refine/scores.json]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

SETS = ("held out", "judge")


def main() -> None:
    path = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).parent / "scores.json")
    cells = json.loads(path.read_text())["cells"]
    print(f"{len(cells)} cells: {', '.join(cells)}\n")
    print("| seed/split | set | default: median / p90 / collisions / closest p10 (m) | refined | round |")
    print("|---|---|---|---|---|")
    for k, c in cells.items():
        for s in ("held out", "select", "judge"):
            b, r = c["baseline"][s], c["refined"][s]
            f = lambda d: (  # noqa: E731
                f"{d['cost_ratio_median']:.3f} / {d['cost_ratio_p90']:.3f} / {d['collisions']} / {d['closest_p10']:.3f}"
            )
            print(f"| {k} | {s} | {f(b)} | {f(r)} | {c['chosen_round']} |")
    print("\n| seed/split | supervisor held out: default median / collisions / share | refined |")
    print("|---|---|---|")
    for k, c in cells.items():
        b, r = c["baseline"]["supervisor"], c["refined"]["supervisor"]
        print(
            f"| {k} | {b['median']:.4f} / {b['collisions']} / {b['share']:.4f} | "
            f"{r['median']:.4f} / {r['collisions']} / {r['share']:.4f} |"
        )

    def agg(which: str, s: str, key: str, fn=np.mean) -> float:
        return float(fn([c[which][s][key] for c in cells.values()]))

    ok = {}
    for s in SETS:
        m = [agg(w, s, "cost_ratio_median") for w in ("baseline", "refined")]
        ok[f"1 medians {s}"] = (m[1] <= m[0] + 0.005, f"{m[0]:.4f} -> {m[1]:.4f}")
        n = [agg(w, s, "collisions", np.sum) for w in ("baseline", "refined")]
        ok[f"2 collisions {s}"] = (n[1] <= n[0], f"{n[0]:.0f} -> {n[1]:.0f}")
        p = [agg(w, s, "cost_ratio_p90") for w in ("baseline", "refined")]
        ok[f"3 p90 {s}"] = (p[1] < p[0], f"{p[0]:.4f} -> {p[1]:.4f}")
    d = [agg(w, "held out", "closest_p10") for w in ("baseline", "refined")]
    ok["4 closest p10 held out"] = (d[1] >= d[0] - 0.01, f"{d[0]:.4f} -> {d[1]:.4f}")
    sc = [sum(c[w]["supervisor"]["collisions"] for c in cells.values()) for w in ("baseline", "refined")]
    smax = max(c["refined"]["supervisor"]["median"] for c in cells.values())
    ok["5 supervisor"] = (sc[1] <= sc[0] and smax <= 1.02, f"collisions {sc[0]} -> {sc[1]}, largest median {smax:.4f}")
    print()
    for name, (passed, text) in ok.items():
        print(f"criterion {name}: {text} {'ok' if passed else 'FAIL'}")
    complete = len(cells) == 6
    verdict = all(p for p, _ in ok.values())
    print(f"\n{'ADOPTED' if verdict and complete else 'not adopted' if not verdict else 'incomplete'}")


if __name__ == "__main__":
    main()
