"""The gate's statistics (:mod:`gpcjax.gate`) on synthetic arms: identical arms pass, a shifted arm
fails, the paired interval covers a known difference at about its level and agrees with scipy's
paired percentile bootstrap; the collision and supervisor rules; pairing errors."""

import numpy as np
import pytest

from gpcjax import gate

CELLS = [f"{s}/{p}" for s in range(3) for p in ("env", "trajectory")]
N_HELD, N_JUDGE = 18, 72


def make_arm(rng, shift=0.0, scale=1.0, collisions=0, sup_collisions=0, sup_median=1.0, base=None):
    """An arm of 6 cells × (18 held out + 72 judge) GPC-alone rows (540) and 18 supervisor rows per
    cell; ``base``: the rows of another arm this one is a paired perturbation of."""
    cells = {}
    hit = iter(range(collisions))
    for c in CELLS:
        gpc = {}
        for s, n in (("held out", N_HELD), ("judge", N_JUDGE)):
            if base is None:
                r = 1.0 + rng.lognormal(-3.0, 1.0, n)
            else:
                r = np.asarray(base["cells"][c]["gpc"][s]["ratio"])
            r = 1.0 + (r - 1.0) * scale + shift
            col = [next(hit, None) is not None for _ in range(n)] if collisions else [False] * n
            gpc[s] = {"env": list(range(n)), "ratio": r.tolist(), "collision": col}
        sup = sup_median + rng.normal(0, 0.002, N_HELD)
        sc = [i < sup_collisions and c == CELLS[0] for i in range(N_HELD)]
        cells[c] = {
            "gpc": gpc,
            "supervisor": {"held out": {"env": list(range(N_HELD)), "ratio": sup.tolist(), "collision": sc}},
            "stages": {"total": 10.0},
        }
    return {"cells": cells}


@pytest.fixture
def base():
    return make_arm(np.random.default_rng(0))


def test_identical_arms_pass(base):
    v = gate.verdict(base, base)
    assert v.passed and v.decided and v.loops == 540
    assert v.median["diff_ci"] == [0.0, 0.0] and v.p90["diff_ci"] == [0.0, 0.0]
    text = "\n".join(gate.report_lines(v, base, base))
    assert "PASS" in text and "| 2/trajectory | candidate |" in text and "| total | 60.0 | 60.0 |" in text


def test_shifted_arm_fails_on_the_median(base):
    v = gate.verdict(base, make_arm(np.random.default_rng(1), shift=0.03, base=base))
    assert not v.passed and v.decided
    assert v.median["diff_ci"][0] == pytest.approx(0.03) and not v.checks["median diff upper ≤ +0.02"]
    assert "FAIL" in "\n".join(gate.report_lines(v, base, base))


def test_a_better_arm_passes(base):
    assert gate.verdict(base, make_arm(np.random.default_rng(1), shift=-0.01, base=base)).passed


def test_a_heavier_tail_fails_on_the_p90(base):
    v = gate.verdict(base, make_arm(np.random.default_rng(1), scale=4.0, base=base))
    assert not v.checks["p90 diff upper ≤ +0.15"] and v.p90["diff"] > 0.15


@pytest.mark.parametrize("q", [0.5, 0.9])
def test_interval_covers_a_known_difference_at_its_level(q):
    """Paired arms ``b = 1 + X``, ``c = 1.01 + (X + X')/2`` (X, X' lognormal, independent): the 90 %
    interval of the quantile's difference covers the population's (from 400,000 draws of the same
    law) in 82–98 % of 200 samples of 540 rows (a binomial's spread around 90 % is ±2 %)."""
    big = np.random.default_rng(10_000)
    X, Xp = big.lognormal(-3.0, 1.0, 400_000), big.lognormal(-3.0, 1.0, 400_000)
    true = np.quantile(1.01 + (X + Xp) / 2, q) - np.quantile(1 + X, q)
    rule = gate.Rule(resamples=400)
    hits = 0
    for k in range(200):
        rng = np.random.default_rng(100 + k)
        x, xp = rng.lognormal(-3.0, 1.0, 540), rng.lognormal(-3.0, 1.0, 540)
        lo, hi = gate.paired_bootstrap(1 + x, 1.01 + (x + xp) / 2, q, rule)["diff_ci"]
        hits += lo <= true <= hi
    assert 0.82 <= hits / 200 <= 0.98, hits


def test_interval_agrees_with_scipys_paired_bootstrap():
    from scipy.stats import bootstrap

    rng = np.random.default_rng(3)
    b = 1.0 + rng.lognormal(-3.0, 1.0, 540)
    c = b * (1 + rng.normal(0.01, 0.02, 540))
    ours = gate.paired_bootstrap(b, c, 0.9, gate.Rule(resamples=20_000))["diff_ci"]
    ref = bootstrap(
        (b, c),
        lambda x, y, axis: np.quantile(y, 0.9, axis=axis) - np.quantile(x, 0.9, axis=axis),
        paired=True,
        vectorized=True,
        n_resamples=20_000,
        confidence_level=0.90,
        method="percentile",
        random_state=np.random.default_rng(4),
    ).confidence_interval
    width = ours[1] - ours[0]
    assert abs(ours[0] - ref.low) < 0.05 * width and abs(ours[1] - ref.high) < 0.05 * width


def test_collision_rule(base):
    assert gate.verdict(base, make_arm(np.random.default_rng(1), collisions=2, base=base)).passed
    v = gate.verdict(base, make_arm(np.random.default_rng(1), collisions=3, base=base))
    assert not v.passed and v.collisions == {"baseline": 0, "candidate": 3}


def test_supervisor_rule(base):
    v = gate.verdict(base, make_arm(np.random.default_rng(1), sup_collisions=1, base=base))
    assert not v.passed and not v.checks["supervisor collides nowhere"]
    v = gate.verdict(base, make_arm(np.random.default_rng(1), sup_median=1.03, base=base))
    assert not v.passed and not v.checks["supervisor median ≤ 1.02"]


def test_too_few_loops_is_not_decided(base):
    small = {"cells": {c: base["cells"][c] for c in CELLS[:2]}}
    v = gate.verdict(small, small)
    assert not v.decided and not v.passed and "NOT DECIDED" in "\n".join(gate.report_lines(v, small, small))


def test_pairing_and_bad_input_are_named(base):
    other = make_arm(np.random.default_rng(1), base=base)
    del other["cells"]["2/trajectory"]
    with pytest.raises(ValueError, match="same environments"):
        gate.verdict(base, other)
    broken = make_arm(np.random.default_rng(1), base=base)
    del broken["cells"]["0/env"]["gpc"]["judge"]
    with pytest.raises(ValueError, match=r"cells\.0/env\.gpc"):
        gate.verdict(base, broken)
    with pytest.raises(ValueError, match="level"):
        gate.Rule(level=1.5)
    with pytest.raises(ValueError, match="paired rows"):
        gate.paired_bootstrap(np.ones(3), np.ones(4), 0.5)


def test_the_gate_resumes_only_cells_scored_by_the_same_package_code():
    """``benchmarks/gate.py`` resumes an arm's file cell by cell: cells another package code scored, or that do not
    say, are dropped (and rescored), so one arm never mixes two codes' scores; the code hash follows the source."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "gate.py"
    spec = importlib.util.spec_from_file_location("_gate_script_resume", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    code = script.package_code()
    assert len(code) == 16 and code == script.package_code()
    arm = {"overrides": [], "cells": {"0/env": {"code": code}, "0/trajectory": {"code": "other"}, "1/env": {}}}
    kept, dropped = script.resumable(arm, code)
    assert list(kept["cells"]) == ["0/env"] and dropped == ["0/trajectory", "1/env"]
    assert arm["cells"].keys() == {"0/env", "0/trajectory", "1/env"}  # the input is left as it was
    assert script.resumable(arm, "another")[1] == ["0/env", "0/trajectory", "1/env"]
