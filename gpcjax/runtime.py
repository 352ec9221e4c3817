"""The GPC on a robot computer: numpy only, no JAX.

Loads a controller exported by :func:`gpcjax.controller.export_npz` (one ``.npz``) and makes a
decision from the robot state, the reference rows and the obstacle state: the same features
(``gpcjax.features``), kernel vector, mean and optional variance as the JAX controller
(:mod:`gpcjax.controller`), which the tests hold it to 1e-9 against. Copy this file and the
``.npz`` to the robot with ``gpcjax/__init__.py`` and ``gpcjax/featuremath.py``; they import
nothing but numpy and the standard library (``gpcjax``'s package import does not need JAX).

Example::

    from gpcjax.runtime import NumpyController
    ctrl = NumpyController.load("gpc.npz")
    tau, var = ctrl.decide(x, ref_rows, obstacle)          # (2,), (2,)
    tau, _ = ctrl.decide(x, ref_rows, obstacle, with_variance=False)
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gpcjax import featuremath

NPZ_FORMAT = "gpcjax-controller-npz-v4"  # v4: the ARD metric in raw feature units (qd, Zq, zq); v3 standardised


def _profile(kernel: str, r2: np.ndarray, variance: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Kernel value from the scaled squared distance (``gpcjax.gp.kernels`` profiles); r2 (o, m)."""
    v, a = variance[:, None], alpha[:, None]
    if kernel == "rbf":
        return v * np.exp(-0.5 * r2)
    if kernel in ("matern32", "matern52"):
        r = np.sqrt(r2)
        if kernel == "matern32":
            r = np.sqrt(3.0) * r
            return v * (1.0 + r) * np.exp(-r)
        r = np.sqrt(5.0) * r
        return v * (1.0 + r + 5.0 * r2 / 3.0) * np.exp(-r)
    if kernel == "rq":
        return v * (1.0 + r2 / (2.0 * a)) ** (-a)
    raise ValueError(f"unknown kernel {kernel!r}")


def features(spec: dict, x: np.ndarray, ref_rows: np.ndarray, obstacle: np.ndarray) -> np.ndarray:
    """``gpcjax.features.features`` in numpy (the same :mod:`gpcjax.featuremath` code): ``spec``
    is the exported ``FeatureSpec`` as a dict; ``x`` (10,), ``ref_rows`` (P+1, 8), ``obstacle`` (4,)."""
    return featuremath.features(
        np,
        tuple(spec["preview"]),
        spec["frame"],
        spec["obstacle_scale"],
        bool(spec.get("encounter", False)),
        float(spec.get("dt", 0.1)),
        bool(spec.get("cpa", False)),
        bool(spec.get("barrier", False)),
        x,
        ref_rows,
        obstacle,
    )


class NumpyController:
    """A loaded controller; see the module docstring. Arrays as in ``gpcjax.controller.Controller``."""

    def __init__(self, arrays: dict[str, np.ndarray], meta: dict):
        if meta.get("format") != NPZ_FORMAT:
            raise ValueError(
                f"controller file format {meta.get('format')!r}, expected {NPZ_FORMAT!r}: export it again "
                "(gpcjax.controller.export_npz of the controller restored from its checkpoint)"
            )
        self.meta = meta
        self.spec = meta["features"]
        self.tau_max = float(meta["tau_max"])
        self.kernel = meta["kernel"]
        self.variance = meta["variance"]
        for k, v in arrays.items():
            setattr(self, k, v)

    @classmethod
    def load(cls, path: str | Path) -> NumpyController:
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files if k != "meta"}
            meta = json.loads(str(z["meta"]))
        return cls(arrays, meta)

    def predict(self, f: np.ndarray, with_variance: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Mean (o,) and, if asked, predictive variance with noise (o,) at features ``f`` (d,)."""
        o, m = self.zq.shape
        dots = (self.Zq @ f).reshape(o, m)  # both outputs in one BLAS matrix-vector product
        r2 = np.maximum(self.zq + (self.qd @ (f * f))[:, None] - 2.0 * dots, 0.0)
        k = _profile(self.kernel, r2, self.prior, self.alpha)
        mean = np.sum(k * self.w, axis=1) * self.y_std + self.y_mean
        if not with_variance:
            return mean, None
        if self.variance == "exact":
            quad = np.array([k[i] @ (self.Wv[i] @ k[i]) for i in range(o)])
        else:  # lowrank, float32: W ≈ V Vᵀ, kᵀ W k = |Vᵀ k|² (in V's precision)
            q = np.matmul(k.astype(self.Wv.dtype)[:, None, :], self.Wv)[:, 0, :]  # (o, r)
            quad = np.sum(q * q, axis=1, dtype=np.float64)
        var = np.maximum(self.prior - quad, 0.0) + self.noise
        return mean, var * self.y_std**2

    def decide(self, x, ref_rows, obstacle, with_variance: bool = True):
        """``(tau (2,), variance (2,) or None)``; torques clipped to ``±tau_max``."""
        f = features(self.spec, np.asarray(x, float), np.asarray(ref_rows, float), np.asarray(obstacle, float))
        mean, var = self.predict(f, with_variance)
        return np.clip(mean, -self.tau_max, self.tau_max), var
