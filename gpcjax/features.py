"""GP input features from one observation: robot state x_t, reference x_{r,t} (with a preview of
future points) and obstacle state e_t (paper ``sec:gpc``). The data set and the GP policy call
the same :func:`features`, so training and control see identical inputs.

Two frames:

* ``"world"`` (the paper's raw frame): robot ``(x, y, cos θ, sin θ, ẋ, ẏ, θ̇)``; each preview
  reference row ``(x_r, y_r, cos θ_r, sin θ_r, ẋ_r, ẏ_r)``; obstacle ``(x_o, y_o, v_ox, v_oy)``.
  Heading enters as cos/sin so that unwrapped angles do not break the kernel's distances.
* ``"body"`` (default): everything relative to the robot's pose, rotated into its frame:
  robot ``(v, ω)``; per preview row the reference position ``Rᵀ(p_r − p)``, heading error
  ``(cos Δθ, sin Δθ)`` and velocity ``Rᵀ ṗ_r``; obstacle ``Rᵀ(p_o − p)`` and ``Rᵀ v_o``. It is
  invariant to where and in which direction a manoeuvre happens.

``obstacle_scale`` (metres, optional) multiplies the obstacle features by the proximity weight
``w(d) = exp(−(d / obstacle_scale)²)`` of the robot–obstacle distance ``d``. A far obstacle then
maps to ~0 whatever its position, so the tracking samples of all environments share one region
of feature space instead of being spread over every obstacle position the kernel would have to
bridge; near it the features keep their full spread, where the MPC's evasive torques live.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

Array = jax.Array

FRAMES = ("body", "world")


class FeatureSpec(NamedTuple):
    """Which features: ``preview`` offsets (steps ahead, 0 = now) of the reference, the frame, and
    the optional obstacle proximity weighting (``None``: raw obstacle features)."""

    preview: tuple[int, ...] = (0, 5, 10)
    frame: str = "body"
    obstacle_scale: float | None = 1.0

    @property
    def max_preview(self) -> int:
        return max(self.preview)

    @property
    def dim(self) -> int:
        per_ref = 6
        return (2 if self.frame == "body" else 7) + per_ref * len(self.preview) + 4


def validate(spec: FeatureSpec) -> None:
    if spec.frame not in FRAMES:
        raise ValueError(f"features.frame: must be one of {list(FRAMES)}, got {spec.frame!r}")
    if not spec.preview or min(spec.preview) < 0:
        raise ValueError(f"features.preview: non-empty offsets >= 0 needed, got {list(spec.preview)}")
    if spec.obstacle_scale is not None and not spec.obstacle_scale > 0:
        raise ValueError(f"features.obstacle_scale: must be > 0 or null, got {spec.obstacle_scale}")


def features(spec: FeatureSpec, x: Array, ref_rows: Array, obstacle: Array) -> Array:
    """Feature vector (spec.dim,) from state ``x`` (10,), reference rows ``ref_rows`` (P+1, 8)
    starting at the current step (P ≥ ``spec.max_preview``) and obstacle ``(x, y, vx, vy)``."""
    rows = ref_rows[jnp.array(spec.preview)]
    th = x[2]
    w = 1.0
    if spec.obstacle_scale is not None:
        w = jnp.exp(-jnp.sum((obstacle[:2] - x[:2]) ** 2) / spec.obstacle_scale**2)
    if spec.frame == "world":
        robot = jnp.array([x[0], x[1], jnp.cos(th), jnp.sin(th), x[5], x[6], x[7]])
        refs = jnp.column_stack([rows[:, :2], jnp.cos(rows[:, 2]), jnp.sin(rows[:, 2]), rows[:, 3:5]])
        return jnp.concatenate([robot, refs.ravel(), w * obstacle])
    c, s = jnp.cos(th), jnp.sin(th)
    Rt = jnp.array([[c, s], [-s, c]])  # world -> body
    v = c * x[5] + s * x[6]
    robot = jnp.array([v, x[7]])
    dth = rows[:, 2] - th
    refs = jnp.column_stack([(rows[:, :2] - x[:2]) @ Rt.T, jnp.cos(dth), jnp.sin(dth), rows[:, 3:5] @ Rt.T])
    obs = w * jnp.concatenate([Rt @ (obstacle[:2] - x[:2]), Rt @ obstacle[2:4]])
    return jnp.concatenate([robot, refs.ravel(), obs])


def batch(spec: FeatureSpec, x: Array, ref_rows: Array, obstacle: Array) -> Array:
    """:func:`features` over any leading axes, flattened: ``x`` (..., 10), ``ref_rows``
    (..., P+1, 8), ``obstacle`` (..., 4) → (n, spec.dim)."""
    validate(spec)
    return _batch(spec, x.reshape(-1, 10), ref_rows.reshape(-1, *ref_rows.shape[-2:]), obstacle.reshape(-1, 4))


@partial(jax.jit, static_argnums=0)
def _batch(spec: FeatureSpec, x: Array, ref_rows: Array, obstacle: Array) -> Array:
    return jax.vmap(lambda a, b, c: features(spec, a, b, c))(x, ref_rows, obstacle)
