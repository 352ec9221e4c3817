"""The rule's verdict (RULE.md) on ``scores.json`` (``study.py``), and the per-cell tables.

python studies/derivative_obs/verdict.py [studies/derivative_obs/scores.json]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

SETS = ("held out", "judge")
ARMS = ("baseline", "candidate")


def row(d: dict) -> str:
    return (
        f"{d['cost_ratio_median']:.3f} / {d['cost_ratio_p90']:.3f} / {d['collisions']} / "
        f"{d['closest_p10']:.3f} / {d['closest_min']:.3f}"
    )


def main() -> None:
    path = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).parent / "scores.json")
    results = json.loads(path.read_text())
    cells = results["cells"]
    print(
        f"{len(cells)} cells: {', '.join(cells)}" + (f"; stopped: {results['stopped']}" if "stopped" in results else "")
    )
    print()
    print("| seed/split | set | default: median / p90 / collisions / closest p10 / min (m) | with slopes | gain |")
    print("|---|---|---|---|---|")
    for k, c in cells.items():
        for s in ("held out", "select", "judge"):
            print(
                f"| {k} | {s} | {row(c['baseline'][s])} | {row(c['candidate'][s])} | "
                f"{c['baseline']['gain']:g} → {c['candidate']['gain']:g} |"
            )
    print()
    print("| seed/split | supervisor | default: median / collisions / GPC share | with slopes |")
    print("|---|---|---|---|")
    for k, c in cells.items():
        for s in SETS:
            b, r = c["baseline"][f"supervisor {s}"], c["candidate"][f"supervisor {s}"]
            print(
                f"| {k} | {s} | {b['median']:.4f} / {b['collisions']} / {b['share']:.4f} | "
                f"{r['median']:.4f} / {r['collisions']} / {r['share']:.4f} |"
            )
    print()
    for k, c in cells.items():
        print(
            f"{k}: DAgger round {c['dagger_round']}, replay bit-identical {c['replay_bit_identical']}, "
            f"posterior check {c['posterior_check']:.2e}, slopes at {c['slopes']['used']} of "
            f"{c['slopes']['encounter_states']} encounter states, {c['n_train']} training states, {c['seconds']:.0f} s"
        )

    def agg(arm: str, s: str, key: str, fn=np.mean) -> float:
        return float(fn([c[arm][s][key] for c in cells.values()]))

    ok = {}
    for s in SETS:
        m = [agg(a, s, "cost_ratio_median") for a in ARMS]
        ok[f"1 medians {s}"] = (m[1] <= m[0] + 0.005, f"{m[0]:.4f} -> {m[1]:.4f}")
        n = [agg(a, s, "collisions", np.sum) for a in ARMS]
        ok[f"2 collisions {s}"] = (n[1] <= n[0], f"{n[0]:.0f} -> {n[1]:.0f}")
        p = [agg(a, s, "cost_ratio_p90") for a in ARMS]
        ok[f"3 p90 {s}"] = (p[1] < p[0], f"{p[0]:.4f} -> {p[1]:.4f}")
    d = [agg(a, "held out", "closest_p10") for a in ARMS]
    ok["4 closest p10 held out"] = (d[1] >= d[0] - 0.01, f"{d[0]:.4f} -> {d[1]:.4f}")
    for s in SETS:
        sc = [sum(c[a][f"supervisor {s}"]["collisions"] for c in cells.values()) for a in ARMS]
        over = [
            k
            for k, c in cells.items()
            if c["candidate"][f"supervisor {s}"]["median"] > max(1.02, c["baseline"][f"supervisor {s}"]["median"])
        ]
        ok[f"5 supervisor {s}"] = (
            sc[1] <= sc[0] and not over,
            f"collisions {sc[0]} -> {sc[1]}, medians over the cap: {over or 'none'}",
        )
    print()
    for name, (passed, text) in ok.items():
        print(f"criterion {name}: {text} {'ok' if passed else 'FAIL'}")
    verdict = all(p for p, _ in ok.values())
    done = len(cells) == 6 or "stopped" in results
    print("\n" + ("ADOPTED" if verdict and len(cells) == 6 else "not adopted" if not verdict or done else "incomplete"))


if __name__ == "__main__":
    main()
