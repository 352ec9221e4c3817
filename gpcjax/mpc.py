"""Nonlinear MPC: the paper's optimal control problem and solvers behind one interface.

The OCP (``eq:OCP`` discretised as ``eq:opt``), single shooting over the torque sequence::

    J(U) = Σ_{k=1..N} C(x_k, x_{r,t+k}, ê_k)  +  r_u Σ_k ‖u_k‖²  +  r_du Σ_k ‖u_k − u_{k−1}‖²
    x_{k+1} = F(x_k, τ_max u_k),   u_k ∈ U = [−1, 1]^nu,   x_0 = x(t_0)

with ``F`` the robot's step (:class:`gpcjax.robot.Robot`), ``C = J_x + J_c`` the running cost of its planar
state (``eq:jx``, ``eq:jc``; :func:`running_cost`), and the
obstacle predicted at constant velocity with delay δ (``eq:pred``):
``ê_k = p(t_0) + v(t_0) (k dt + δ)``. Decision variables are the torques scaled by the bound,
``u = τ / τ_max`` (this conditions the problem: all variables live in [−1, 1]). The input and
input-rate penalties ``r_u``, ``r_du`` are not in the paper; ``r_u`` defaults to a small value
that keeps the problem strictly convex far from the obstacle, ``r_du`` to 0.

Solvers (``MPCParams.solver``), all of one signature ``solve(f, z0, mp) -> (z, SolveInfo)``:

* ``"gauss_newton"`` (default, chosen by measurement, see ``benchmarks/mpc.py``): projected
  Newton (Bertsekas' two-metric projection) with the generalised Gauss–Newton curvature of the
  tracking and collision terms (:func:`gauss_newton_model`, positive semi-definite, solved by the
  plain-XLA Cholesky of ``gpcjax.linalg``), a parallel line search along the projection arc, in
  a ``while_loop`` of at most ``iters`` iterations;
* ``"newton"``: the same with the exact Hessian, made positive definite by eigenvalue clipping;
* ``"pgd"``: ``jaxopt.ProjectedGradient`` on the box;
* ``"lbfgsb"``: ``jaxopt.LBFGSB``;
* ``"adam"``: optax Adam with ``optax.projections.projection_box`` in a fixed-length scan.

``jaxopt`` is no longer developed upstream; it is used only here, behind this interface.

Warm starts (:func:`solve_multistart`): the paper's solver starts from the shifted last solution and
keeps the side of the obstacle that start is on. By default the plan turned right and left is solved
too, where the obstacle is in reach of the plan (``MPCParams.encounter_dist``), and the cheapest
solution kept; under ``vmap`` only the environments that need the extra solves pay for them.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache, partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_batching import custom_vmap

from gpcjax import linalg
from gpcjax.cost import CostParams, running_cost, tracking_error, tracking_weights
from gpcjax.robot import Robot
from gpcjax.sim import Observation, Policy

Array = jax.Array

__all__ = [
    "MPCParams",
    "OCPData",
    "SolveInfo",
    "MPCState",
    "running_cost",
    "ocp_cost",
    "solve",
    "mpc_policy",
    "ocp_data",
    "validate",
    "solve_slsqp",
    "solve_batch",
    "SOLVERS",
]

SOLVERS = ("gauss_newton", "newton", "pgd", "lbfgsb", "adam")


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
    tau_max: float = 0.2
    dt: float = 0.1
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


class SolveInfo(NamedTuple):
    """Per-solve diagnostics (scalars): final cost, iterations used, converged flag."""

    cost: Array
    iters: Array
    converged: Array


class MPCState(NamedTuple):
    """Policy state: the last solution U (N, nu) in scaled units, and the last applied u (nu,)."""

    U: Array
    u_prev: Array


# --------------------------------------------------------------------------- the OCP


def predict_obstacle(obstacle: Array, horizon: int, dt: float, delta: float) -> Array:
    """Constant-velocity prediction (``eq:pred``): positions (N, 2) at ``k dt + δ``, k = 1..N."""
    k = jnp.arange(1, horizon + 1) * dt + delta
    return obstacle[None, :2] + k[:, None] * obstacle[None, 2:4]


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


def ocp_cost(mp: MPCParams, robot: Robot, cp: CostParams, data: OCPData, U: Array) -> Array:
    """``J(U)`` of ``eq:opt`` plus the optional input terms; ``U`` (N, nu) scaled inputs."""
    xs = robot.planar_state(predict_states(mp, robot, data.x0, U))
    obs = predict_obstacle(data.obstacle, mp.horizon, mp.dt, mp.delta)
    stage = jax.vmap(partial(running_cost, cp))(xs, data.ref[1 : mp.horizon + 1], obs)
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


# --------------------------------------------------------------------------- solvers


def _proj_grad_norm(z: Array, g: Array) -> Array:
    return jnp.max(jnp.abs(jnp.clip(z - g, -1.0, 1.0) - z))


def _projected_second_order(
    f: Callable[[Array], Array],
    model: Callable[[Array], tuple[Array, Array]],
    z0: Array,
    mp: MPCParams,
    psd: bool = False,
) -> tuple[Array, SolveInfo]:
    """Two-metric projected Newton on the box [−1, 1]ⁿ with a curvature model ``model(z) -> (g, H)``.

    ``g`` must be the exact gradient; ``H`` any symmetric curvature, made positive definite by
    eigenvalue clipping on the free variables, or, with ``psd=True`` (``H`` known positive
    semi-definite, as Gauss–Newton's), by a small Levenberg–Marquardt shift and a Cholesky solve.
    Each iteration tries Newton steps along the projection arc and curvature-scaled
    projected-gradient steps (a parallel line search on the exact cost) and keeps the best. A
    ``while_loop`` of at most ``mp.iters`` iterations that stops once the projected gradient is
    below ``mp.tol`` or no candidate improves; under ``vmap`` the batch runs until its last lane
    stops (finished lanes are masked).
    """
    alphas = jnp.array([1.0, 0.5, 0.25, 0.1, 0.02])
    betas = jnp.array([1.0, 8.0])

    def cond(carry):
        return (carry[2] < mp.iters) & ~carry[3]

    def body(carry):
        z, fz, it, _ = carry
        g, H = model(z)
        pg = _proj_grad_norm(z, g)
        eps = jnp.minimum(1e-3, pg)
        active = ((z <= -1.0 + eps) & (g > 0)) | ((z >= 1.0 - eps) & (g < 0))
        free = ~active
        Hf = jnp.where(free[:, None] & free[None, :], H, 0.0) + jnp.diag(jnp.where(free, 0.0, 1.0))
        gf = jnp.where(free, g, 0.0)
        if psd:
            lmax = jnp.maximum(jnp.max(jnp.abs(jnp.diag(Hf))), 1e-8)
            Hreg = Hf + (1e-8 + 1e-6 * lmax) * jnp.eye(z.size)
            d = -linalg.cho_solve(linalg.cholesky(Hreg), gf)  # plain XLA: no LAPACK call (see linalg)
        else:
            w, V = jnp.linalg.eigh(Hf)
            lmax = jnp.maximum(jnp.max(jnp.abs(w)), 1e-8)
            w = jnp.maximum(w, 1e-8 + 1e-6 * lmax)
            d = -(V @ ((V.T @ gf) / w))
        # active variables take a diagonally scaled projected-gradient step (onto their bound)
        d = jnp.where(free, d, -g / jnp.maximum(jnp.abs(jnp.diag(H)), 1e-8))
        dirs = jnp.concatenate([alphas[:, None] * d[None], -(betas[:, None] / lmax) * g[None]])
        cands = jnp.clip(z[None] + dirs, -1.0, 1.0)
        fc = jax.vmap(f)(cands)
        fc = jnp.where(jnp.isfinite(fc), fc, jnp.inf)
        best = jnp.argmin(fc)
        improve = (fc[best] < fz) & (pg >= mp.tol)
        z = jnp.where(improve, cands[best], z)
        fz = jnp.where(improve, fc[best], fz)
        return z, fz, it + improve.astype(it.dtype), ~improve

    init = (z0, f(z0), jnp.asarray(0), jnp.asarray(False))
    z, fz, it, _ = jax.lax.while_loop(cond, body, init)
    return z, SolveInfo(cost=fz, iters=it, converged=_proj_grad_norm(z, jax.grad(f)(z)) < mp.tol)


def _newton(f, z0, mp):
    """Projected Newton with the exact Hessian (forward-over-reverse)."""
    grad, hess = jax.grad(f), jax.hessian(f)
    return _projected_second_order(f, lambda z: (grad(z), hess(z)), z0, mp)


def gauss_newton_model(mp: MPCParams, robot: Robot, cp: CostParams, data: OCPData, z: Array):
    """Exact gradient and a generalised Gauss–Newton curvature of ``J`` from one ``jacfwd``.

    With ``J_k = ∂x_k/∂z`` (forward mode, 2N tangents through the rollout): tracking
    ``Σ eᵀ Q e`` gives ``g = 2 Σ J_eᵀ Q e``, ``H = 2 Σ J_eᵀ Q J_e``; the collision term
    ``φ(d_k)`` gives ``g = φ' ∇d``, ``H = max(φ'', 0) ∇d ∇dᵀ`` (the ``φ' ∇²d`` term is dropped);
    the input terms are quadratic and exact. Positive semi-definite by construction.
    """
    N, nu = mp.horizon, robot.nu
    U = z.reshape(N, nu)
    states = lambda zz: predict_states(mp, robot, data.x0, zz.reshape(N, nu))  # noqa: E731
    xs, Jx = jax.jvp(states, (z,), (jnp.zeros_like(z),))[0], jax.jacfwd(states)(z)  # (N, nx), (N, nx, nu N)
    refs = data.ref[1 : N + 1]
    planar = np.asarray(robot.planar)  # the rows of x that tracking_error reads, in its order
    e = jax.vmap(tracking_error)(xs[:, planar], refs)  # (N, 6)
    q = tracking_weights(cp)
    Je = Jx[:, planar, :]  # (N, 6, nu N)
    g = 2.0 * jnp.einsum("kin,ki->n", Je, q * e)
    H = 2.0 * jnp.einsum("kin,ki,kim->nm", Je, jnp.broadcast_to(q, e.shape), Je)
    obs = predict_obstacle(data.obstacle, N, mp.dt, mp.delta)
    diff = xs[:, :2] - obs
    dist = jnp.sqrt(jnp.sum(diff**2, axis=1) + 1e-12)
    grad_d = jnp.einsum("ki,kin->kn", diff / dist[:, None], Jx[:, :2, :])  # (N, nu N)
    sig = jax.nn.sigmoid(-cp.k * (dist - cp.r_th))
    d1 = -cp.k * cp.q_c * sig * (1 - sig)
    d2 = cp.k**2 * cp.q_c * sig * (1 - sig) * (1 - 2 * sig)
    g = g + grad_d.T @ d1
    H = H + jnp.einsum("k,kn,km->nm", jnp.maximum(d2, 0.0), grad_d, grad_d)
    # input penalties (exact): r_u ‖U‖² + r_du ‖ΔU‖²
    n = z.size
    D = jnp.eye(N) - jnp.eye(N, k=-1)  # ΔU = D U − e_0 u_prev
    dU = D @ U - jnp.zeros_like(U).at[0].set(data.u_prev)
    g = g + 2 * mp.r_u * z + 2 * mp.r_du * (D.T @ dU).ravel()
    H = H + 2 * mp.r_u * jnp.eye(n) + 2 * mp.r_du * jnp.kron(D.T @ D, jnp.eye(nu))
    return g, H


def _pgd(f, z0, mp):
    import jaxopt

    solver = jaxopt.ProjectedGradient(
        fun=f, projection=jaxopt.projection.projection_box, maxiter=mp.iters, tol=mp.tol, stepsize=0.0
    )
    res = solver.run(z0, hyperparams_proj=(-jnp.ones_like(z0), jnp.ones_like(z0)))
    z = res.params
    return z, SolveInfo(cost=f(z), iters=res.state.iter_num, converged=_proj_grad_norm(z, jax.grad(f)(z)) < mp.tol)


def _lbfgsb(f, z0, mp):
    import jaxopt

    solver = jaxopt.LBFGSB(fun=f, maxiter=mp.iters, tol=mp.tol)
    res = solver.run(z0, bounds=(-jnp.ones_like(z0), jnp.ones_like(z0)))
    z = res.params
    return z, SolveInfo(cost=f(z), iters=res.state.iter_num, converged=_proj_grad_norm(z, jax.grad(f)(z)) < mp.tol)


def _adam(f, z0, mp):
    import optax

    opt = optax.adam(mp.lr)
    vg = jax.value_and_grad(f)

    def body(carry, _):
        z, s, zb, fb = carry
        fz, g = vg(z)
        better = fz < fb
        zb, fb = jnp.where(better, z, zb), jnp.where(better, fz, fb)
        upd, s = opt.update(g, s, z)
        z = optax.projections.projection_box(optax.apply_updates(z, upd), -1.0, 1.0)
        return (z, s, zb, fb), None

    (z, _, zb, fb), _ = jax.lax.scan(body, (z0, opt.init(z0), z0, jnp.inf), None, length=mp.iters)
    fz = f(z)
    zb = jnp.where(fz < fb, z, zb)
    return zb, SolveInfo(
        cost=jnp.minimum(fz, fb), iters=jnp.asarray(mp.iters), converged=_proj_grad_norm(zb, jax.grad(f)(zb)) < mp.tol
    )


_SOLVER_FNS = {"newton": _newton, "pgd": _pgd, "lbfgsb": _lbfgsb, "adam": _adam}


@partial(jax.jit, static_argnums=0)  # jitted for the same reason as _step: one trace per solver configuration
def solve(mp: MPCParams, robot: Robot, cp: CostParams, data: OCPData, U0: Array) -> tuple[Array, SolveInfo, Array]:
    """Solve one OCP from the warm start ``U0`` (N, nu).

    Returns ``(U, info, fallback)``: if the solver returns a non-finite solution or cost, or a
    cost above the warm start's, ``U`` is the clipped warm start and ``fallback`` is True.
    """
    shape = U0.shape
    f = lambda z: ocp_cost(mp, robot, cp, data, z.reshape(shape))  # noqa: E731
    z0 = jnp.clip(U0.ravel(), -1.0, 1.0)
    if mp.solver == "gauss_newton":
        model = lambda z: gauss_newton_model(mp, robot, cp, data, z)  # noqa: E731
        z, info = _projected_second_order(f, model, z0, mp, psd=True)
    else:
        z, info = _SOLVER_FNS[mp.solver](f, z0, mp)
    f0 = f(z0)
    bad = ~(jnp.all(jnp.isfinite(z)) & jnp.isfinite(info.cost)) | (info.cost > f0)
    z = jnp.where(bad, z0, jnp.clip(z, -1.0, 1.0))
    info = info._replace(cost=jnp.where(bad, f0, info.cost), converged=info.converged & ~bad)
    return z.reshape(shape), info, bad


@partial(jax.jit, static_argnames=("mp",))
def solve_batch(
    mp: MPCParams, robot: Robot, cp: CostParams, data: OCPData, U0: Array
) -> tuple[Array, SolveInfo, Array]:
    """:func:`solve` over a batch of instances (leading axis K), jitted."""
    return jax.vmap(lambda d, u: solve(mp, robot, cp, d, u))(data, U0)


def shift(U: Array) -> Array:
    """Warm start: the previous solution shifted by one step, last input repeated."""
    return jnp.concatenate([U[1:], U[-1:]], axis=0)


def warm_starts(mp: MPCParams, robot: Robot, U0: Array) -> Array:
    """The ``mp.starts`` warm starts (S, N, nu) of one step from the shifted solution ``U0``: itself,
    then (``starts=3``) ``U0 ± turn·Robot.turn`` clipped to the box, the same plan turning right and
    left, so that a local solve can find the evasion on the other side of the obstacle."""
    if mp.starts == 1:
        return U0[None]
    turn = mp.turn * jnp.asarray(robot.turn)
    return jnp.clip(jnp.stack([U0, U0 + turn, U0 - turn]), -1.0, 1.0)


def solve_multistart(
    mp: MPCParams, robot: Robot, cp: CostParams, data: OCPData, U0: Array
) -> tuple[Array, SolveInfo, Array]:
    """:func:`solve` from each of :func:`warm_starts`, the cheapest solution kept; ties go to the
    earliest start (the shifted solution). ``fallback`` is the kept solve's.

    With ``mp.encounter_dist`` set the turned starts are solved only where the shifted
    start's solution passes near the obstacle (:func:`_encounter_starts`); otherwise all
    starts are solved at every step, batched."""
    return solve_starts(mp, robot, cp, data, U0)[:3]


def solve_starts(
    mp: MPCParams, robot: Robot, cp: CostParams, data: OCPData, U0: Array
) -> tuple[Array, SolveInfo, Array, Array]:
    """:func:`solve_multistart` and whether this step solved the turned starts (a bool)."""
    if mp.starts > 1 and mp.encounter_dist is not None:
        first = solve(mp, robot, cp, data, U0)
        near = plan_clearance(mp, robot, data, first[0]) < mp.encounter_dist
        return *_encounter_starts(mp)(robot, cp, data, U0, near, first), near
    solves = jax.vmap(lambda u: solve(mp, robot, cp, data, u))(warm_starts(mp, robot, U0))
    return *_cheapest(solves), jnp.asarray(mp.starts > 1)


def _cheapest(solves: tuple[Array, SolveInfo, Array]) -> tuple[Array, SolveInfo, Array]:
    """The cheapest of stacked solves (leading axis S), the earliest among equals."""
    best = jnp.argmin(solves[1].cost)
    return jax.tree.map(lambda a: a[best], solves)


def plan_clearance(mp: MPCParams, robot: Robot, data: OCPData, U: Array) -> Array:
    """Closest distance (m) between the plan ``U``'s predicted positions and the obstacle's
    (``eq:pred``) over the horizon: the collision term ``J_c`` of ``eq:jc`` is negligible beyond
    ``r_th + 5/k`` (under 1 % of ``q_c``), so a plan passing farther has no obstacle to go round."""
    xs = predict_states(mp, robot, data.x0, U)
    obs = predict_obstacle(data.obstacle, mp.horizon, mp.dt, mp.delta)
    return jnp.min(jnp.linalg.norm(xs[:, :2] - obs, axis=1))


def _turned_starts(mp: MPCParams, robot, cp, data: OCPData, U0: Array, first):
    """The cheapest of ``first`` (the shifted start's solve) and the turned starts' solves."""
    capped = mp._replace(iters=mp.encounter_iters)
    turned = jax.vmap(lambda u: solve(capped, robot, cp, data, u))(warm_starts(mp, robot, U0)[1:])
    return _cheapest(jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, turned))


@cache
def _encounter_starts(mp: MPCParams):
    """``f(robot, cp, data, U0, near, first)``: :func:`_turned_starts` where ``near``, ``first``
    elsewhere. One environment: a ``lax.cond``, so a step with no encounter skips the extra
    solves. Under ``vmap``, where a ``cond`` would run both branches in every lane, its batching
    rule gathers the lanes that need the extra starts, solves them in rounds of
    ``ceil(encounter_share × lanes)`` lanes (as many rounds as needed, none when no lane does)
    and scatters the results back; a lane's result does not depend on the other lanes."""

    def one(robot, cp, data, U0, near, first):
        return jax.lax.cond(near, lambda: _turned_starts(mp, robot, cp, data, U0, first), lambda: first)

    f = custom_vmap(one)

    @f.def_vmap
    def batched(axis_size, in_batched, robot, cp, data, U0, near, first):
        args = (robot, cp, data, U0, near, first)
        args = jax.tree.map(
            lambda a, b: a if b else jnp.broadcast_to(a, (axis_size, *jnp.shape(a))), args, tuple(in_batched)
        )
        robot, cp, data, U0, near, first = args
        slots = max(1, int(np.ceil(mp.encounter_share * axis_size)))
        n_rounds = -(-axis_size // slots)
        order = jnp.argsort(~near, stable=True)  # lanes that need the extra starts first
        order = jnp.concatenate([order, jnp.zeros(n_rounds * slots - axis_size, order.dtype)])
        n_near = jnp.sum(near)

        def body(carry):
            i, out = carry
            lane = i * slots + jnp.arange(slots)
            idx = jax.lax.dynamic_slice_in_dim(order, i * slots, slots)
            take = lambda t: jax.tree.map(lambda a: a[idx], t)  # noqa: E731
            res = jax.vmap(partial(_turned_starts, mp))(take(robot), take(cp), take(data), take(U0), take(first))
            dest = jnp.where(lane < n_near, idx, axis_size)  # beyond the batch: dropped
            out = jax.tree.map(lambda o, r: o.at[dest].set(r, mode="drop"), out, res)
            return i + 1, out

        _, out = jax.lax.while_loop(lambda c: c[0] * slots < n_near, body, (jnp.asarray(0), first))
        return out, jax.tree.map(lambda _: True, out)

    return f


def ocp_data(obs: Observation, u_prev: Array) -> OCPData:
    return OCPData(x0=obs.x, ref=obs.ref, obstacle=obs.obstacle, u_prev=u_prev)


@cache
def mpc_policy(mp: MPCParams) -> Policy:
    """The MPC as a :class:`~gpcjax.sim.Policy`; ``params = (robot, cost)``.

    Its per-step ``info``: ``cost`` (J at the solution), ``cost_warm`` (J at the warm start),
    ``iters``, ``converged``, ``fallback``, ``extra_starts`` (the turned starts were solved),
    ``U`` (the solution, N × nu, scaled). The
    observation's preview must be ≥ the horizon.
    """
    validate(mp)

    def init(params, obs: Observation) -> MPCState:
        robot = params[0]
        return MPCState(U=jnp.zeros((mp.horizon, robot.nu)), u_prev=jnp.zeros(robot.nu))

    def apply(params, state: MPCState, obs: Observation):
        robot, cp = params
        data = ocp_data(obs, state.u_prev)
        U0 = shift(state.U)
        U, info, fallback, extra = solve_starts(mp, robot, cp, data, U0)
        cost_warm = ocp_cost(mp, robot, cp, data, jnp.clip(U0, -1.0, 1.0))
        tau = mp.tau_max * U[0]
        new = MPCState(U=U, u_prev=U[0])
        return (
            tau,
            new,
            {
                "cost": info.cost,
                "cost_warm": cost_warm,
                "iters": info.iters,
                "converged": info.converged,
                "fallback": fallback,
                "extra_starts": extra,
                "U": U,
            },
        )

    return Policy(init=init, apply=apply)


def instances_from_record(rec, mp: MPCParams, env_idx, t_idx) -> tuple[OCPData, Array]:
    """OCP instances (batched ``OCPData``, warm starts (K, N, nu)) the closed loop of ``rec`` met.

    ``rec`` is a batched MPC :class:`~gpcjax.sim.Record`; instance ``k`` is environment
    ``env_idx[k]`` at step ``t_idx[k] ≥ 1``, with the warm start the policy had there.
    """
    e, t = jnp.asarray(env_idx), jnp.asarray(t_idx)
    data = OCPData(
        x0=rec.x[e, t],
        ref=rec.obs_ref[e, t, : mp.horizon + 1],
        obstacle=rec.obstacle[e, t],
        u_prev=rec.info["U"][e, t - 1, 0],
    )
    return data, jax.vmap(shift)(rec.info["U"][e, t - 1])


# --------------------------------------------------------------------------- SLSQP reference

SLSQP_FTOL = 1e-12  # the tight tolerance of the SLSQP reference (scipy's own default is 1e-6)


def solve_slsqp(
    mp: MPCParams,
    robot: Robot,
    cp: CostParams,
    data: OCPData,
    U0: Array,
    ftol: float = SLSQP_FTOL,
    maxiter: int = 500,
) -> tuple[np.ndarray, float, dict]:
    """The paper's solver: scipy SLSQP with exact JAX gradients, from the same warm start.

    ``ftol`` is SLSQP's objective tolerance (scipy's default 1e-6; :data:`SLSQP_FTOL`, the
    reference's, is tight). Returns ``(U (N, nu), cost, scipy result as dict)``.
    """
    from scipy.optimize import minimize

    shape = np.shape(U0)
    f, g = _slsqp_fns(mp)
    res = minimize(
        lambda z: float(f(robot, cp, data, z)),
        np.clip(np.asarray(U0, float).ravel(), -1, 1),
        jac=lambda z: np.asarray(g(robot, cp, data, z)),
        bounds=[(-1.0, 1.0)] * int(np.prod(shape)),
        method="SLSQP",
        options={"ftol": ftol, "maxiter": maxiter},
    )
    return res.x.reshape(shape), float(res.fun), {"nit": int(res.nit), "success": bool(res.success)}


@cache
def _slsqp_fns(mp: MPCParams):
    def f(robot, cp, data, z):
        return ocp_cost(mp, robot, cp, data, z.reshape(mp.horizon, robot.nu))

    return jax.jit(f), jax.jit(jax.grad(f, argnums=3))


def slsqp_decide(
    mp: MPCParams,
    robot: Robot,
    cp: CostParams,
    state: MPCState,
    obs: Observation,
    ftol: float = SLSQP_FTOL,
) -> tuple[np.ndarray, MPCState, dict]:
    """One decision of the paper's MPC (SLSQP, warm-started from the shifted last solution),
    stepped from Python as a per-environment controller: ``(u (nu,), new state, scipy info)``.
    Same OCP and state as :func:`mpc_policy`, for timing against it."""
    U, cost, res = solve_slsqp(mp, robot, cp, ocp_data(obs, state.u_prev), shift(state.U), ftol=ftol)
    U = jnp.asarray(U)
    return mp.tau_max * np.asarray(U[0]), MPCState(U=U, u_prev=U[0]), {"cost": cost, **res}
