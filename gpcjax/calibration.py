"""Calibration of the GP's predictive variance by state class.

A state is an *encounter* state when the obstacle is nearer than :data:`ENCOUNTER_DISTANCE`, else
a *tracking* state (:func:`encounter_mask`). With ``z = |y − μ| / σ`` the standardised error of a
label ``y`` under the predictive ``N(μ, σ²)``, a calibrated Gaussian has ``P(z ≤ 1) = 0.683`` and
``P(z ≤ 2) = 0.954`` (:data:`GAUSSIAN_COVERAGE`); :func:`coverage` reports both per class.

:func:`gaussian_nll` scores the whole predictive distribution (a proper score). A post-hoc factor on
the variance per class, chosen on validation environments, was studied and rejected
(``studies/calibration``): the errors are heavier-tailed than any one Gaussian width fits.
"""

from __future__ import annotations

import math

import numpy as np

ENCOUNTER_DISTANCE = 1.5  # m: a state with the obstacle nearer than this is an encounter state (3 r_th)
CLASSES = ("tracking", "encounter")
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


def gaussian_nll(mu, var, Y, near) -> dict[str, float]:
    """Mean negative log density of the labels under ``N(μ, σ²)`` per class (a proper score:
    lower is better; it penalises both over- and under-wide variances)."""
    z, near = _checked(mu, var, Y, near)
    nll = 0.5 * (z**2 + np.log(2 * np.pi * np.asarray(var, float)))
    return {name: float(nll[mask].mean()) for name, mask in zip(CLASSES, (~near, near)) if mask.any()}
