"""Real Hydra multiruns (joblib and submitit launchers, two jobs each) and their summary tables."""

import csv
import json
import os
import subprocess

import pytest
from conftest import comparable, smoke_command

from gpcjax import sweep


def check_sweep(sweep_dir, logs: str) -> list[dict]:
    """The summary of a two-job ``gpc.alpha=0,1`` smoke sweep agrees with its jobs' metrics."""
    assert "reusing" in logs  # a data set / GP fit built once, reused by the other job
    csv_path, md_path = sweep.write(sweep_dir, sweep.KEY_METRICS)
    rows = list(csv.DictReader(csv_path.open()))
    assert sorted(r["gpc.alpha"] for r in rows) == ["0", "1"]
    assert all(r["status"] == "ok" for r in rows)
    metrics = []
    for r in rows:
        m = json.loads((sweep_dir / r["job"] / "metrics.json").read_text())
        assert float(r["closed_loop.cost_ratio_median"]) == pytest.approx(m["closed_loop"]["cost_ratio_median"])
        metrics.append(m)
    assert "closed_loop.supervised_gpc_share" in md_path.read_text()
    return metrics


@pytest.mark.slow
def test_joblib_multirun_shares_one_build_and_summarises(joblib_sweep):
    """Two parallel jobs through the default joblib launcher on an empty cache."""
    sweep_dir, res = joblib_sweep
    assert res.returncode == 0, res.stderr[-3000:]
    ms = check_sweep(sweep_dir, res.stdout + res.stderr)
    # one data set and one GP fit for both jobs: exactly one job built each, the other reused it
    assert sorted(m["dataset"]["reused"] for m in ms) == [False, True]
    assert sorted(m["gp"]["reused"] for m in ms) == [False, True]


@pytest.mark.slow
def test_submitit_multirun_reuses_the_cache(tmp_path, sweep_cache, joblib_sweep):
    """The same sweep as real submitit jobs (``hydra/launcher=local``: hydra-submitit-launcher's
    local executor), on the cache the joblib sweep filled: nothing is rebuilt."""
    sweep_dir = tmp_path / "sweep"
    env = {**os.environ, "GPCJAX_CPU_DEVICES": "1"}
    cmd = smoke_command(
        sweep_cache, "hydra/launcher=local", "gpc.alpha=0,1", f"hydra.sweep.dir={sweep_dir}", multirun=True
    )
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    logs = "".join(p.read_text() for p in (sweep_dir / ".submitit").glob("*/*_log.out"))
    assert len(list((sweep_dir / ".submitit").glob("*/*_result.pkl"))) == 2
    ms = check_sweep(sweep_dir, logs)
    assert all(m["gp"]["reused"] and m["dataset"]["reused"] for m in ms)
    # the same numbers as the joblib jobs that built them (job k of each sweep has the same α)
    for m, j in zip(ms, sorted(joblib_sweep[0].glob("*/metrics.json"))):
        assert comparable(m) == comparable(json.loads(j.read_text()))


def test_summary_marks_a_failed_job(tmp_path):
    for i, ok in ((2, True), (10, False)):  # job 10 sorts after job 2
        job = tmp_path / f"{i}_gpc.alpha={i}"
        (job / ".hydra").mkdir(parents=True)
        (job / ".hydra" / "overrides.yaml").write_text(f"- gpc.alpha={i}\n")
        if ok:
            (job / "metrics.json").write_text(json.dumps({"gp": {"seconds": 1.5, "kernel": "rbf"}}))
    ov, cols, rows = sweep.collect(tmp_path)
    assert ov == ["gpc.alpha"] and cols == ["gp.seconds", "gp.kernel"]
    assert [r["status"] for r in rows] == ["ok", "missing"]
    with pytest.raises(FileNotFoundError, match="no Hydra job folders"):
        sweep.collect(tmp_path / "empty")


def test_over_seeds_groups_by_the_other_overrides(tmp_path):
    vals = {("0", "0"): 1.2, ("0", "1"): 1.6, ("0", "2"): 1.3, ("1", "0"): 1.1, ("1", "1"): 1.05}
    for i, ((alpha, seed), v) in enumerate(vals.items()):
        job = tmp_path / f"{i}_a{alpha}_s{seed}"
        (job / ".hydra").mkdir(parents=True)
        (job / ".hydra" / "overrides.yaml").write_text(f"- gpc.alpha={alpha}\n- seed={seed}\n")
        (job / "metrics.json").write_text(json.dumps({"closed_loop": {"cost_ratio_median": v}}))
    ov, _, rows = sweep.collect(tmp_path)
    agg = {a["gpc.alpha"]: a for a in sweep.over_seeds(rows, ov, ["closed_loop.cost_ratio_median"])}
    assert agg["0"]["seeds"] == "0,1,2" and agg["0"]["closed_loop.cost_ratio_median"] == (1.3, 1.2, 1.6, 3)
    assert agg["1"]["closed_loop.cost_ratio_median"] == pytest.approx((1.075, 1.05, 1.1, 2))
    _, md = sweep.write(tmp_path, ["closed_loop.cost_ratio_median"])
    assert "1.3 [1.2–1.6]" in md.read_text()
