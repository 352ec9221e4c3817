"""Sensitivity-augmented training data: perturbed copies of the MPC's labelled encounter states,
labelled to first order with the MPC's own sensitivity (Krishnamoorthy, IEEE TAC 2022).

Around a labelled state ``x`` (the obstacle nearer than ``distance``) the copies are
``x' = lift(x, s)``: the state moved along the constraint manifold by ``s`` = (longitudinal,
lateral) offset in the robot's frame, heading, forward speed and yaw rate, drawn from a normal
distribution with standard deviations ``scales`` (the public state stays consistent,
``q̇ = S(q) η``; wheel angles kept). Their labels are ``clip(τ + J (x' − x), ±τ_max)`` with ``J =
∂τ₀*/∂x₀`` of the OCP at that state (:func:`gpcjax.sensitivity.solution_sensitivity`; zero for a
bound-held torque). The OCP is solved once more at the state, warm-started from the labels that
follow it (the closed loop's next ``N`` decisions), and a state is used only where that solution's
first torque agrees with the label (``AGREE_NM``) and no solver fell back: the sensitivity is then
the one of the solution the label came from. The reference and the obstacle stay as they were.
"""

from __future__ import annotations

from functools import cache
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gpcjax import dynamics, features, mpc
from gpcjax import sensitivity as SE
from gpcjax.cost import CostParams

AGREE_NM = 1e-3  # N·m: the re-solved first torque must match the label to this
DIRECTIONS = ("longitudinal", "lateral", "heading", "speed", "yaw_rate")  # m, m, rad, m/s, rad/s
BLOCK = 512  # states per compiled call (one shape: one trace)


class AugmentParams(NamedTuple):
    """``copies`` perturbed copies per labelled encounter state (0: off); ``distance`` (m): a
    state is an encounter state if the obstacle is nearer; ``scales``: standard deviations of the
    perturbation along :data:`DIRECTIONS`; ``seed``: the perturbations' seed."""

    copies: int = 0
    distance: float = 1.5
    scales: tuple[float, ...] = (0.05, 0.05, 0.05, 0.02, 0.05)
    seed: int = 0


class Labelled(NamedTuple):
    """Labelled states (n rows): state (10,), reference rows (R, 8), obstacle (4,), label (2,), the
    warm start of a re-solve (N, 2; scaled torques: the next N labels) and the OCP's previous input
    (2, scaled: the previous label; it enters only with ``mpc.r_du`` > 0)."""

    x: np.ndarray
    ref: np.ndarray
    obstacle: np.ndarray
    tau: np.ndarray
    warm: np.ndarray
    u_prev: np.ndarray


def validate(ap: AugmentParams) -> None:
    if ap.copies < 0:
        raise ValueError(f"gpc.augment_copies: must be >= 0, got {ap.copies}")
    if not ap.distance > 0:
        raise ValueError(f"gpc.augment_distance: must be > 0, got {ap.distance}")
    if len(ap.scales) != len(DIRECTIONS) or min(ap.scales) < 0:
        names = ", ".join(DIRECTIONS)
        raise ValueError(f"gpc.augment_scales: {len(DIRECTIONS)} values >= 0 ({names}), got {ap.scales}")


def lift(robot: dynamics.DDMRParams, x: jax.Array, s: jax.Array) -> jax.Array:
    """The state ``x`` moved along the constraint manifold by ``s`` (:data:`DIRECTIONS`)."""
    c, sn = jnp.cos(x[2]), jnp.sin(x[2])
    pose = jnp.stack([x[0] + c * s[0] - sn * s[1], x[1] + sn * s[0] + c * s[1], x[2] + s[2]])
    v, w = dynamics.body_rates(robot, x[8:10])
    return dynamics.state_on_manifold(robot, pose, v + s[3], w + s[4], wheels=x[3:5])


def from_closed_loops(x, ref, obstacle, tau, horizon: int, tau_max: float) -> Labelled:
    """The labelled states of closed loops, (E, T, ...) arrays flattened environment-major: the
    warm start at step t is the scaled labels of steps t … t+N−1 (the last repeated past the
    end), the previous input the label of step t−1 (zero at t = 0)."""
    tau = np.asarray(tau)
    E, T = tau.shape[:2]
    idx = np.minimum(np.arange(T)[:, None] + np.arange(horizon)[None, :], T - 1)  # (T, N)
    scaled = np.clip(tau / tau_max, -1.0, 1.0)
    prev = np.concatenate([np.zeros_like(scaled[:, :1]), scaled[:, :-1]], axis=1)
    ref = np.asarray(ref)
    return Labelled(
        np.asarray(x).reshape(-1, 10),
        ref.reshape(-1, *ref.shape[2:]),
        np.asarray(obstacle).reshape(-1, 4),
        tau.reshape(-1, 2),
        scaled[:, idx].reshape(-1, horizon, 2),
        prev.reshape(-1, 2),
    )


def copies(mp, robot, cp, spec, x, ref, obstacle, tau, warm, u_prev, s):
    """One labelled state's copies ``s`` (C, 5): the OCP re-solved from ``warm``, its sensitivity,
    the perturbed states (C, 10), their features (C, d) and first-order labels (C, 2), and whether
    the state is usable (the re-solve agrees with ``tau``, no fallback, a finite sensitivity)."""
    N, tau_max = mp.horizon, mp.tau_max
    data = mpc.OCPData(x0=x, ref=ref[: N + 1], obstacle=obstacle, u_prev=u_prev)
    U, _, fallback = mpc.solve(mp, robot, cp, data, warm)
    J = SE.decision_sensitivity(SE.solution_sensitivity(mp, robot, cp, data, U), tau_max).x0  # (2, 10)
    xs = jax.vmap(lambda si: lift(robot, x, si))(s)  # (C, 10)
    labels = jnp.clip(tau + (xs - x) @ J.T, -tau_max, tau_max)
    feats = jax.vmap(lambda xi: features.features(spec, xi, ref, obstacle))(xs)
    ok = ~fallback & jnp.all(jnp.abs(tau_max * U[0] - tau) < AGREE_NM) & jnp.all(jnp.isfinite(J))
    return xs, feats, labels, ok


@cache
def _compiled(mp, robot, cp, spec):
    """:func:`copies` over a block of states, jitted once per setting (one trace for every round)."""
    return jax.jit(jax.vmap(lambda *a: copies(mp, robot, cp, spec, *a)[1:]))


def augment(
    ap: AugmentParams,
    mp: mpc.MPCParams,
    robot: dynamics.DDMRParams,
    cp: CostParams,
    spec: features.FeatureSpec,
    states: Labelled,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """``(X (n', d), Y (n', 2), stats)``: ``ap.copies`` labelled copies of every encounter state of
    ``states`` where the re-solve agrees (module docstring); ``stats``: ``augment_states`` (encounter
    states), ``augment_used`` (those that agreed), ``augment_points`` (n')."""
    validate(ap)
    d = spec.dim
    dist = np.linalg.norm(np.asarray(states.x)[:, :2] - np.asarray(states.obstacle)[:, :2], axis=1)
    rows = np.nonzero(dist < ap.distance)[0]
    stats = {"augment_states": int(rows.size), "augment_used": 0, "augment_points": 0}
    if ap.copies == 0 or rows.size == 0:
        return np.zeros((0, d)), np.zeros((0, 2)), stats
    rng = np.random.default_rng(ap.seed)
    s = rng.normal(size=(rows.size, ap.copies, len(DIRECTIONS))) * np.asarray(ap.scales)
    fn = _compiled(mp, robot, cp, spec)
    X, Y, ok = [], [], []
    pad = (-rows.size) % BLOCK
    idx = np.concatenate([rows, np.repeat(rows[:1], pad)])  # whole blocks; the padding is dropped below
    s = np.concatenate([s, np.zeros((pad, *s.shape[1:]))])
    for i in range(0, idx.size, BLOCK):
        r = idx[i : i + BLOCK]
        fx, fy, fo = fn(*(a[r] for a in states), s[i : i + BLOCK])
        X.append(np.asarray(fx)), Y.append(np.asarray(fy)), ok.append(np.asarray(fo))
    X, Y, ok = (np.concatenate(a)[: rows.size] for a in (X, Y, ok))
    keep = ok & np.isfinite(X).all(axis=(1, 2)) & np.isfinite(Y).all(axis=(1, 2))
    stats.update(augment_used=int(keep.sum()), augment_points=int(keep.sum() * ap.copies))
    return X[keep].reshape(-1, d), Y[keep].reshape(-1, 2), stats
