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

``encounter`` (optional) adds what the MPC sees of the coming encounter through ``eq:pred``: at
each preview offset ``k`` (time ``τ = k dt``) the obstacle predicted at constant velocity,
``p̂_o = p_o + τ v_o``, relative to the reference point ``p_r,k`` and relative to the robot
coasting at its current velocity, ``p + τ ṗ`` (both in the frame, 4 per offset), each weighted
by the proximity weight of its own length. The current obstacle features only say where the
obstacle *is*; these say whether it will stand on the path within the preview, and on which
side, which is what the MPC's evasive decision depends on about one horizon before the meeting.

``cpa`` (optional) adds the closest point of approach over the preview's time span ``T``, twice:
between the obstacle and the robot coasting at its current velocity, and between the obstacle and
the current reference point moving at the reference velocity. With ``r`` and ``u`` the obstacle's
position and velocity relative to the one or the other, ``t* = clip(−r·u / |u|², 0, T)`` and
the gap then ``r + t* u``; the features are ``(t*/T, gap in the frame)``, 3 per pair, weighted by
the proximity weight of the gap. They condense the evasive decision into when, how close and
on which side (the sign of the lateral gap) the meeting will be.

``barrier`` (optional) adds the obstacle as the safety filter (:mod:`gpcjax.barrier`) sees it,
from the look-ahead point ``l`` (``barrier_offset``, the filter's; 0.1 m) ahead of the axle: its
proximity weight and the weighted radial and transverse rates of the relative motion (3; the
barrier's ``h`` and ``ḣ`` are functions of them). They include the yaw rate's sideways motion of
that point, which no other feature has.

The arithmetic lives in :mod:`gpcjax.featuremath`, shared with the numpy runtime.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from gpcjax import featuremath
from gpcjax.constants import BARRIER_OFFSET, DT

Array = jax.Array

FRAMES = ("body", "world")


class FeatureSpec(NamedTuple):
    """Which features: ``preview`` offsets (steps ahead, 0 = now) of the reference, the frame,
    the optional obstacle proximity weighting (``None``: raw obstacle features), the optional
    ``encounter`` features, the control period ``dt`` (s) that turns offsets into times, the
    optional closest-approach features ``cpa``, the optional ``barrier`` features seen from the point
    ``barrier_offset`` ahead (the filter's ``gpc.barrier_offset``, set by the config), and the robot's
    state layout: its ``planar`` rows ``(x, y, θ, ẋ, ẏ, θ̇)``, size ``nx`` and whether it moves sideways
    (``lateral``: the body frame adds the sideways velocity) (set from the robot by
    :func:`for_robot`; the defaults are the DDMR's). The defaults are the pipeline's (d = 45); the
    paper's inputs are state and reference alone (``encounter=False, cpa=False, barrier=False``,
    d = 24). The field order, but for ``nx``, is :func:`gpcjax.featuremath.features`'s argument order."""

    preview: tuple[int, ...] = (0, 5, 10)
    frame: str = "body"
    obstacle_scale: float | None = 1.0
    encounter: bool = True
    dt: float = DT
    cpa: bool = True
    barrier: bool = True
    barrier_offset: float = BARRIER_OFFSET
    lateral: bool = False
    planar: tuple[int, ...] = (0, 1, 2, 5, 6, 7)
    nx: int = 10

    @property
    def max_preview(self) -> int:
        return max(self.preview)

    @property
    def dim(self) -> int:
        per_ref = 6 + (4 if self.encounter else 0)
        extra = (6 if self.cpa else 0) + (3 if self.barrier else 0)
        robot = (3 if self.lateral else 2) if self.frame == "body" else 7
        return robot + per_ref * len(self.preview) + 4 + extra

    @classmethod
    def from_dict(cls, d: dict) -> FeatureSpec:
        """From :meth:`_asdict` output read back from JSON (lists → tuples; a spec saved before
        the encounter features existed had none)."""
        d = dict(d)
        d.setdefault("encounter", False)
        d.setdefault("cpa", False)
        d.setdefault("barrier", False)
        d["preview"] = tuple(int(k) for k in d["preview"])
        if "planar" in d:
            d["planar"] = tuple(int(k) for k in d["planar"])
        return cls(**d)


def for_robot(spec: FeatureSpec, robot) -> FeatureSpec:
    """``spec`` reading the state layout of ``robot`` (a :class:`gpcjax.robot.Robot`)."""
    return spec._replace(planar=tuple(robot.planar), nx=robot.nx, lateral=robot.lateral)


def validate(spec: FeatureSpec) -> None:
    if spec.frame not in FRAMES:
        raise ValueError(f"features.frame: must be one of {list(FRAMES)}, got {spec.frame!r}")
    if not spec.preview or min(spec.preview) < 0:
        raise ValueError(f"features.preview: non-empty offsets >= 0 needed, got {list(spec.preview)}")
    if not spec.dt > 0:
        raise ValueError(f"features.dt: must be > 0, got {spec.dt}")
    if spec.obstacle_scale is not None and not spec.obstacle_scale > 0:
        raise ValueError(f"features.obstacle_scale: must be > 0 or null, got {spec.obstacle_scale}")


def features(spec: FeatureSpec, x: Array, ref_rows: Array, obstacle: Array) -> Array:
    """Feature vector (spec.dim,) from state ``x`` (spec.nx,), reference rows ``ref_rows`` (P+1, 8)
    starting at the current step (P ≥ ``spec.max_preview``) and obstacle ``(x, y, vx, vy)``."""
    return featuremath.features(jnp, *spec[:-1], x, ref_rows, obstacle)  # all fields but nx (a shape)


def batch(spec: FeatureSpec, x: Array, ref_rows: Array, obstacle: Array) -> Array:
    """:func:`features` over any leading axes, flattened: ``x`` (..., nx), ``ref_rows``
    (..., P+1, 8), ``obstacle`` (..., 4) → (n, spec.dim)."""
    validate(spec)
    if x.shape[-1] != spec.nx:
        raise ValueError(
            f"features: states of size {x.shape[-1]}, the spec's robot has nx={spec.nx} (features.for_robot)"
        )
    return _batch(spec, x.reshape(-1, spec.nx), ref_rows.reshape(-1, *ref_rows.shape[-2:]), obstacle.reshape(-1, 4))


@partial(jax.jit, static_argnums=0)
def _batch(spec: FeatureSpec, x: Array, ref_rows: Array, obstacle: Array) -> Array:
    return jax.vmap(lambda a, b, c: features(spec, a, b, c))(x, ref_rows, obstacle)
