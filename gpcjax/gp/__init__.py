"""Our own Gaussian process in JAX: ARD kernels (``kernels``), exact GP and SGPR (``model``),
optax ML-II and the fitted model (``fit``), orbax checkpoints (``checkpoint``)."""

from gpcjax.gp.fit import FitConfig, GPModel, predict, predict_point

__all__ = ["FitConfig", "GPModel", "predict", "predict_point"]
