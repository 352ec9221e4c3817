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
