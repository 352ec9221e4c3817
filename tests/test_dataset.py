"""Data-set generation: deterministic, resumable, reused, and the same on two devices as on one."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from gpcjax import dataset as DS
from gpcjax import dynamics as D
from gpcjax import features as F
from gpcjax import mpc
from gpcjax import scenarios as S
from gpcjax.cost import CostParams

TINY = DS.DatasetSpec(
    robot=D.DDMRParams(),
    scenario=S.ScenarioParams(duration=3.0, pad=20, trajectories=("lemniscate_1", "ellipse_1", "sine_1")),
    cost=CostParams(),
    mpc=mpc.MPCParams(),
)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    return root, DS.generate(TINY, root, chunk_steps=10, progress=False)


def test_shapes_and_labels(tiny):
    _, ds = tiny
    assert ds.x.shape == (6, 30, 10) and ds.tau.shape == (6, 30, 2)
    assert ds.ref.shape == (6, 30, TINY.mpc.horizon + 1, 8)
    assert np.abs(ds.tau).max() <= TINY.mpc.tau_max
    # the stored state sequence is the simulated one: x_{t+1} = step(x_t, u_t)
    import jax

    step = jax.jit(jax.vmap(lambda x, u: D.step(TINY.robot, x, u, 0.1)))
    nxt = np.asarray(step(ds.x[:, :-1].reshape(-1, 10), ds.tau[:, :-1].reshape(-1, 2))).reshape(6, 29, 10)
    np.testing.assert_allclose(nxt, ds.x[:, 1:], atol=1e-12)
    X, Y = DS.training_arrays(ds, F.FeatureSpec(preview=(0, 5)))
    assert X.shape == (180, F.FeatureSpec(preview=(0, 5)).dim) and Y.shape == (180, 2)
    assert np.isfinite(X).all()


def test_same_spec_is_deterministic_and_reused(tiny, tmp_path, capsys):
    root, ds = tiny
    again = DS.generate(TINY, tmp_path, chunk_steps=15, progress=False)
    for f in ("x", "tau", "cost", "iters"):
        np.testing.assert_array_equal(getattr(ds, f), getattr(again, f))
    DS.generate(TINY, root, progress=True)
    assert "reusing" in capsys.readouterr().out
    man = DS.manifest(root / TINY.key)
    assert man["shapes"]["x"] == [6, 30, 10] and "jax" in man["versions"]


def test_interrupted_run_resumes_without_redoing_chunks(tiny, tmp_path, capsys):
    _, ds = tiny
    assert DS.generate(TINY, tmp_path, chunk_steps=10, progress=False, stop_after=2) is None
    chunks = sorted((tmp_path / TINY.key / "chunks").glob("chunk_*.npz"))
    assert len(chunks) == 2
    resumed = DS.generate(TINY, tmp_path, chunk_steps=10, progress=True)
    out = capsys.readouterr().out
    assert "resumed 2 chunks" in out and out.count("steps ") == 1  # only the last chunk computed
    np.testing.assert_array_equal(resumed.x, ds.x)
    np.testing.assert_array_equal(resumed.tau, ds.tau)
    assert json.loads((tmp_path / TINY.key / "manifest.json").read_text())["chunks_resumed"] == 2


def test_different_settings_get_a_different_key():
    assert TINY.key != DS.DatasetSpec(**{**TINY.__dict__, "mpc": TINY.mpc._replace(horizon=8)}).key
    # float noise below 12 significant digits (a config's 0.000125 vs a computed one) is the same data set
    noisy = TINY.robot._replace(I_m=TINY.robot.I_m * (1 + 1e-15))
    assert TINY.key == DS.DatasetSpec(**{**TINY.__dict__, "robot": noisy}).key
    assert TINY.key != DS.DatasetSpec(**{**TINY.__dict__, "robot": TINY.robot._replace(I_m=1.01 * TINY.robot.I_m)}).key
    assert TINY.key != DS.DatasetSpec(**{**TINY.__dict__, "modified_seed": 1}).key


def test_two_devices_give_the_same_data(tiny, tmp_path):
    _, ds = tiny
    code = textwrap.dedent(
        f"""
        import sys, numpy as np, jax
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        from test_dataset import TINY
        from gpcjax import dataset as DS
        assert jax.device_count() == 2, jax.devices()
        envs = DS.shard_envs(TINY.make_envs())
        assert len(envs.ref.sharding.device_set) == 2
        ds = DS.generate(TINY, {str(tmp_path)!r}, chunk_steps=10, progress=False)
        np.save({str(tmp_path / "x.npy")!r}, ds.x)
        np.save({str(tmp_path / "tau.npy")!r}, ds.tau)
        """
    )
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu"}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=300)
    np.testing.assert_allclose(np.load(tmp_path / "x.npy"), ds.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.load(tmp_path / "tau.npy"), ds.tau, rtol=0, atol=1e-12)


def test_nan_in_environment_rejected_before_compute(tmp_path):
    envs = TINY.make_envs()
    bad = envs._replace(obstacle=envs.obstacle.at[2, 5, 0].set(np.nan))
    with pytest.raises(ValueError, match=r"environment 2 \(batch row 2\): obstacle"):
        DS._generate(TINY, bad, tmp_path / "x", 10, False, None)
