"""A real Hydra multirun (joblib launcher, two parallel jobs) and its summary table."""

import csv
import json
import os
import subprocess
import sys

import pytest

from gpcjax import sweep


@pytest.mark.slow
def test_multirun_with_joblib_and_summary(tmp_path, smoke_cache, smoke_run):
    # the smoke run filled the cache: both jobs reuse its data set and its GP fit
    sweep_dir = tmp_path / "sweep"
    env = {**os.environ, "GPCJAX_CPU_DEVICES": "1"}
    cmd = [
        sys.executable,
        "-m",
        "gpcjax",
        "-m",
        "experiment=smoke",
        "gpc.alpha=0,1",
        "gpc.second_split=null",
        "figures=false",
        f"cache_dir={smoke_cache}",
        f"hydra.sweep.dir={sweep_dir}",
    ]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "reusing" in res.stdout  # the data set was not regenerated
    csv_path, md_path = sweep.write(sweep_dir, sweep.KEY_METRICS)
    rows = list(csv.DictReader(csv_path.open()))
    assert sorted(r["gpc.alpha"] for r in rows) == ["0", "1"]
    assert all(r["status"] == "ok" for r in rows)
    for r in rows:
        m = json.loads((sweep_dir / r["job"] / "metrics.json").read_text())
        assert float(r["closed_loop.cost_ratio_median"]) == pytest.approx(m["closed_loop"]["cost_ratio_median"])
        assert m["gp"]["reused"] is True
    assert "closed_loop.supervised_gpc_share" in md_path.read_text()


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
