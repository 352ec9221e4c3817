"""The ablation table (RULE.md) from the committed scores of each arm, per seed and split and as means
over the cells each arm has.

    python studies/slope_levers/table.py > studies/slope_levers/table.md
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

STUDIES = Path(__file__).resolve().parent.parent
CELLS = [f"{s}/{p}" for s in (0, 1, 2) for p in ("env", "trajectory")]
KEYS = ("cost_ratio_median", "cost_ratio_p90", "collisions", "closest_p10", "closest_min")


def load(rel: str) -> dict:
    path = STUDIES / rel
    return json.loads(path.read_text())["cells"] if path.exists() else {}


def arms() -> dict[str, dict[str, dict]]:
    """arm -> cell -> {set: scores, "supervisor <set>": {median, collisions, share}}."""
    refine, slopes, own = (
        load("closed_loop_refine/scores.json"),
        load("derivative_obs/scores.json"),
        load("slope_levers/scores.json"),
    )
    augment = load("sensitivity_augment/scores/candidate_seed0.json")
    out: dict[str, dict[str, dict]] = {}
    out["default"] = {
        k: {**c["baseline"], "supervisor held out": c["baseline"]["supervisor"]} for k, c in refine.items()
    }
    for k, c in own.items():  # the default's judge supervisor comes from this ablation's run
        out["default"].setdefault(k, {})["supervisor judge"] = c["default"]["supervisor judge"]
    out["default + filter"] = {
        k: {"held out": c["default"]["filter held out"], "judge": c["default"]["filter judge"]} for k, c in own.items()
    }
    out["paper"] = {k: c["paper"] for k, c in own.items()}
    out["paper + filter"] = {
        k: {"held out": c["paper"]["filter held out"], "judge": c["paper"]["filter judge"]} for k, c in own.items()
    }
    out["augment (stopped)"] = {k: {s: c[s] for s in ("held out", "select", "judge")} for k, c in augment.items()}
    out["refine"] = {k: {**c["refined"], "supervisor held out": c["refined"]["supervisor"]} for k, c in refine.items()}
    out["slopes"] = {k: c["candidate"] for k, c in slopes.items()}
    return out


def fmt(d: dict | None) -> str:
    if d is None:
        return "—"
    return (
        f"{d['cost_ratio_median']:.3f} / {d['cost_ratio_p90']:.3f} / {d['collisions']} / "
        f"{d['closest_p10']:.2f} / {d['closest_min']:.2f}"
    )


def sup(d: dict | None) -> str:
    return "—" if d is None else f"{d['median']:.3f} / {d['collisions']}"


def mean_row(cells: dict[str, dict], s: str) -> dict | None:
    got = [c[s] for c in cells.values() if s in c]
    if not got:
        return None
    m = {k: float(np.mean([g[k] for g in got])) for k in KEYS}
    m["collisions"] = int(sum(g["collisions"] for g in got))
    return m


def mean_line(arm: str, cells: dict[str, dict]) -> None:
    sups = {}
    for s in ("held out", "judge"):
        got = [c[f"supervisor {s}"] for c in cells.values() if f"supervisor {s}" in c]
        sups[s] = (
            {"median": float(np.mean([g["median"] for g in got])), "collisions": sum(g["collisions"] for g in got)}
            if got
            else None
        )
    print(
        f"| {arm} | {len(cells)} | {fmt(mean_row(cells, 'held out'))} | {fmt(mean_row(cells, 'judge'))} | "
        f"{fmt(mean_row(cells, 'select'))} | {sup(sups['held out'])} | {sup(sups['judge'])} |"
    )


def main() -> None:
    table = arms()
    head = "median / p90 / collisions / closest p10 / min (m)"
    print("# The levers against the GPC's tail: one table (`studies/slope_levers/table.py`)\n")
    print(
        "GPC/MPC total-cost ratio; per cell: " + head + ". Supervisor: the paper's rule, median / collisions. "
        "Held out: the split's 18 test environments; judge: 72 environments of `scenarios.modified(seed=2000)`.\n"
    )
    print(
        f"## Means over the cells each arm has (collisions: sums)\n\n| arm | cells | held out: {head} | judge | "
        "select | supervisor held out: mean median / collisions | supervisor judge |"
    )
    print("|---|---|---|---|---|---|---|")
    shown = {tuple(table["default"])}
    for arm, cells in table.items():
        if not cells:
            continue
        if tuple(cells) not in shown and set(cells) <= set(table["default"]):  # the default on the same cells
            shown.add(tuple(cells))
            mean_line(f"default on {', '.join(cells)}", {k: table["default"][k] for k in cells})
        mean_line(arm, cells)
    print(
        f"\n## Per seed and split\n\n| cell | arm | held out: {head} | judge | supervisor held out | supervisor judge |"
    )
    print("|---|---|---|---|---|---|")
    for k in CELLS:
        for arm, cells in table.items():
            if k in cells:
                c = cells[k]
                print(
                    f"| {k} | {arm} | {fmt(c.get('held out'))} | {fmt(c.get('judge'))} | "
                    f"{sup(c.get('supervisor held out'))} | {sup(c.get('supervisor judge'))} |"
                )


if __name__ == "__main__":
    main()
