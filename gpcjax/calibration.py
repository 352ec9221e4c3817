"""Calibration of the GP's predictive variance by state class, and its post-hoc scale.

A state is an *encounter* state when the obstacle is nearer than :data:`ENCOUNTER_DISTANCE`, else
a *tracking* state (:func:`encounter_mask`). With ``z = |y − μ| / σ`` the standardised error of a
label ``y`` under the predictive ``N(μ, σ²)``, a calibrated Gaussian has ``P(z ≤ 1) = 0.683`` and
``P(z ≤ 2) = 0.954`` (:data:`GAUSSIAN_COVERAGE`); :func:`coverage` reports both per class.

:func:`variance_scale` chooses, per class and output, a factor ``s²`` on the variance from the data
it is given (row 0 tracking, row 1 encounter): by quantile matching at ±1σ or by maximum
likelihood. Numpy only, like :mod:`gpcjax.runtime`.
"""

from __future__ import annotations

import math

import numpy as np

ENCOUNTER_DISTANCE = 1.5  # m: a state with the obstacle nearer than this is an encounter state (3 r_th)
CLASSES = ("tracking", "encounter")  # the rows of a variance scale
GAUSSIAN_COVERAGE = {1: math.erf(1 / math.sqrt(2)), 2: math.erf(2 / math.sqrt(2))}  # 0.6827, 0.9545


def encounter_mask(x, obstacle) -> np.ndarray:
    """True where the obstacle is nearer than :data:`ENCOUNTER_DISTANCE`: ``x`` (..., ≥2) robot
    states, ``obstacle`` (..., ≥2) obstacle states (positions first), any matching leading shape."""
    x, obstacle = np.asarray(x), np.asarray(obstacle)
    return np.linalg.norm(x[..., :2] - obstacle[..., :2], axis=-1) < ENCOUNTER_DISTANCE


def _checked(mu, var, Y, near) -> tuple[np.ndarray, np.ndarray]:
    """``(z (n, o), near (n,))``: the standardised errors, after the shapes and variances are checked."""
    mu, var, Y, near = np.asarray(mu, float), np.asarray(var, float), np.asarray(Y, float), np.asarray(near)
    if mu.ndim != 2 or var.shape != mu.shape or Y.shape != mu.shape:
        raise ValueError(f"calibration: want mu, var, Y of one shape (n, o); got {mu.shape}, {var.shape}, {Y.shape}")
    if near.shape != (mu.shape[0],) or near.dtype != bool:
        raise ValueError(f"calibration: near must be a boolean ({mu.shape[0]},) mask; got {near.dtype} {near.shape}")
    if not (np.all(np.isfinite(var)) and np.all(var > 0)):
        raise ValueError("calibration: every predictive variance must be finite and > 0")
    return np.abs(Y - mu) / np.sqrt(var), near


def coverage(mu, var, Y, near, prefix: str = "test_coverage") -> dict[str, float]:
    """Shares of the labels ``Y`` (n, o) inside ``μ ± σ`` and ``μ ± 2σ`` of the predictive
    ``mu``, ``var`` (n, o): over all states ``<prefix>_1sigma``, ``_2sigma`` and per class
    (``near`` (n,) True: encounter) ``<prefix>_1sigma_encounter`` … A class without a state has no key."""
    z, near = _checked(mu, var, Y, near)
    out = {f"{prefix}_{k}sigma": float(np.mean(z <= k)) for k in (1, 2)}
    for name, mask in zip(CLASSES, (~near, near)):
        if mask.any():
            out.update({f"{prefix}_{k}sigma_{name}": float(np.mean(z[mask] <= k)) for k in (1, 2)})
    return out


SCALE_METHODS = ("quantile", "likelihood")


def variance_scale(mu, var, Y, near, method: str = "quantile", min_states: int = 50) -> np.ndarray:
    """The post-hoc variance scale (2, o) — rows :data:`CLASSES` — chosen on this data, per class
    and output, from ``z = |y − μ| / σ``:

    * ``"quantile"``: ``s² = q²`` with ``q`` the 0.683 quantile of ``z`` (±1σ calibrated here);
    * ``"likelihood"``: ``s² = mean(z²)``, the factor that minimises the Gaussian negative log
      density here (σ-scaling, Levi et al. 2019).

    A class with fewer than ``min_states`` states keeps 1 (too few to set a scale)."""
    if method not in SCALE_METHODS:
        raise ValueError(f"variance scale method: must be one of {list(SCALE_METHODS)}, got {method!r}")
    z, near = _checked(mu, var, Y, near)
    scale = np.ones((2, z.shape[1]))
    for i, mask in enumerate((~near, near)):
        if mask.sum() >= min_states:
            if method == "quantile":
                s2 = np.quantile(z[mask], GAUSSIAN_COVERAGE[1], axis=0) ** 2
            else:
                s2 = np.mean(z[mask] ** 2, axis=0)
            scale[i] = np.maximum(s2, 1e-12)  # a label set the GP matches exactly still keeps a variance
    return scale


def scaled(var, near, scale) -> np.ndarray:
    """The variances ``var`` (n, o) times the class row of ``scale`` (2, o) at each state (``near``: encounter)."""
    scale = np.asarray(scale, float)
    return np.asarray(var) * np.where(np.asarray(near)[:, None], scale[1], scale[0])


def gaussian_nll(mu, var, Y, near) -> dict[str, float]:
    """Mean negative log density of the labels under ``N(μ, σ²)`` per class (a proper score:
    lower is better; it penalises both over- and under-wide variances)."""
    z, near = _checked(mu, var, Y, near)
    nll = 0.5 * (z**2 + np.log(2 * np.pi * np.asarray(var, float)))
    return {name: float(nll[mask].mean()) for name, mask in zip(CLASSES, (~near, near)) if mask.any()}
