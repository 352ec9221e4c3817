import os

# the tests run on one CPU device (the sharding test starts its own two-device process)
os.environ.setdefault("GPCJAX_CPU_DEVICES", "1")

import jax  # noqa: E402
import pytest  # noqa: E402

import gpcjax  # noqa: E402, F401  (switches JAX to float64)

jax.config.update("jax_enable_x64", True)


@pytest.fixture(scope="session")
def paper_envs():
    from gpcjax import scenarios

    sp = scenarios.ScenarioParams()
    return sp, scenarios.make_envs(sp)


def composed(*overrides):
    """The Hydra-composed config (a plain dict) with ``overrides``."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from gpcjax.cli import CONF_DIR

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=list(overrides))
    return OmegaConf.to_container(cfg, resolve=True)


@pytest.fixture(scope="session")
def smoke_cache(tmp_path_factory):
    """A data-set / GP / compilation cache shared by every smoke-sized run of the session."""
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory, smoke_cache):
    """Run directory of ``experiment=smoke`` (the whole default pipeline, tiny)."""
    from gpcjax.cli import run_from_config

    run_dir = tmp_path_factory.mktemp("smoke")
    run_from_config(composed("experiment=smoke", f"cache_dir={smoke_cache}"), run_dir)
    return run_dir


SMOKE_FIXTURES = {"smoke_run", "smoke_cache", "experiment_runs"}


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``--dist loadgroup``) every test that uses the session's smoke run
    goes to one worker, so the smoke pipeline runs once; the other tests spread over the rest."""
    for item in items:
        if SMOKE_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.xdist_group("smoke"))
