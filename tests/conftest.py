import os
from pathlib import Path

# the tests run on one CPU device (the sharding test starts its own two-device process)
os.environ.setdefault("GPCJAX_CPU_DEVICES", "1")

import pytest  # noqa: E402

import gpcjax  # noqa: E402  (switches JAX to float64)
from gpcjax import robot as robots

gpcjax.setup()  # the CLI's process settings (one device, from GPCJAX_CPU_DEVICES above; BLAS threads; dispatch)

# JAX's persistent compilation cache for the tests and the runs they start (JAX keys a program by
# its HLO, the compiler options and the jax version, so a reuse is always right): a second test run
# on this machine loads the compiled MPC, GP and closed-loop programs instead of compiling them.
# GPCJAX_TEST_JAX_CACHE= (empty) turns it off; another path moves it.
JAX_CACHE = os.environ.get("GPCJAX_TEST_JAX_CACHE", str(Path(__file__).resolve().parents[1] / ".pytest_cache" / "jax"))
if JAX_CACHE:
    from gpcjax.cli import enable_compilation_cache

    enable_compilation_cache(Path(JAX_CACHE))


@pytest.fixture(scope="session")
def paper_envs():
    from gpcjax import scenarios

    sp = scenarios.ScenarioParams()
    return sp, scenarios.make_envs(sp)


@pytest.fixture(scope="session")
def encounter_envs(paper_envs):
    """8 of the paper's environments (rows spread over the 90), each started 30 steps before its
    meeting (``scenarios.time_shift``): ``(rows, shifted envs)``."""
    import numpy as np

    from gpcjax import scenarios as S

    _, envs = paper_envs
    rows = np.linspace(0, 89, 8).astype(int)
    k = np.round(np.asarray(envs.t_meet)[rows] / 0.1).astype(int) - 30
    return rows, S.time_shift(S.select(envs, rows.tolist()), k, 0.1, robots.ddmr())


@pytest.fixture(scope="session")
def encounter_closed_loop(encounter_envs):
    """Closed-loop runs of the default MPC through an obstacle encounter in the 8 environments of
    ``encounter_envs`` (45 steps): the OCP instances and warm starts the MPC met (``mpc.instances_from_record``)."""
    from gpcjax import mpc, sim
    from gpcjax.cost import CostParams

    robot, mp = robots.ddmr(), mpc.MPCParams()
    _, shifted = encounter_envs
    spm = sim.SimParams(dt=0.1, n_steps=45, preview=mp.horizon, tau_max=mp.tau_max)
    return sim.rollout(mpc.mpc_policy(mp), (robot, CostParams()), shifted, robot, CostParams(), spm)


def composed(*overrides):
    """The Hydra-composed config (a plain dict) with ``overrides``."""
    from gpcjax.cli import composed as compose

    return compose(*overrides)


def share_compiled(cache: Path, jax_dir: Path) -> Path:
    """``cache`` (made if missing) whose compilation cache ``cache/jax`` is a link to ``jax_dir`` (made if
    missing): runs on ``cache`` build their own data sets and fits and reuse the compiled programs (JAX keys
    a program by its text, the compiler and its flags, so a reuse is always right)."""
    jax_dir.mkdir(parents=True, exist_ok=True)
    cache.mkdir(parents=True, exist_ok=True)
    (cache / "jax").symlink_to(jax_dir.resolve(), target_is_directory=True)
    return cache


@pytest.fixture(scope="session")
def smoke_cache(tmp_path_factory):
    """A data-set / GP / compilation cache shared by every smoke-sized run of the test run; its
    compiled programs are the persistent test cache's (``JAX_CACHE``) where that is on."""
    cache = tmp_path_factory.mktemp("cache")
    return share_compiled(cache, Path(JAX_CACHE)) if JAX_CACHE else cache


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory, smoke_cache):
    """Run directory of ``experiment=smoke`` (the whole default pipeline, tiny)."""
    from gpcjax.cli import run_from_config

    run_dir = tmp_path_factory.mktemp("smoke")
    run_from_config(composed("experiment=smoke", f"cache_dir={smoke_cache}"), run_dir)
    return run_dir


PAPER_EXPERIMENTS = ("s1", "s2", "s5", "table3", "timing", "showcase")  # experiment.name of gpcjax.experiments.paper


@pytest.fixture(scope="session")
def experiment_runs(tmp_path_factory, smoke_cache, smoke_run):
    """Run directories of every paper experiment at smoke size (``experiment=smoke
    experiment.name=<name>``), by name; they reuse the smoke run's data set and GP fit."""
    from gpcjax.cli import run_from_config

    out = {}
    for name in PAPER_EXPERIMENTS:
        run_dir = tmp_path_factory.mktemp(name)
        run_from_config(composed("experiment=smoke", f"experiment.name={name}", f"cache_dir={smoke_cache}"), run_dir)
        out[name] = run_dir
    return out


def smoke_command(cache, *overrides, multirun: bool = False) -> list[str]:
    """``python -m gpcjax [-m] experiment=smoke`` on ``cache``, lean: no figures, no second split, no
    look-ahead supervisor, no barrier filter, no timing (the test run's in-process smoke run covers those); α as given
    (``gpc.switch_quantile=null``), so that ``gpc.alpha`` overrides apply."""
    import sys

    return [
        sys.executable, "-m", "gpcjax", *(["-m"] if multirun else []), "experiment=smoke", "figures=false",
        "gpc.second_split=null", "gpc.lookahead=0", "gpc.barrier=false", "gpc.timing_envs=0",
        "gpc.switch_quantile=null", f"cache_dir={cache}", *overrides,
    ]  # fmt: skip


# metrics.json sections whose numbers must not depend on how a run got its artefacts (built,
# reused, resumed after an interrupt); keys with these fragments measure time or provenance
COMPARED = ("dataset", "gp", "closed_loop")
VOLATILE = ("seconds", "reused", "_ms")


def comparable(m: dict) -> dict:
    return {s: {k: v for k, v in m[s].items() if not any(w in k for w in VOLATILE)} for s in COMPARED if s in m}


@pytest.fixture(scope="session")
def sweep_cache(tmp_path_factory, smoke_cache):
    """The cache of the multirun tests and the resume test (filled by :func:`joblib_sweep`). Its
    compiled programs are the smoke cache's (JAX keys them by the program, the compiler and its flags,
    so a reuse is always right): the smoke-sized runs of the test run compile each program once."""
    return share_compiled(tmp_path_factory.mktemp("sweep_cache"), smoke_cache / "jax")


@pytest.fixture(scope="session")
def joblib_sweep(tmp_path_factory, sweep_cache):
    """A real multirun of two smoke jobs (``gpc.alpha=0,1``) through the default joblib launcher
    on an empty cache: the first job builds the data set and the GP fit, the other waits on
    their locks and reuses them. Returns ``(sweep dir, completed process)``."""
    import os
    import subprocess

    sweep_dir = tmp_path_factory.mktemp("joblib_sweep")
    env = {**os.environ, "GPCJAX_CPU_DEVICES": "1"}
    cmd = smoke_command(
        sweep_cache, "hydra/launcher=parallel", "gpc.alpha=0,1", f"hydra.sweep.dir={sweep_dir}", multirun=True
    )
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    return sweep_dir, res


# tests that share a run-wide fixture run on one xdist worker, so the fixture is built once (the
# sweep's cache shares the smoke cache's compiled programs: one group; the MPC's and the
# sensitivities' tests share the closed loop through an encounter)
GROUPS = {
    "smoke": {"smoke_run", "smoke_cache", "experiment_runs", "sweep_cache", "joblib_sweep"},
    "encounter": {"encounter_closed_loop"},
}


def module_fixture(item) -> str | None:
    """The name of a module-scoped fixture ``item`` uses, if any."""
    info = getattr(item, "_fixtureinfo", None)
    for name in getattr(item, "fixturenames", ()):
        defs = info.name2fixturedefs.get(name, ()) if info is not None else ()
        if any(d.scope == "module" for d in defs):
            return name
    return None


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``--dist loadgroup``) the tests of one group (:data:`GROUPS`: those
    that use the test run's smoke run; those that use the sweep cache) go to one worker, and so do
    the tests of a module that share a module-scoped fixture (built once, not once per worker:
    each costs 15-30 s of compiles); the other tests spread over the rest."""
    for item in items:
        names = set(getattr(item, "fixturenames", ()))
        group = next((g for g, fixtures in GROUPS.items() if fixtures & names), None)
        if group is None and (fixture := module_fixture(item)) is not None:
            group = f"{item.module.__name__}.{fixture}"
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
