"""Reference trajectories and environments.

The paper's four base curves (``eq:c1``–``eq:c4``), each written as a parametric curve of a
phase ``u``:

* lemniscate of Gerono ``x⁴ − x² + y² = 0``: ``(cos u, sin u cos u)``;
* ellipse ``x²/a + y²/b = 1``: ``(√a cos u, √b sin u)``;
* sine ``y = sin x``: ``(u, sin u)``;
* cycloid ``x = r cos⁻¹(1 − y/r) − √(y(2r − y))``: ``r (u − sin u, 1 − cos u)``, one arch.

Ten trajectories (:data:`TRAJECTORIES`) are documented variants of these (scale, rotation,
centre, phase range). Each is time-parameterised with ``u`` linear in time over a common
``duration``, giving the reference pose ``(x_r, y_r, θ_r)`` (θ_r along the tangent, unwrapped),
its velocity and acceleration. An environment is an ordered pair (robot follows trajectory i,
obstacle follows trajectory j ≠ i): 10 · 9 = 90 environments. The obstacle's path is translated
so that it stands on the robot's reference at a meeting time ``t*`` inside the run, so that it
really gets in the way.

Environments are one batched pytree (:class:`Envs`, leading axis = environment).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gpcjax import robot as robots
from gpcjax.constants import DT

Array = jax.Array

# Columns of the reference array.
REF_COLS = ("x", "y", "theta", "vx", "vy", "omega", "ax", "ay")
# Columns of the obstacle array.
OBS_COLS = ("x", "y", "vx", "vy")


@dataclass(frozen=True)
class Trajectory:
    """One reference trajectory: a base curve and its parameter variant.

    The unit curve ``c(u)`` of ``kind`` is scaled by ``(sx, sy)``, rotated by ``rot`` (rad) and
    moved to ``centre``; ``u`` runs linearly from ``u0`` to ``u1`` over the run.
    """

    name: str
    kind: str
    sx: float
    sy: float
    rot: float
    centre: tuple[float, float]
    u0: float
    u1: float


CURVES = ("lemniscate", "ellipse", "sine", "cycloid")

TRAJECTORIES: tuple[Trajectory, ...] = (
    # lemniscate of Gerono, eq:c1 (scaled copies of x⁴ − x² + y² = 0)
    Trajectory("lemniscate_1", "lemniscate", 2.5, 2.5, 0.0, (0.0, 0.0), np.pi / 2, np.pi / 2 + 2 * np.pi),
    Trajectory("lemniscate_2", "lemniscate", 2.5, 3.0, np.pi / 2, (0.0, 0.0), np.pi / 2, np.pi / 2 + 2 * np.pi),
    # ellipse, eq:c2 with (a, b) = (6.25, 2.25), (4, 4), (2.25, 6.25) rotated 45°
    Trajectory("ellipse_1", "ellipse", 2.5, 1.5, 0.0, (0.0, 0.0), 0.0, 2 * np.pi),
    Trajectory("ellipse_2", "ellipse", 2.0, 2.0, 0.0, (0.0, 0.0), np.pi, 3 * np.pi),
    Trajectory("ellipse_3", "ellipse", 1.5, 2.5, np.pi / 4, (0.0, 0.0), -np.pi / 2, 1.5 * np.pi),
    # sine, eq:c3: y = sin x scaled
    Trajectory("sine_1", "sine", 0.5, 1.0, 0.0, (0.0, 0.0), -2 * np.pi, 2 * np.pi),
    Trajectory("sine_2", "sine", 0.6, 1.5, np.pi / 2, (0.0, 0.0), -1.5 * np.pi, 1.5 * np.pi),
    Trajectory("sine_3", "sine", 0.45, 0.6, -np.pi / 6, (0.0, 0.0), -2 * np.pi, 2 * np.pi),
    # cycloid, eq:c4: one arch (cusp to cusp, ends trimmed), r = 1 and r = 0.8 upside down
    Trajectory("cycloid_1", "cycloid", 1.0, 1.0, 0.0, (-np.pi, -1.0), 0.15, 2 * np.pi - 0.15),
    Trajectory("cycloid_2", "cycloid", 0.8, 0.8, np.pi, (0.8 * np.pi, 0.8), 0.15, 2 * np.pi - 0.15),
)
TRAJECTORY_NAMES = tuple(t.name for t in TRAJECTORIES)


def unit_curve(kind: str, u: Array) -> Array:
    """Point (2,) of the unit base curve ``kind`` at phase ``u`` (``eq:c1``–``eq:c4``)."""
    if kind == "lemniscate":
        return jnp.stack([jnp.cos(u), jnp.sin(u) * jnp.cos(u)])
    if kind == "ellipse":
        return jnp.stack([jnp.cos(u), jnp.sin(u)])
    if kind == "sine":
        return jnp.stack([u, jnp.sin(u)])
    if kind == "cycloid":
        return jnp.stack([u - jnp.sin(u), 1.0 - jnp.cos(u)])
    raise ValueError(f"unknown curve kind {kind!r}; allowed: {', '.join(CURVES)}")


def trajectory_point(tr: Trajectory, t: Array, duration: float) -> Array:
    """Position (2,) of trajectory ``tr`` at time ``t`` (phase linear in time)."""
    u = tr.u0 + (tr.u1 - tr.u0) * t / duration
    p = unit_curve(tr.kind, u) * jnp.array([tr.sx, tr.sy])
    c, s = jnp.cos(tr.rot), jnp.sin(tr.rot)
    return jnp.array([[c, -s], [s, c]]) @ p + jnp.array(tr.centre)


def _pos_vel_acc(tr: Trajectory, ts: Array, duration: float) -> tuple[Array, Array, Array]:
    """Position, velocity, acceleration (T, 2) each, by forward-mode differentiation in time."""
    f = lambda t: trajectory_point(tr, t, duration)  # noqa: E731
    vel = lambda t: jax.jvp(f, (t,), (jnp.ones_like(t),))[1]  # noqa: E731
    acc = lambda t: jax.jvp(vel, (t,), (jnp.ones_like(t),))[1]  # noqa: E731
    return jax.vmap(f)(ts), jax.vmap(vel)(ts), jax.vmap(acc)(ts)


def reference(tr: Trajectory, dt: float, n_steps: int, pad: int, duration: float) -> Array:
    """Reference rows (n_steps + 1 + pad, 8): ``x, y, θ, ẋ, ẏ, θ̇, ẍ, ÿ`` at ``t = k dt``.

    θ is the tangent direction, unwrapped along time; θ̇ the curvature rate. Past the end of the
    run (the preview padding) the reference holds its final pose at rest.
    """
    ts = jnp.arange(n_steps + 1) * dt
    pos, vel, acc = _pos_vel_acc(tr, ts, duration)
    theta = jnp.unwrap(jnp.arctan2(vel[:, 1], vel[:, 0]))
    speed2 = jnp.sum(vel**2, axis=1)
    omega = (vel[:, 0] * acc[:, 1] - vel[:, 1] * acc[:, 0]) / speed2
    rows = jnp.column_stack([pos, theta, vel, omega, acc])
    hold = jnp.concatenate([rows[-1, :3], jnp.zeros(5)])
    return jnp.concatenate([rows, jnp.tile(hold, (pad, 1))], axis=0)


@dataclass(frozen=True)
class ScenarioParams:
    """How environments are built (plain values; ``conf/scenario/*.yaml`` mirrors it).

    Attributes:
        dt: control period (s).
        duration: time for one full pass of every reference (s); ``n_steps = duration / dt``.
        pad: preview rows after the end of the run (≥ the longest MPC horizon / GP preview).
        meet_window: the obstacle meets the reference at ``t*`` in this fraction of the run.
        collision_radius: robot–obstacle centre distance counted as a collision (m).
        clear_start: the obstacle keeps ``2·collision_radius + 0.5`` m off the reference
            during the first ``clear_start`` seconds.
        trajectories: names of the trajectories used (default: all ten).
        run_steps: simulate only the first ``run_steps`` steps of each pass (the references keep
            their speed; for quick runs). ``None``: the full pass.
    """

    dt: float = DT
    duration: float = 40.0
    pad: int = 40
    meet_window: tuple[float, float] = (0.25, 0.75)
    collision_radius: float = 0.3
    clear_start: float = 3.0
    trajectories: tuple[str, ...] = TRAJECTORY_NAMES
    trajectory_overrides: tuple[Trajectory, ...] = field(default=(), repr=False)

    run_steps: int | None = None

    @property
    def n_steps(self) -> int:
        """Control steps simulated: ``run_steps`` if set, else one full pass ``duration / dt``."""
        return self.run_steps if self.run_steps is not None else int(round(self.duration / self.dt))


class Envs(NamedTuple):
    """A batch of environments (leading axis = environment, E).

    Attributes:
        ref: (E, L, 8) reference rows, see :data:`REF_COLS`; ``L = n_steps + 1 + pad``.
        obstacle: (E, L, 4) obstacle position and velocity, see :data:`OBS_COLS`.
        x0: (E, nx) initial robot state, on the reference, moving with it.
        robot_traj: (E,) index of the robot's trajectory.
        obstacle_traj: (E,) index of the obstacle's trajectory.
        env_id: (E,) environment index in the full 90-environment list.
        t_meet: (E,) time at which the obstacle stands on the reference (s).
    """

    ref: Array
    obstacle: Array
    x0: Array
    robot_traj: Array
    obstacle_traj: Array
    env_id: Array
    t_meet: Array

    @property
    def n_envs(self) -> int:
        return int(self.x0.shape[0])


def _trajectories(sp: ScenarioParams) -> tuple[Trajectory, ...]:
    table = {t.name: t for t in TRAJECTORIES}
    table.update({t.name: t for t in sp.trajectory_overrides})
    unknown = [n for n in sp.trajectories if n not in table]
    if unknown:
        raise ValueError(f"scenario.trajectories: unknown {unknown}; allowed: {list(table)}")
    return tuple(table[n] for n in sp.trajectories)


def env_pairs(n_traj: int) -> list[tuple[int, int]]:
    """All ordered pairs (robot i, obstacle j), i ≠ j, in a fixed order."""
    return [(i, j) for i in range(n_traj) for j in range(n_traj) if i != j]


def env_names(sp: ScenarioParams = ScenarioParams()) -> list[str]:
    """``"robot|obstacle"`` names of all environments, in index order."""
    names = sp.trajectories
    return [f"{names[i]}|{names[j]}" for i, j in env_pairs(len(names))]


def _meet_fraction(k: int, window: tuple[float, float]) -> float:
    """Deterministic, well-spread meeting fractions (golden-ratio sequence)."""
    g = (k * 0.6180339887498949) % 1.0
    return window[0] + (window[1] - window[0]) * g


def make_envs(sp: ScenarioParams = ScenarioParams(), robot: robots.Robot | None = None) -> Envs:
    """Build every environment of ``sp`` as one :class:`Envs` batch (deterministic); the robot
    (default: the DDMR) starts on its reference, moving with it (``Robot.start``)."""
    robot = robots.ddmr() if robot is None else robot
    trajs = _trajectories(sp)
    n, pad, dt, T = sp.n_steps, sp.pad, sp.dt, sp.duration
    refs = [reference(tr, dt, n, pad, T) for tr in trajs]
    ts = jnp.arange(n + 1 + pad) * dt
    # obstacles move along their curve during the run and stand still in the padding
    obs_pv = []
    for tr in trajs:
        pos, vel, _ = _pos_vel_acc(tr, jnp.minimum(ts, n * dt), T)
        obs_pv.append((pos, jnp.where((ts > n * dt)[:, None], 0.0, vel)))
    out: dict[str, list] = {k: [] for k in Envs._fields}
    for k, (i, j) in enumerate(env_pairs(len(trajs))):
        # obstacle follows trajectory j, translated to stand on the reference at t*; t* is
        # the first of a deterministic sequence that keeps the obstacle clear of the robot's
        # first seconds (a collision at t = 0 could not be avoided by any controller)
        pos, vel = obs_pv[j]
        for attempt in range(50):
            k_meet = int(round(_meet_fraction(k + 97 * attempt, sp.meet_window) * n))
            shift = refs[i][k_meet, :2] - pos[k_meet]
            n_clear = min(k_meet, int(round(sp.clear_start / dt)) + 1)
            gap = jnp.linalg.norm(pos[:n_clear] + shift - refs[i][:n_clear, :2], axis=1)
            if float(gap.min()) > 2 * sp.collision_radius + 0.5:
                break
        t_meet = k_meet * dt
        out["obstacle"].append(jnp.column_stack([pos + shift, vel]))
        out["x0"].append(robot.start(refs[i][0]))
        out["ref"].append(refs[i])
        out["robot_traj"].append(i)
        out["obstacle_traj"].append(j)
        out["env_id"].append(k)
        out["t_meet"].append(t_meet)
    return Envs(**{k: jnp.asarray(np.stack([np.asarray(a) for a in v])) for k, v in out.items()})


def time_shift(envs: Envs, start: Array, dt: float, robot: robots.Robot | None = None) -> Envs:
    """The same environments started ``start`` (E,) steps later, the robot on its reference.

    Rows before ``start`` are dropped and the arrays padded at the end by repeating their last
    row, so shapes stay the same; ``t_meet`` moves accordingly. Used to start closed loops just
    before an obstacle encounter, or in the second half of a run.
    """
    robot = robots.ddmr() if robot is None else robot
    L = envs.ref.shape[1]
    start = jnp.asarray(start)
    idx = jnp.minimum(start[:, None] + jnp.arange(L)[None], L - 1)
    ref = jnp.take_along_axis(envs.ref, idx[..., None], axis=1)
    obstacle = jnp.take_along_axis(envs.obstacle, idx[..., None], axis=1)
    x0 = jax.vmap(robot.start)(ref[:, 0])
    return envs._replace(ref=ref, obstacle=obstacle, x0=x0, t_meet=envs.t_meet - start * dt)


def check_finite(envs: Envs) -> None:
    """Raise ``ValueError`` naming the first environment and field with NaN or inf."""
    for name in ("ref", "obstacle", "x0"):
        a = np.asarray(getattr(envs, name))
        bad = ~np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1)
        if bad.any():
            row = int(np.nonzero(bad)[0][0])
            raise ValueError(f"environment {int(envs.env_id[row])} (batch row {row}): {name} contains NaN or inf")


def select(envs: Envs, which: int | str | Sequence[int | str], sp: ScenarioParams = ScenarioParams()) -> Envs:
    """Sub-batch of ``envs`` by environment index or ``"robot|obstacle"`` name (or a list of them).

    Indices refer to the full list built from ``sp``; an unknown name or an index out of range
    raises ``ValueError`` naming it.
    """
    items = [which] if isinstance(which, (int, str, np.integer)) else list(which)
    names = env_names(sp)
    ids = np.asarray(envs.env_id)
    rows = []
    for w in items:
        if isinstance(w, str):
            if w not in names:
                raise ValueError(f"environment {w!r} unknown; names are 'robot|obstacle' from {list(sp.trajectories)}")
            w = names.index(w)
        w = int(w)
        if not 0 <= w < len(names):
            raise ValueError(f"environment index {w} out of range [0, {len(names) - 1}]")
        hit = np.nonzero(ids == w)[0]
        if hit.size == 0:
            raise ValueError(f"environment {w} is not in this batch")
        rows.append(int(hit[0]))
    return take(envs, rows)


def take(envs: Envs, rows) -> Envs:
    """The batch rows ``rows`` (positions in this batch, not environment ids) of ``envs``."""
    idx = jnp.asarray(rows)
    return jax.tree.map(lambda a: a[idx], envs)


def modified(sp: ScenarioParams, seed: int, scale: float = 0.05) -> ScenarioParams:
    """A "slightly modified" copy of ``sp`` (the paper's second experiment, Fig. s2).

    Every trajectory's scales are multiplied by ``1 + scale·N(0, 1)``, its rotation moved by
    ``scale·N(0, 1)`` rad and its centre by ``scale·N(0, 1)`` m; seeded, so deterministic.
    """
    rng = np.random.default_rng(seed)
    trajs = []
    for tr in _trajectories(sp):
        e = rng.standard_normal(5) * scale
        trajs.append(
            replace(
                tr,
                sx=tr.sx * (1 + e[0]),
                sy=tr.sy * (1 + e[1]),
                rot=tr.rot + e[2],
                centre=(tr.centre[0] + e[3], tr.centre[1] + e[4]),
            )
        )
    return replace(sp, trajectory_overrides=tuple(trajs))


def obstacle_interaction(envs: Envs, sp: ScenarioParams = ScenarioParams()) -> Array:
    """Per environment (E,): the minimum reference–obstacle distance over the run (m)."""
    n = sp.n_steps + 1
    d = jnp.linalg.norm(envs.ref[:, :n, :2] - envs.obstacle[:, :n, :2], axis=-1)
    return d.min(axis=1)


def max_reference_speed(sp: ScenarioParams = ScenarioParams()) -> dict[str, float]:
    """Largest reference speed (m/s) of each trajectory over the run."""
    out = {}
    for tr in _trajectories(sp):
        r = reference(tr, sp.dt, sp.n_steps, 0, sp.duration)
        out[tr.name] = float(jnp.max(jnp.hypot(r[:, 3], r[:, 4])))
    return out
