"""gpcjax: off-policy Gaussian Predictive Control (GPC) in JAX.

Importing the package switches JAX to float64: the GP's linear algebra and the
tests' tolerances (1e-10 dynamics agreement, 1e-9 energy drift) need it.
"""

import jax

jax.config.update("jax_enable_x64", True)

from gpcjax import dynamics  # noqa: E402

__all__ = ["dynamics"]
__version__ = "0.1.0"
