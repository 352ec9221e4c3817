"""A real Hydra multirun (joblib launcher, two parallel jobs) and its summary table."""

import csv
import json
import os
import subprocess
import sys

import pytest

from gpcjax import sweep


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["parallel", "local"])
def test_multirun_and_summary(tmp_path, smoke_cache, smoke_run, launcher):
    """Two smoke jobs through the joblib launcher (the default) and as real submitit jobs
    (``hydra/launcher=local``: hydra-submitit-launcher's local executor)."""
    # the smoke run filled the cache: both jobs reuse its data set and its GP fit
    sweep_dir = tmp_path / "sweep"
    env = {**os.environ, "GPCJAX_CPU_DEVICES": "1"}
    cmd = [
        sys.executable,
        "-m",
        "gpcjax",
        "-m",
        f"hydra/launcher={launcher}",
        "experiment=smoke",
        "gpc.alpha=0,1",
        "gpc.second_split=null",
        "figures=false",
        f"cache_dir={smoke_cache}",
        f"hydra.sweep.dir={sweep_dir}",
    ]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    if launcher == "local":  # submitit jobs: their own logs and pickled results
        logs = "".join(p.read_text() for p in (sweep_dir / ".submitit").glob("*/*_log.out"))
        assert len(list((sweep_dir / ".submitit").glob("*/*_result.pkl"))) == 2
    else:
        logs = res.stdout
    assert "reusing" in logs  # the data set was not regenerated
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
