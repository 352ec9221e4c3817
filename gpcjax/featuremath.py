"""The GP's input features as array arithmetic, written once for numpy and ``jax.numpy``.

:mod:`gpcjax.features` (JAX: data set, GPC, training) and :mod:`gpcjax.runtime` (numpy only, a
robot computer) both evaluate :func:`features` with their array module ``xp``, so the two can
never drift apart. This module imports nothing but the standard library and :mod:`gpcjax.prediction`; see
:mod:`gpcjax.features` for what the features are.
"""

from __future__ import annotations

from typing import Any

from gpcjax.prediction import obstacle_at


def features(
    xp: Any,
    preview: tuple[int, ...],
    frame: str,
    obstacle_scale: float | None,
    encounter: bool,
    dt: float,
    cpa: bool,
    barrier: bool,
    barrier_offset: float,
    lateral: bool,
    planar: tuple[int, ...],
    x: Any,
    ref_rows: Any,
    obstacle: Any,
) -> Any:
    """Feature vector from state ``x`` (nx,), reference rows ``ref_rows`` (P+1, 8) starting at the
    current step and obstacle ``(x, y, vx, vy)``; ``xp`` is ``numpy`` or ``jax.numpy``. ``planar``: the rows
    of ``x`` holding ``(x, y, θ, ẋ, ẏ, θ̇)`` (``gpcjax.robot.Robot.planar``, the position first); ``lateral``: the
    body frame's robot block carries the sideways velocity too (a robot that moves sideways, ``Robot.lateral``).

    Written as elementwise arithmetic on slices (the preview rows stacked from static slices, not
    gathered; sums of two components written out, not reduced): XLA then fuses the vector into
    fewer kernels (default spec: 6 instead of 8, 0.8 instead of 1.8 µs above the call floor on this
    2-core CPU, old and new side by side in one process). Same values to rounding (≤ 2 ulp measured)."""
    rows = xp.stack([ref_rows[k] for k in preview])
    th, om = x[planar[2]], x[planar[5]]
    p, pd = x[:2], _pair(xp, x, planar[3], planar[4])
    po, vo = obstacle[:2], obstacle[2:4]
    c, s = xp.cos(th), xp.sin(th)
    w = 1.0
    if obstacle_scale is not None:
        w = xp.exp(-_sq(po - p) / obstacle_scale**2)
    if frame == "world":
        robot = xp.stack([x[0], x[1], c, s, pd[0], pd[1], om])
        refs = xp.column_stack([rows[:, :2], xp.cos(rows[:, 2]), xp.sin(rows[:, 2]), rows[:, 3:5]])
        obs = w * obstacle

        def body(v):  # the world frame is the frame
            return v

    else:

        def body(v):  # world -> body: R(θ)ᵀ v on the last axis (elementwise: no 2 × 2 matmul to dispatch)
            return xp.stack([c * v[..., 0] + s * v[..., 1], c * v[..., 1] - s * v[..., 0]], axis=-1)

        fwd = c * pd[0] + s * pd[1]
        robot = xp.stack([fwd, c * pd[1] - s * pd[0], om]) if lateral else xp.stack([fwd, om])
        dth = rows[:, 2] - th
        refs = xp.column_stack([body(rows[:, :2] - p), xp.cos(dth), xp.sin(dth), body(rows[:, 3:5])])
        obs = w * body(xp.stack([po - p, vo])).ravel()
    parts = [robot, refs.ravel(), obs]
    if encounter:
        tau = dt * xp.asarray(preview, dtype=x.dtype)[:, None]  # (P, 1) preview times
        po_k = obstacle_at(obstacle, tau)  # the obstacle at constant velocity (eq:pred), (P, 2)
        for rel in (po_k - rows[:, :2], po_k - (p + tau * pd)):  # vs the reference, vs the robot coasting
            rel = body(rel)
            if obstacle_scale is not None:
                rel = rel * xp.exp(-_sq(rel)[:, None] / obstacle_scale**2)
            parts.append(rel.ravel())
    if cpa:
        span = dt * max(max(preview), 1)  # the preview's time span
        for q, v in ((p, pd), (ref_rows[0, :2], ref_rows[0, 3:5])):  # the robot coasting; the reference point now
            r, u = po - q, vo - v  # the obstacle relative to it, position and velocity
            t = xp.clip(-(r[0] * u[0] + r[1] * u[1]) / (_sq(u) + 1e-12), 0.0, span)  # time of closest approach
            gap = r + t * u  # the obstacle relative to it then
            wc = 1.0 if obstacle_scale is None else xp.exp(-_sq(gap) / obstacle_scale**2)
            parts.append(wc * xp.concatenate([xp.stack([t / span]), body(gap)]))
    if barrier:
        scale = 1.0 if obstacle_scale is None else obstacle_scale
        parts.append(_barrier_block(xp, p, pd, om, c, s, obstacle, scale, barrier_offset))
    return xp.concatenate(parts)


def _barrier_block(xp: Any, p: Any, pd: Any, om: Any, c: Any, s: Any, obstacle: Any, scale: float, l: float) -> Any:
    """The obstacle seen from the safety filter's look-ahead point ``p_l = p + l e`` (``l`` =
    ``barrier_offset``, the filter's ``gpc.barrier_offset``), in polar form: the proximity weight ``w =
    exp(−ρ²/s²)`` of its distance ``ρ = |r|``, ``r = p_o − p_l``, and the weighted rates ``w ρ̇``
    (radial, ``r·u / ρ``; negative while they close in) and ``w ρ φ̇`` (transverse, ``r × u / ρ``:
    its sign says on which side the obstacle passes), with ``u = v_o − ṗ_l`` and ``ṗ_l = ṗ + l ω n``
    (the yaw rate moves the point sideways). ``h = ρ² − R²`` and ``ḣ = 2 r·u`` of the barrier are
    functions of these three. ``p, pd, om``: position, velocity and yaw rate; ``c, s``: the heading's cosine and
    sine (computed once by the caller)."""
    r0 = obstacle[0] - (p[0] + l * c)
    r1 = obstacle[1] - (p[1] + l * s)
    u0 = obstacle[2] - (pd[0] - l * om * s)
    u1 = obstacle[3] - (pd[1] + l * om * c)
    rho = xp.sqrt(r0**2 + r1**2 + 1e-12)
    w = xp.exp(-(rho**2) / scale**2)
    return xp.stack([w, w * (r0 * u0 + r1 * u1) / rho, w * (r0 * u1 - r1 * u0) / rho])


def _pair(xp: Any, x: Any, i: int, j: int) -> Any:
    """``(x[i], x[j])`` as a slice where the rows are adjacent (one fused read), else stacked."""
    return x[i : i + 2] if j == i + 1 else xp.stack([x[i], x[j]])


def _sq(v: Any) -> Any:
    """Squared length of 2-vectors on the last axis, ``v[..., 0]² + v[..., 1]²``."""
    return v[..., 0] ** 2 + v[..., 1] ** 2
