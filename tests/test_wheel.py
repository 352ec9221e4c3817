"""The package as a user installs it: a wheel built from this tree, installed into a fresh virtual
environment, runs ``gpcjax experiment=smoke`` from an empty directory (the configs ship inside the
package); and the numpy runtime installed without JAX (the wheel without its dependencies, numpy
alone) decides as the JAX controller of that run does."""

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from conftest import comparable, share_compiled

ROOT = Path(__file__).resolve().parents[1]

# installing the wheel into a fresh venv fetches its dependencies from the package index
pytestmark = [pytest.mark.slow, pytest.mark.network]


def sh(*cmd, cwd=None, timeout=900, env=None):
    out = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert out.returncode == 0, f"{' '.join(map(str, cmd))}\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}"
    return out.stdout


def venv(path: Path) -> Path:
    sh(sys.executable, "-m", "venv", path)
    return path / "bin" / "python"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    dist, src = tmp_path_factory.mktemp("dist"), tmp_path_factory.mktemp("src") / "gpcjax"
    # from a copy of the sources: pip builds in the tree it is given (build/), and a stale build/ of this
    # checkout could carry a module that has left the package into the wheel
    skip = shutil.ignore_patterns(
        ".git", ".venv*", "runs", "build", "dist", "*.egg-info", ".pytest_cache", "__pycache__"
    )
    shutil.copytree(ROOT, src, ignore=skip)
    sh(sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", dist, src)
    (whl,) = dist.glob("gpcjax-*.whl")
    return whl


def clean_env() -> dict:
    """The environment without this test run's settings (a user's shell)."""
    drop = ("GPCJAX_CPU_DEVICES", "GPCJAX_TEST_JAX_CACHE", "PYTHONPATH", "VIRTUAL_ENV")
    return {k: v for k, v in os.environ.items() if k not in drop}


@pytest.fixture(scope="module")
def installed_run(wheel, tmp_path_factory, smoke_run, smoke_cache) -> tuple[Path, Path]:
    """``(the full venv's python, the smoke run's directory)``. The run starts from an empty directory with
    an empty data-set cache; only its compiled programs come from the test run's smoke run (``smoke_cache``'s
    ``jax``: JAX keys a program by its text, the compiler and its flags, not by the package's path), which
    is why it runs on one CPU device as the tests do (the device count is one of those flags)."""
    py = venv(tmp_path_factory.mktemp("venv_full") / "v")
    sh(py, "-m", "pip", "install", "-q", wheel, timeout=1200)
    work = tmp_path_factory.mktemp("empty_dir")
    share_compiled(work / "cache", smoke_cache / "jax")
    env = {**clean_env(), "GPCJAX_CPU_DEVICES": "1"}
    cmd = (py.parent / "gpcjax", "experiment=smoke", "figures=false", "hydra.run.dir=run", "cache_dir=cache")
    sh(*cmd, cwd=work, env=env)
    return py, work / "run"


def test_the_wheel_ships_the_configs_and_runs_the_smoke_pipeline_from_an_empty_directory(
    wheel, installed_run, smoke_run
):
    import zipfile

    names = zipfile.ZipFile(wheel).namelist()
    assert "gpcjax/conf/config.yaml" in names and "gpcjax/conf/gpc/paper.yaml" in names
    assert any(n.endswith("licenses/LICENSE") for n in names)
    py, run = installed_run
    m = json.loads((run / "metrics.json").read_text())
    assert {"dataset", "gp", "closed_loop", "closed_loop_trajectory", "timing", "stages"} <= set(m)
    # the installed package computes what this checkout computes (the test run's in-process smoke run)
    assert comparable(m) == comparable(json.loads((smoke_run / "metrics.json").read_text()))
    # the installed package, not this checkout
    where = sh(py, "-c", "import gpcjax, pathlib; print(pathlib.Path(gpcjax.__file__).resolve())", cwd=run)
    assert str(ROOT) not in where and "site-packages" in where


def test_the_numpy_runtime_installs_and_decides_without_jax(wheel, installed_run, tmp_path):
    py_full, run = installed_run
    py = venv(tmp_path / "v")
    sh(py, "-m", "pip", "install", "-q", "numpy", timeout=600)
    sh(py, "-m", "pip", "install", "-q", "--no-deps", wheel)
    rng = np.random.default_rng(0)
    m = json.loads((run / "metrics.json").read_text())
    assert m["closed_loop"]["test_envs"] > 0
    # observations near a real state: the robot at rest near the origin, a reference ahead, an obstacle nearby
    n, P = 8, 11
    x = np.zeros((n, 10))
    x[:, :3] = rng.normal(0, 0.3, (n, 3))
    ref = np.zeros((n, P, 8))
    ref[:, :, 0] = np.linspace(0, 1, P) + rng.normal(0, 0.1, (n, 1))
    ref[:, :, 1] = rng.normal(0, 0.2, (n, 1))
    ref[:, :, 3] = 1.0
    ob = np.concatenate([rng.normal(0.8, 0.3, (n, 2)), rng.normal(0, 0.2, (n, 2))], axis=1)
    np.savez(tmp_path / "obs.npz", x=x, ref=ref, ob=ob)
    head = f"import numpy as np\nz = np.load({str(tmp_path / 'obs.npz')!r})\nn = len(z['x'])\n"
    numpy_only = head + textwrap.dedent(
        f"""
        try:
            import jax  # noqa: F401
        except ImportError:
            pass
        else:
            raise SystemExit("jax is installed in the runtime's environment")
        from gpcjax.runtime import NumpyController
        c = NumpyController.load({str(run / "gpc_controller.npz")!r})
        taus = [c.decide(z["x"][i], z["ref"][i], z["ob"][i], with_variance=False)[0] for i in range(n)]
        np.save({str(tmp_path / "numpy.npy")!r}, np.array(taus))
        """
    )
    with_jax = head + textwrap.dedent(
        f"""
        from gpcjax import controller
        c, _, _ = controller.restore({str(run / "gp_checkpoint")!r})
        d = controller.compile_decide(c, with_variance=False)
        taus = [np.asarray(d(z["x"][i], z["ref"][i], z["ob"][i])[0]) for i in range(n)]
        np.save({str(tmp_path / "jax.npy")!r}, np.array(taus))
        """
    )
    sh(py, "-c", numpy_only, cwd=tmp_path, env=clean_env())
    sh(py_full, "-c", with_jax, cwd=tmp_path, env=clean_env())
    a, b = np.load(tmp_path / "numpy.npy"), np.load(tmp_path / "jax.npy")
    assert a.shape == (n, 2) and np.ptp(a) > 0
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
