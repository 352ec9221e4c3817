"""``python -m gpcjax`` interrupted during the data set (SIGINT) and during the GP fit (SIGTERM),
then run again, ends with the metrics of an uninterrupted run (the joblib sweep's α = 0 job,
the same settings, built from an empty cache)."""

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from conftest import COMPARED, comparable, share_compiled, smoke_command


def run_until(cmd, env, marker: str | None, sig: int, log: Path) -> int:
    """Run ``cmd``; once a line of its output contains ``marker``, send ``sig``. Returns the exit code."""
    with log.open("w") as out:
        # a shell's background job (`cmd &` without job control) ignores SIGINT, and a Python started
        # with SIGINT ignored never raises KeyboardInterrupt: give the run the default disposition
        p = subprocess.Popen(
            cmd,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
        sent = False
        t0 = time.monotonic()
        for line in p.stdout:
            out.write(line)
            if marker is not None and not sent and marker in line:
                p.send_signal(sig)
                sent = True
            if time.monotonic() - t0 > 600:
                p.kill()
                break
        rc = p.wait(timeout=120)
    assert marker is None or sent, f"never saw {marker!r}; see {log}"
    return rc


@pytest.mark.slow
def test_interrupted_runs_resume_to_the_uninterrupted_metrics(tmp_path, sweep_cache, joblib_sweep):
    # compiled code may be shared (it is keyed by the program); data sets and fits may not
    cache = share_compiled(tmp_path / "cache", sweep_cache / "jax")
    env = {**os.environ, "GPCJAX_CPU_DEVICES": "1", "PYTHONUNBUFFERED": "1"}
    cmd = smoke_command(cache, "gpc.alpha=0", f"hydra.run.dir={tmp_path / 'run'}")
    # 1: Ctrl-C once the first data-set chunk is written (its progress line)
    rc = run_until(cmd, env, "] steps ", signal.SIGINT, tmp_path / "1.log")
    log1 = (tmp_path / "1.log").read_text()
    assert rc == 130 and "interrupted" in log1, log1[-2000:]
    # 2: resumes the data set, then a scheduler's SIGTERM during the GP stage
    rc = run_until(cmd, env, "GP: sgpr", signal.SIGTERM, tmp_path / "2.log")
    log2 = (tmp_path / "2.log").read_text()
    assert rc == 130 and "interrupted" in log2 and "resumed 1 chunks" in log2, log2[-2000:]
    metrics = tmp_path / "run" / "metrics.json"
    assert not metrics.exists() or "closed_loop" not in json.loads(metrics.read_text())
    # 3: to the end
    rc = run_until(cmd, env, None, 0, tmp_path / "3.log")
    assert rc == 0, (tmp_path / "3.log").read_text()[-3000:]
    resumed = json.loads(metrics.read_text())
    sweep_dir, res = joblib_sweep
    assert res.returncode == 0, res.stderr[-3000:]
    (job,) = [p for p in sweep_dir.glob("*/metrics.json") if "gpc.alpha=0" in p.parent.name]
    reference = json.loads(job.read_text())
    assert comparable(resumed) == comparable(reference)
    assert set(comparable(resumed)) == set(COMPARED)
