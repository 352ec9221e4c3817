import jax
import pytest

import gpcjax  # noqa: F401  (switches JAX to float64)

jax.config.update("jax_enable_x64", True)


@pytest.fixture(scope="session")
def paper_envs():
    from gpcjax import scenarios

    sp = scenarios.ScenarioParams()
    return sp, scenarios.make_envs(sp)
