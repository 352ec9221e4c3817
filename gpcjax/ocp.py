"""The MPC's optimal control problem: the paper's objective, its prediction model and its Gauss–Newton model.

The OCP (``eq:OCP`` discretised as ``eq:opt``), single shooting over the torque sequence::

    J(U) = Σ_{k=1..N} C(x_k, x_{r,t+k}, ê_k)  +  r_u Σ_k ‖u_k‖²  +  r_du Σ_k ‖u_k − u_{k−1}‖²
    x_{k+1} = F(x_k, τ_max u_k),   u_k ∈ U = [−1, 1]^nu,   x_0 = x(t_0)

with ``F`` the robot's step (:class:`gpcjax.robot.Robot`), ``C = J_x + J_c`` the cost's running cost of the
planar state (``eq:jx``, ``eq:jc``; :mod:`gpcjax.objective`, the paper's :mod:`gpcjax.cost`), and the
obstacle predicted at constant velocity with delay δ (``eq:pred``):
``ê_k = p(t_0) + v(t_0) (k dt + δ)``. Decision variables are the torques scaled by the bound,
``u = τ / τ_max`` (this conditions the problem: all variables live in [−1, 1]). The input and
input-rate penalties ``r_u``, ``r_du`` are not in the paper; ``r_u`` defaults to a small value
that keeps the problem strictly convex far from the obstacle, ``r_du`` to 0.

The solvers are :mod:`gpcjax.solvers`; the warm-started policy and its multi-start :mod:`gpcjax.mpc`; the
SLSQP reference :mod:`gpcjax.slsqp`.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gpcjax.constants import DT, TAU_MAX
from gpcjax.objective import Cost
from gpcjax.prediction import obstacle_at
from gpcjax.robot import Robot
from gpcjax.solvers import SOLVERS

Array = jax.Array


class MPCParams(NamedTuple):
    """MPC settings (static under ``jit``).

    Attributes:
        horizon: N, prediction steps of ``dt``.
        solver: one of :data:`SOLVERS`.
        iters: iterations per control step (a cap for the jaxopt solvers).
        tol: projected-gradient ∞-norm below which a solve counts as converged.
        delta: obstacle-prediction delay δ of ``eq:pred`` (s).
        r_u: penalty on ‖u‖² (u = τ/τ_max); not in the paper.
        r_du: penalty on ‖u_k − u_{k−1}‖² (u_{−1} = the last applied input); not in the paper.
        tau_max: input bound, U = [−tau_max, tau_max]^nu.
        dt: control period (s); the prediction model's step.
        lr: step size of the first-order solvers (``pgd`` initial step, ``adam``).
        starts: warm starts solved per control step, the cheapest solution kept: 1 = the shifted
            last solution (the paper's warm start); 3 (default) = also that start turned right and
            left (:func:`warm_starts`), so that the MPC can switch to the other side of the obstacle.
        turn: the turn added to the shifted solution by the extra starts, in scaled torque
            along the robot's turn direction (``Robot.turn``; the DDMR's: equal torques on both wheels).
        encounter_dist: with ``starts=3``, the extra starts are solved only at steps where the
            shifted start's solution plans to pass within this distance (m) of the predicted
            obstacle (:func:`plan_clearance`); ``None``: at every step. Default 0.75 m =
            ``r_th + 5/k`` of the default cost (k = 20), beyond which ``J_c`` is under 1 % of
            ``q_c``; it does not follow ``cost.k`` (``cost=soft``, k = 6, would ask ~1.33 m).
        encounter_share: with ``encounter_dist`` set, under ``vmap``, the extra starts of the
            environments that need them are solved in rounds of this share of the batch's lanes
            (:func:`_encounter_starts`).
        encounter_iters: with ``encounter_dist`` set, the turned starts' iteration cap.
    """

    horizon: int = 10
    solver: str = "gauss_newton"
    iters: int = 40
    tol: float = 1e-5
    delta: float = 0.0
    r_u: float = 1e-3
    r_du: float = 0.0
    tau_max: float = TAU_MAX
    dt: float = DT
    lr: float = 0.05
    starts: int = 3
    turn: float = 0.5
    encounter_dist: float | None = 0.75
    encounter_share: float = 0.25
    encounter_iters: int = 10


class OCPData(NamedTuple):
    """One OCP instance. x0: (nx,); ref: (N+1, 8) rows t…t+N; obstacle: (4,) at t; u_prev: (nu,)."""

    x0: Array
    ref: Array
    obstacle: Array
    u_prev: Array


def predict_obstacle(obstacle: Array, horizon: int, dt: float, delta: float) -> Array:
    """Constant-velocity prediction (``eq:pred``): positions (N, 2) at ``k dt + δ``, k = 1..N."""
    k = jnp.arange(1, horizon + 1) * dt + delta
    return obstacle_at(obstacle, k[:, None])


# jitted inside the solver: its trace (and its derivatives' and batches' traces) is cached, not repeated
# at each of the ~20 places a solver program predicts states (the MPC programs traced 2-6x faster)
@partial(jax.jit, static_argnums=3)
def _step(robot: Robot, x: Array, u: Array, dt: float) -> Array:
    return robot.step(x, u, dt)


def predict_states(mp: MPCParams, robot: Robot, x0: Array, U: Array) -> Array:
    """Predicted states (N, nx) ``x_1 … x_N`` under scaled inputs ``U`` (N, nu)."""

    def body(x, u):
        xn = _step(robot, x, mp.tau_max * u, mp.dt)
        return xn, xn

    return jax.lax.scan(body, x0, U)[1]


def ocp_cost(mp: MPCParams, robot: Robot, cp: Cost, data: OCPData, U: Array) -> Array:
    """``J(U)`` of ``eq:opt`` plus the optional input terms; ``U`` (N, nu) scaled inputs."""
    xs = robot.planar_state(predict_states(mp, robot, data.x0, U))
    obs = predict_obstacle(data.obstacle, mp.horizon, mp.dt, mp.delta)
    stage = jax.vmap(cp.running)(xs, data.ref[1 : mp.horizon + 1], obs)
    du = jnp.diff(jnp.concatenate([data.u_prev[None], U]), axis=0)
    return jnp.sum(stage) + mp.r_u * jnp.sum(U**2) + mp.r_du * jnp.sum(du**2)


def validate(mp: MPCParams) -> None:
    """Raise ``ValueError`` naming the offending setting before any compute."""
    if mp.horizon < 1:
        raise ValueError(f"mpc.horizon: must be >= 1, got {mp.horizon}")
    if mp.solver not in SOLVERS:
        raise ValueError(f"mpc.solver: must be one of {list(SOLVERS)}, got {mp.solver!r}")
    for name in ("iters", "encounter_iters"):
        if getattr(mp, name) < 1:
            raise ValueError(f"mpc.{name}: must be >= 1, got {getattr(mp, name)}")
    if not mp.tau_max > 0:
        raise ValueError(f"mpc.tau_max: the bounds [-tau_max, tau_max] need tau_max > 0, got {mp.tau_max}")
    if not mp.dt > 0:
        raise ValueError(f"mpc.dt: must be > 0, got {mp.dt}")
    if mp.starts not in (1, 3):
        raise ValueError(f"mpc.starts: must be 1 (the shifted solution) or 3 (also turned each way), got {mp.starts}")
    if not 0 < mp.encounter_share <= 1:
        raise ValueError(f"mpc.encounter_share: must be in (0, 1], got {mp.encounter_share}")
    if mp.encounter_dist is not None and not mp.encounter_dist >= 0:
        raise ValueError(f"mpc.encounter_dist: must be >= 0 or None, got {mp.encounter_dist}")
    for name in ("tol", "delta", "r_u", "r_du", "lr", "turn"):
        if not getattr(mp, name) >= 0:
            raise ValueError(f"mpc.{name}: must be >= 0, got {getattr(mp, name)}")


def replace_from_text(mp: MPCParams, fields: dict[str, str]) -> MPCParams:
    """``mp`` with fields given as text (a benchmark's ``key=value`` arguments): each cast to its
    default's type, ``null`` for ``None``; an unknown key or a bad value raises ``ValueError``."""
    out = {}
    for key, text in fields.items():
        if key not in MPCParams._fields:
            raise ValueError(f"{key!r} is not an MPCParams field ({', '.join(MPCParams._fields)})")
        default = MPCParams._field_defaults[key]
        out[key] = None if text == "null" else type(default if default is not None else 0.0)(text)
    new = mp._replace(**out)
    validate(new)
    return new


def check_data(data: OCPData, horizon: int) -> None:
    """Eager check of one OCP instance: shapes and finiteness (NaN in a state or reference)."""
    if data.ref.shape[0] < horizon + 1:
        raise ValueError(f"reference has {data.ref.shape[0]} rows, horizon {horizon} needs {horizon + 1}")
    for name in OCPData._fields:
        a = np.asarray(getattr(data, name))
        if not np.all(np.isfinite(a)):
            raise ValueError(f"OCP {name} contains NaN or inf at {np.argwhere(~np.isfinite(a))[:3].tolist()}")


def gauss_newton_model(mp: MPCParams, robot: Robot, cp: Cost, data: OCPData, z: Array):
    """Exact gradient and a generalised Gauss–Newton curvature of ``J`` from one ``jacfwd``.

    Built from the cost's declared structure (:mod:`gpcjax.objective`): with ``J_k = ∂x_k/∂z`` (forward
    mode, nu N tangents through the rollout) and ``J_e = ∂e/∂s · J_s`` the residual's, tracking ``Σ eᵀ Q e``
    gives ``g = 2 Σ J_eᵀ Q e``, ``H = 2 Σ J_eᵀ Q J_e``; the proximity term ``φ(d_k)`` gives ``g = φ' ∇d``,
    ``H = max(φ'', 0) ∇d ∇dᵀ`` (the ``φ' ∇²d`` term is dropped); the input terms are quadratic and exact.
    Positive semi-definite by construction.
    """
    N, nu = mp.horizon, robot.nu
    U = z.reshape(N, nu)
    states = lambda zz: predict_states(mp, robot, data.x0, zz.reshape(N, nu))  # noqa: E731
    xs, Jx = jax.jvp(states, (z,), (jnp.zeros_like(z),))[0], jax.jacfwd(states)(z)  # (N, nx), (N, nx, nu N)
    refs = data.ref[1 : N + 1]
    planar = np.asarray(robot.planar)
    e = jax.vmap(cp.residual)(xs[:, planar], refs)  # (N, m)
    q = cp.weights()
    rows = getattr(cp, "residual_rows", None)
    if rows is not None:  # ∂e/∂s selects rows of the planar state
        Je = Jx[:, planar[np.asarray(rows)], :]  # (N, m, nu N)
    else:
        Je = jnp.einsum("kis,ksn->kin", jax.vmap(jax.jacfwd(cp.residual))(xs[:, planar], refs), Jx[:, planar, :])
    g = 2.0 * jnp.einsum("kin,ki->n", Je, q * e)
    H = 2.0 * jnp.einsum("kin,ki,kim->nm", Je, jnp.broadcast_to(q, e.shape), Je)
    obs = predict_obstacle(data.obstacle, N, mp.dt, mp.delta)
    diff = xs[:, :2] - obs
    dist = jnp.sqrt(jnp.sum(diff**2, axis=1) + 1e-12)
    grad_d = jnp.einsum("ki,kin->kn", diff / dist[:, None], Jx[:, :2, :])  # (N, nu N)
    _, d1, d2 = cp.proximity(dist)
    g = g + grad_d.T @ d1
    H = H + jnp.einsum("k,kn,km->nm", jnp.maximum(d2, 0.0), grad_d, grad_d)
    # input penalties (exact): r_u ‖U‖² + r_du ‖ΔU‖²
    n = z.size
    D = jnp.eye(N) - jnp.eye(N, k=-1)  # ΔU = D U − e_0 u_prev
    dU = D @ U - jnp.zeros_like(U).at[0].set(data.u_prev)
    g = g + 2 * mp.r_u * z + 2 * mp.r_du * (D.T @ dU).ravel()
    H = H + 2 * mp.r_u * jnp.eye(n) + 2 * mp.r_du * jnp.kron(D.T @ D, jnp.eye(nu))
    return g, H


def plan_clearance(mp: MPCParams, robot: Robot, data: OCPData, U: Array) -> Array:
    """Closest distance (m) between the plan ``U``'s predicted positions and the obstacle's
    (``eq:pred``) over the horizon: the collision term ``J_c`` of ``eq:jc`` is negligible beyond
    ``r_th + 5/k`` (under 1 % of ``q_c``), so a plan passing farther has no obstacle to go round."""
    xs = predict_states(mp, robot, data.x0, U)
    obs = predict_obstacle(data.obstacle, mp.horizon, mp.dt, mp.delta)
    return jnp.min(jnp.linalg.norm(xs[:, :2] - obs, axis=1))
