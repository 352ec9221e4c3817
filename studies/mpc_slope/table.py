"""The result tables of the slope study from its scores: ``python studies/mpc_slope/table.py``."""

from __future__ import annotations

import json
from pathlib import Path

SCORES = Path(__file__).parent / "scores"
DIRECTIONS = ("longitudinal", "lateral", "heading", "speed", "yaw_rate")


def main() -> None:
    runs = [json.loads(p.read_text()) for p in sorted(SCORES.glob("seed*.json"))]
    print(
        "| seed | class | states (torques off the bound) | β p10 / median / p90 | cosine p10 / median | "
        + " | ".join(f"β {d}" for d in DIRECTIONS)
        + " | ±σ / ±2σ coverage |"
    )
    print("|---|---|---|---|---|" + "---|" * len(DIRECTIONS) + "---|")
    for r in runs:
        seed = Path(r["run"]).name.removeprefix("seed")
        for name, c in r["classes"].items():
            b, cs = c["slope_ratio"], c["cosine"]
            dirs = " | ".join(f"{c['slope_ratio_by_direction'][d]:.2f}" for d in DIRECTIONS)
            print(
                f"| {seed} | {name} | {c['states']} ({c['torques_free']}) | {b['p10']:.2f} / {b['median']:.2f} / "
                f"{b['p90']:.2f} | {cs['p10']:.3f} / {cs['median']:.3f} | {dirs} | "
                f"{c['coverage_1sigma']:.3f} / {c['coverage_2sigma']:.3f} |"
            )
    print()
    for r in runs:
        lo = r["left_out"]
        print(
            f"- {r['run']}: {r['states']} states, left out {lo['resolved_differs']} (re-solved torque differs) "
            f"+ {lo['not_strict']} (active set not strict); {r['seconds']:.0f} s"
        )


if __name__ == "__main__":
    main()
