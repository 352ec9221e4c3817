"""gpcjax: off-policy Gaussian Predictive Control (GPC) in JAX.

Importing the package switches JAX to float64: the GP's linear algebra and the
tests' tolerances (1e-10 dynamics agreement, 1e-9 energy drift) need it. Import it before
any JAX computation so that the CPU-device setting below takes effect.
"""

import os

# One JAX CPU device per core, so that the batched MPC shards its environments over every core
# (measured 2.2-2.6x on 2 cores). Must be set before JAX creates its CPU client; override with
# GPCJAX_CPU_DEVICES, or by setting --xla_force_host_platform_device_count in XLA_FLAGS yourself.
_flags = os.environ.get("XLA_FLAGS", "")
if "xla_force_host_platform_device_count" not in _flags:
    _n = os.environ.get("GPCJAX_CPU_DEVICES", str(os.cpu_count() or 1))
    os.environ["XLA_FLAGS"] = f"{_flags} --xla_force_host_platform_device_count={_n}".strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from gpcjax import dynamics  # noqa: E402

__all__ = ["dynamics"]
__version__ = "0.1.0"
