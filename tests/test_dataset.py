"""Data-set generation: deterministic, resumable, reused, and the same on two devices as on one."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest
from conftest import JAX_CACHE

from gpcjax import dataset as DS
from gpcjax import devices, mpc
from gpcjax import features as F
from gpcjax import robot as robots
from gpcjax import scenarios as S
from gpcjax.cost import CostParams

TINY = DS.DatasetSpec(
    robot=robots.ddmr(),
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

    step = jax.jit(jax.vmap(lambda x, u: TINY.robot.step(x, u, 0.1)))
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
    params = TINY.robot.params
    noisy = TINY.robot.replace(params=params._replace(I_m=params.I_m * (1 + 1e-15)))
    assert TINY.key == DS.DatasetSpec(**{**TINY.__dict__, "robot": noisy}).key
    moved = TINY.robot.replace(params=params._replace(I_m=1.01 * params.I_m))
    assert TINY.key != DS.DatasetSpec(**{**TINY.__dict__, "robot": moved}).key
    assert TINY.key != DS.DatasetSpec(**{**TINY.__dict__, "modified_seed": 1}).key


# Horizon 20 and 9 environments in blocks of 5: padded to 10, so 5 (odd) per device on two
# devices and two blocks on one. Before the fix of 2026-12-14
# this configuration deadlocked on two devices (jaxlib's batched LAPACK Cholesky blocked both
# pool threads); the 6-environment, horizon-10 data set never reached that code path.
SHARDED = DS.DatasetSpec(
    robot=robots.ddmr(),
    scenario=S.ScenarioParams(run_steps=12),
    cost=CostParams(),
    mpc=mpc.MPCParams(horizon=20),
    envs=tuple(range(0, 90, 10)),
    block=5,
)


@pytest.mark.slow  # a two-device subprocess (its own JAX start and compiles); the split itself: the next test
def test_two_devices_give_the_same_data_at_another_horizon_and_an_odd_batch(tmp_path):
    ds = DS.generate(SHARDED, tmp_path / "one", chunk_steps=12, progress=False)
    code = textwrap.dedent(
        f"""
        import sys, numpy as np, jax
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        from test_dataset import SHARDED
        from gpcjax import dataset as DS, devices
        if {JAX_CACHE!r}:  # the test run's compilation cache (two-device programs: their own entries)
            from pathlib import Path
            from gpcjax.cli import enable_compilation_cache
            enable_compilation_cache(Path({JAX_CACHE!r}))
        assert jax.device_count() == 2, jax.devices()
        parts = devices.split(devices.pad_rows(SHARDED.make_envs(), 10))
        assert [p.n_envs for p in parts] == [5, 5]
        assert [p.ref.devices() for p in parts] == [{{d}} for d in jax.devices()]
        ds = DS.generate(SHARDED, {str(tmp_path / "two")!r}, chunk_steps=12, progress=False)
        np.save({str(tmp_path / "x.npy")!r}, ds.x)
        np.save({str(tmp_path / "tau.npy")!r}, ds.tau)
        """
    )
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu"}
    # a pool of exactly as many threads as devices, the condition of the deadlock: the fix must not lean on the
    # extra pool thread gpcjax/__init__ adds (PJRT_NPROC), only on the solver's LAPACK-free linear algebra
    env["PJRT_NPROC"] = "2"
    # the timeout turns the deadlock (0 % CPU, forever) into a failure; a healthy subprocess ran past the 240 s this
    # bound used to be while two sweep jobs shared the 2 cores (2026-12-17), so it is generous
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=900)
    assert ds.x.shape == (9, 12, 10)
    np.testing.assert_allclose(np.load(tmp_path / "x.npy"), ds.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.load(tmp_path / "tau.npy"), ds.tau, rtol=0, atol=1e-12)


def test_split_pads_and_join_restores_the_rows():
    envs = TINY.make_envs()
    padded = devices.pad_rows(envs, 4)
    assert padded.n_envs == 8
    np.testing.assert_array_equal(np.asarray(padded.x0[:6]), np.asarray(envs.x0))
    np.testing.assert_array_equal(np.asarray(padded.x0[6:]), np.asarray(envs.x0)[[5, 5]])
    assert devices.pad_rows(envs, 3) is envs
    parts = devices.split(envs, [jax.devices()[0]] * 4)
    assert [p.n_envs for p in parts] == [2, 2, 2, 2]
    np.testing.assert_array_equal(devices.join(parts, 6).x0, np.asarray(envs.x0))


def test_resume_with_other_chunking_reuses_exact_ranges(tiny, tmp_path, capsys):
    """Chunks are matched by their step range, not their index (a 10-step chunking resumed
    with 15-step chunks once gave a 20-step data set for a 30-step spec)."""
    _, ds = tiny
    DS.generate(TINY, tmp_path, chunk_steps=10, progress=False, stop_after=2)
    resumed = DS.generate(TINY, tmp_path, chunk_steps=15, progress=True)
    out = capsys.readouterr().out
    assert out.count("steps 30/30") == 1 and "resumed 2 chunks" in out  # only steps 20-30 computed
    assert resumed.x.shape == ds.x.shape
    np.testing.assert_array_equal(resumed.x, ds.x)
    np.testing.assert_array_equal(resumed.tau, ds.tau)


def test_await_calls_reports_progress_and_stops_a_stalled_computation(capsys):
    import time

    class Pending:
        """Stands for an array whose computation takes ``seconds`` (jax.block_until_ready calls this)."""

        def __init__(self, seconds):
            self.seconds = seconds

        def block_until_ready(self):
            time.sleep(self.seconds)
            return self

    with pytest.raises(DS.GenerationStalled, match=r"test stage: no result after"):
        DS.await_calls([lambda: Pending(2.0)], limit_s=0.3, heartbeat_s=0.1, what="test stage", log=print)
    assert "test stage: still running after" in capsys.readouterr().out
    _, waited = DS.await_calls([lambda: Pending(0.5)], limit_s=30, heartbeat_s=10, what="test stage")
    assert 0.4 < waited < 30


def test_stalled_chunk_names_the_settings_and_leaves_a_resumable_cache(tiny, tmp_path, monkeypatch):
    _, ds = tiny
    real, calls = DS.await_calls, []

    def stall_second(thunks, limit_s, heartbeat_s, what, log=None):
        calls.append(limit_s)
        if len(calls) == 2:
            raise DS.GenerationStalled(f"{what}: no result after 1 s (limit {limit_s:.0f} s)")
        return real(thunks, limit_s, heartbeat_s, what, log)

    monkeypatch.setattr(DS, "await_calls", stall_second)
    wd = DS.Watchdog(factor=10.0, floor_s=7.0, heartbeat_s=60.0)
    with pytest.raises(DS.GenerationStalled, match=r"steps 10-20 of 30.*horizon 10, 6 environments.*1 finished"):
        DS.generate(TINY, tmp_path, chunk_steps=10, progress=False, watchdog=wd)
    assert calls[0] == 7.0  # the first chunk gets the floor
    monkeypatch.setattr(DS, "await_calls", real)
    again = DS.generate(TINY, tmp_path, chunk_steps=10, progress=False)
    np.testing.assert_array_equal(again.x, ds.x)
    assert DS.manifest(tmp_path / TINY.key)["chunks_resumed"] == 1


def test_validate_names_the_bad_field(tiny):
    _, ds = tiny
    DS.validate(ds, 6, 30, TINY.mpc.horizon, TINY.robot)
    with pytest.raises(ValueError, match="'x' has shape"):
        DS.validate(ds, 6, 60, TINY.mpc.horizon, TINY.robot)
    bad = ds._replace(tau=np.where(np.arange(6)[:, None, None] == 4, np.nan, ds.tau))
    with pytest.raises(ValueError, match="'tau' is not finite in environment row 4"):
        DS.validate(bad, 6, 30, TINY.mpc.horizon, TINY.robot)


def test_nan_in_environment_rejected_before_compute(tmp_path):
    envs = TINY.make_envs()
    bad = envs._replace(obstacle=envs.obstacle.at[2, 5, 0].set(np.nan))
    with pytest.raises(ValueError, match=r"environment 2 \(batch row 2\): obstacle"):
        DS._generate(TINY, bad, tmp_path / "x", 10, False, None)


def test_a_code_change_misses_the_cache(tmp_path, monkeypatch):
    """The key holds a hash of the closed loop's code: change what a module does and the key
    changes; edit only its comments, docstrings or layout and it does not."""
    from gpcjax import fingerprint

    assert TINY.as_dict()["code"] == fingerprint.code(fingerprint.DATASET_MODULES)
    mod = tmp_path / "gpcjax_fp_probe.py"
    monkeypatch.syspath_prepend(str(tmp_path))

    import importlib

    def key(text):
        mod.write_text(text)
        fingerprint.code.cache_clear()
        importlib.invalidate_caches()
        return fingerprint.code(("gpcjax_fp_probe",))

    base = key('"""Doc."""\n\n\ndef f(x):\n    """Twice."""\n    return 2 * x  # double\n')
    same = [
        '"""Another doc."""\n\n\ndef f(x):\n    """Two times x."""\n    return 2 * x  # a new comment\n',
        "def f(x):\n    return 2*x\n",  # no docstrings, other layout
        '"""Doc."""\n# a comment line\n\n\ndef f(x):\n\n    return (2 * x)\n',
    ]
    changed = [
        '"""Doc."""\n\n\ndef f(x):\n    """Twice."""\n    return 3 * x  # double\n',
        '"""Doc."""\n\n\ndef f(y):\n    """Twice."""\n    return 2 * y  # double\n',
        '"""Doc."""\n\n\ndef f(x):\n    """Twice."""\n    return 2.0 * x  # double\n',
        '"""Doc."""\n\n\ndef f(x):\n    s = "Twice."\n    return 2 * x\n',  # a string that is not a docstring
    ]
    assert all(key(t) == base for t in same)
    assert len({base, *(key(t) for t in changed)}) == 1 + len(changed)
    fingerprint.code.cache_clear()


def test_bit_relevant_settings_and_modules_are_in_the_fingerprint(monkeypatch):
    """The package's process settings (``gpcjax/__init__``), the device split, the jax versions,
    XLA flags and, for a GP fit, the BLAS threads are part of the keys."""
    import gpcjax
    from gpcjax import fingerprint

    assert {"gpcjax", "gpcjax.devices"} <= set(fingerprint.DATASET_MODULES) & set(fingerprint.GP_MODULES)
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    fingerprint.code.cache_clear()
    gp0, ds0 = fingerprint.code(fingerprint.GP_MODULES), fingerprint.code(fingerprint.DATASET_MODULES)
    monkeypatch.setattr(gpcjax, "BLAS_THREADS", gpcjax.BLAS_THREADS + 1)
    fingerprint.code.cache_clear()
    assert fingerprint.code(fingerprint.GP_MODULES) != gp0  # the fit's Cholesky rounds by thread count
    assert fingerprint.code(fingerprint.DATASET_MODULES) == ds0  # the MPC uses no BLAS (gpcjax.linalg)
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=true --xla_force_host_platform_device_count=7")
    fingerprint.code.cache_clear()
    assert fingerprint.code(fingerprint.DATASET_MODULES) != ds0
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=7")  # the device count alone: no
    fingerprint.code.cache_clear()
    assert fingerprint.code(fingerprint.DATASET_MODULES) == ds0
    fingerprint.code.cache_clear()


def test_damaged_cache_entry_is_regenerated_and_refresh_rebuilds(tiny, tmp_path, capsys):
    root, ds = tiny
    import shutil

    shutil.copytree(root / TINY.key, tmp_path / TINY.key)
    final = tmp_path / TINY.key / "dataset.npz"
    final.write_bytes(final.read_bytes()[:1000])  # a truncated file, as a crash or a full disk leaves
    again = DS.generate(TINY, tmp_path, chunk_steps=10)
    assert "unusable" in capsys.readouterr().out
    np.testing.assert_array_equal(again.tau, ds.tau)
    created = json.loads((tmp_path / TINY.key / "manifest.json").read_text())["created"]
    DS.generate(TINY, tmp_path, chunk_steps=10)
    assert "reusing" in capsys.readouterr().out
    fresh = DS.generate(TINY, tmp_path, chunk_steps=10, refresh=True)
    out = capsys.readouterr().out
    assert "refreshing" in out and "reusing" not in out
    np.testing.assert_array_equal(fresh.tau, ds.tau)  # rebuilt, and deterministic
    man = json.loads((tmp_path / TINY.key / "manifest.json").read_text())
    assert man["chunks_resumed"] == 0 and man["created"] >= created


def test_compile_all_returns_the_executables_in_order():
    """The concurrent compiles of :func:`gpcjax.dataset.compile_all` come back in the order of their
    programs (a swap would run one device's part through another program)."""
    x = jax.numpy.arange(3.0)
    progs = [jax.jit(lambda v, k=k: v * k + k).lower(x) for k in (1.0, 2.0, 3.0)]
    outs = [np.asarray(exe(x)) for exe in DS.compile_all(progs)]
    for k, out in zip((1.0, 2.0, 3.0), outs):
        np.testing.assert_array_equal(out, np.arange(3.0) * k + k)
    assert len(DS.compile_all(progs[:1])) == 1
