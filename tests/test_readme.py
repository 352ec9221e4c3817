"""The README's Python example runs as printed (at smoke size, on the test run's cache)."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def readme_block(heading: str) -> str:
    """The first ```python block after ``heading`` in README.md."""
    text = (ROOT / "README.md").read_text()
    rest = text[text.index(heading) :]
    return re.search(r"```python\n(.*?)```", rest, re.S).group(1)


@pytest.mark.slow
def test_the_python_example_trains_and_evaluates(smoke_cache, smoke_run, tmp_path):
    code = readme_block("## From Python")
    call = 'composed("experiment=smoke")'
    assert call in code
    code = code.replace(call, f'composed("experiment=smoke", "cache_dir={smoke_cache}")')
    env = {**os.environ, "GPCJAX_CPU_DEVICES": "1"}
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900
    )
    assert out.returncode == 0, out.stderr[-3000:]
    last = out.stdout.strip().splitlines()[-1]
    assert "cost_ratio_median" in last and "collisions" in last


def test_the_own_robot_example_plugs_in_from_the_command_line(tmp_path, monkeypatch):
    """The README's robot, saved as ``mine.py`` and named on the command line as it says, is parsed, checked and
    driven by the MPC in closed loop."""
    import numpy as np

    from gpcjax import mpc, scenarios, sim
    from gpcjax.cli import composed
    from gpcjax.config import parse

    (tmp_path / "mine.py").write_text(readme_block("## Your own robot and cost"))
    monkeypatch.syspath_prepend(str(tmp_path))
    text = (ROOT / "README.md").read_text()
    overrides = re.search(r"python -m gpcjax '(~robot)' (\+robot\.name=mine:POINT) (\+robot\.gain=8)", text).groups()
    rp = parse(composed(*overrides))
    assert (rp.robot.name, rp.robot.nx, rp.robot.nu, rp.robot.params.gain) == ("point", 6, 3, 8.0)
    assert set(rp.robot.as_dict()["code"]) == {"mine"}  # its source is in the cache keys: an edit rebuilds
    mp = rp.mpc._replace(horizon=4)
    sp = rp.scenario
    envs = scenarios.select(scenarios.make_envs(sp, rp.robot), [0], sp)
    spm = sim.SimParams(dt=sp.dt, n_steps=5, preview=mp.horizon, tau_max=mp.tau_max)
    rec = sim.rollout(mpc.mpc_policy(mp), (rp.robot, rp.cost), envs, rp.robot, rp.cost, spm)
    assert rec.x.shape == (1, 6, 6) and np.isfinite(np.asarray(rec.x)).all()
    assert float(np.abs(np.asarray(rec.x[0, :, :2] - rec.ref[0, :, :2])).max()) < 0.05  # it tracks from the start
