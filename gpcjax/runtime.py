"""The GPC on a robot computer: numpy only, no JAX.

Loads a controller exported by :func:`gpcjax.controller.export_npz` (one ``.npz``) and makes a
decision from the robot state, the reference rows and the obstacle state: the same features
(``gpcjax.features``), kernel vector, mean and optional variance as the JAX controller
(:mod:`gpcjax.controller`), which the tests hold it to 1e-9 against. Copy this file and the
``.npz`` to the robot with the other modules of :data:`FILES` (``gpcjax/__init__.py``, ``featuremath.py``,
``prediction.py``, ``straightline.py``, ``constants.py``); they import nothing but numpy and the standard
library (``gpcjax``'s package import does not need JAX).

Speed: on loading, the features (:mod:`gpcjax.featuremath`, written once for numpy and JAX) are
traced into straight-line float arithmetic (:mod:`gpcjax.straightline`), and the kernel's scale
and the outputs' scaling are folded into the stored arrays, so a mean-only decision is one traced
call and about ten numpy calls on the kernel vector (``benchmarks/gpc.py`` times it beside the
compiled JAX decision).

Example::

    from gpcjax.runtime import NumpyController
    ctrl = NumpyController.load("gpc.npz")
    tau, var = ctrl.decide(x, ref_rows, obstacle)          # (nu,), (nu,)
    tau, _ = ctrl.decide(x, ref_rows, obstacle, with_variance=False)
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gpcjax import featuremath, straightline
from gpcjax.constants import BARRIER_OFFSET, DT

FILES = ("__init__.py", "runtime.py", "featuremath.py", "prediction.py", "straightline.py", "constants.py")
"""The package's files the runtime needs on a robot computer (``gpcjax/`` of each), and all it imports."""

NPZ_FORMAT = "gpcjax-controller-npz-v5"  # v5: the robot's state layout and the barrier point in the features
# v4 (the ARD metric in raw feature units; v3 standardised) had the DDMR's layout and the 0.1 m point: read with them
READS = (NPZ_FORMAT, "gpcjax-controller-npz-v4")


# the kernel profiles of ``gpcjax.gp.kernels`` as κ(r²) = v · g(c r²): the scale c is folded into the
# metric when the controller loads, so a decision computes s = c r² directly and then g(s)
_METRIC_SCALE = {"rbf": -0.5, "matern32": 3.0, "matern52": 5.0}


def _unit_profile(kernel: str, s: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """``κ(r²) / v`` from the folded squared distance ``s`` (o, m), overwritten (one buffer)."""
    if kernel == "rbf":  # s = −r²/2 ≤ 0
        return np.exp(s, out=s)
    if kernel in ("matern32", "matern52"):
        r = np.sqrt(s)  # √3 r or √5 r
        e = np.exp(-r)
        if kernel == "matern32":
            r += 1.0
        else:  # 1 + √5 r + 5 r²/3
            s *= 1.0 / 3.0
            r += 1.0
            r += s
        r *= e
        return r
    if kernel == "rq":  # s = r² / (2 a) per output
        s += 1.0
        return np.power(s, -alpha[:, None], out=s)
    raise ValueError(f"unknown kernel {kernel!r}")


def feature_function(spec: dict) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """``gpcjax.features.features`` for the exported ``spec`` (a dict), traced once into straight-line Python on floats
    (:mod:`gpcjax.straightline`; ~10x faster than numpy on this small vector, same arithmetic)."""
    shapes = [(int(spec.get("nx", 10)),), (max(spec["preview"]) + 1, 8), (4,)]
    return straightline.compile_function(lambda xp, x, r, o: _featuremath(xp, spec, x, r, o), shapes)


def _featuremath(xp: Any, spec: dict, x: Any, ref_rows: Any, obstacle: Any) -> Any:
    """``gpcjax.features.features`` with the exported ``FeatureSpec`` as a dict (``xp``: the tracer's)."""
    return featuremath.features(
        xp,
        tuple(spec["preview"]),
        spec["frame"],
        spec["obstacle_scale"],
        bool(spec.get("encounter", False)),
        float(spec.get("dt", DT)),
        bool(spec.get("cpa", False)),
        bool(spec.get("barrier", False)),
        float(spec.get("barrier_offset", BARRIER_OFFSET)),
        bool(spec.get("lateral", False)),
        tuple(spec.get("planar", (0, 1, 2, 5, 6, 7))),
        x,
        ref_rows,
        obstacle,
    )


class NumpyController:
    """A loaded controller; see the module docstring. Arrays as in ``gpcjax.controller.Controller``."""

    def __init__(self, arrays: dict[str, np.ndarray], meta: dict):
        if meta.get("format") not in READS:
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
        self._prepare()

    @classmethod
    def load(cls, path: str | Path) -> NumpyController:
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files if k != "meta"}
            meta = json.loads(str(z["meta"]))
        return cls(arrays, meta)

    def _prepare(self) -> None:
        """Fold the kernel's scale into the metric and the outputs' scaling into the mean weights
        (a decision then runs ~10 numpy calls on the (o, m) kernel vector)."""
        o, m = self.zq.shape
        if self.kernel not in _METRIC_SCALE and self.kernel != "rq":
            raise ValueError(f"unknown kernel {self.kernel!r}")
        c = _METRIC_SCALE.get(self.kernel)
        c = np.full((o, 1), c) if c is not None else 1.0 / (2.0 * self.alpha[:, None])
        self._Zm = -2.0 * (self.Zq.reshape(o, m, -1) * c[:, :, None]).reshape(o * m, -1)
        self._zm, self._qm = self.zq * c, self.qd * c
        self._bound = np.minimum if self.kernel == "rbf" else np.maximum  # the folded r² ≥ 0 (rbf: −r²/2 ≤ 0)
        wb = np.zeros((o * m, o))  # block-diagonal: one matrix-vector product gives every output's mean
        for i in range(o):
            wb[i * m : (i + 1) * m, i] = self.w[i] * self.prior[i] * self.y_std[i]
        self._wb = wb
        self._features = feature_function(self.spec)

    def predict(self, f: np.ndarray, with_variance: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Mean (o,) and, if asked, predictive variance with noise (o,) at features ``f`` (d,)."""
        o, m = self.zq.shape
        s = (self._Zm @ f).reshape(o, m)  # both outputs in one BLAS matrix-vector product
        s += self._zm
        s += (self._qm @ (f * f))[:, None]
        self._bound(s, 0.0, out=s)
        g = _unit_profile(self.kernel, s, self.alpha)
        mean = g.reshape(-1) @ self._wb + self.y_mean
        if not with_variance:
            return mean, None
        k = g * self.prior[:, None]
        if self.variance == "exact":
            quad = np.array([k[i] @ (self.Wv[i] @ k[i]) for i in range(o)])
        else:  # lowrank, float32: W ≈ V Vᵀ, kᵀ W k = |Vᵀ k|² (in V's precision)
            q = np.matmul(k.astype(self.Wv.dtype)[:, None, :], self.Wv)[:, 0, :]  # (o, r)
            quad = np.sum(q * q, axis=1, dtype=np.float64)
        var = np.maximum(self.prior - quad, 0.0) + self.noise
        return mean, var * self.y_std**2

    def decide(self, x, ref_rows, obstacle, with_variance: bool = True):
        """``(u (nu,), variance (nu,) or None)``; inputs clipped to ``±tau_max``."""
        f = self._features(x, ref_rows, obstacle)
        mean, var = self.predict(f, with_variance)
        np.maximum(mean, -self.tau_max, out=mean)  # np.clip's wrapper costs more than these two on a 2-vector
        return np.minimum(mean, self.tau_max, out=mean), var
