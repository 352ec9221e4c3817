"""The robot protocol: what the simulator, the MPC, the data set, the features and the GPC know of a robot.

A :class:`Robot` is a pytree whose parameters (``params``, e.g. :class:`gpcjax.dynamics.DDMRParams`) are its
traced leaves and whose functions and sizes are static fields, so it passes through ``jit`` and ``vmap`` like any
argument and two robots with the same functions share compiled programs. Every module that steps, predicts or
reads a state goes through it; none imports a robot's dynamics. A model needs

* ``nx``, ``nu``: state and input sizes; the input box is ``|u_i| <= tau_max`` (the run's ``tau_max``, in the
  robot's input units);
* ``step(params, x, u, dt) -> x``: one control period, used by the plant *and* every predictor;
* ``planar``: the six rows of ``x`` holding ``(x, y, θ, ẋ, ẏ, θ̇)`` in the world frame. The running cost, the
  features and the obstacle distance read the state through them; the position must come first
  (``planar[:2] == (0, 1)``), so that ``x[..., :2]`` is the position everywhere;
* ``start(params, ref_row) -> x``: the state on a reference row, moving with it;
* ``turn`` (nu,): the multi-start MPC's turn direction in scaled input, ``U0 ± turn·turn_dir`` turns the plan
  right and left.

Optional hooks (``None``: the feature is unavailable for the robot and says so): ``unicycle_rates`` and
``unicycle_accel``, the forward speed and yaw rate ``(v, ω)`` and their derivative (affine in ``u``), for the
safety filter (:mod:`gpcjax.barrier`, two inputs); ``tracker``, a tracking policy that ignores the obstacle
(the scenario stage's baseline figure). ``lateral``: the robot moves sideways on its own (holonomic), so the
GP's body-frame inputs carry its sideways velocity as well as its forward speed and yaw rate.

Robots are registered by name (:data:`ROBOTS`, :func:`register`) or named ``"package.module:ENTRY"`` (a
:class:`RobotEntry` in an importable module); the config's ``robot.name`` picks one and the ``robot`` group's other
keys set its parameters. :func:`ddmr` is the paper's robot, :mod:`gpcjax.holonomic` a second one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import inspect
import sys
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import numpy as np

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class Robot:
    """A robot model (see the module docstring): ``params`` traced, everything else static."""

    name: str
    params: Any
    nx: int
    nu: int
    planar: tuple[int, ...]
    step_fn: Callable[[Any, Array, Array, float], Array]
    start_fn: Callable[[Any, Array], Array]
    turn: tuple[float, ...]
    unicycle_rates: Callable[[Any, Array], tuple[Array, Array]] | None = None
    unicycle_accel: Callable[[Any, Array, Array], tuple[Array, Array]] | None = None
    tracker: Any = None
    lateral: bool = False

    def __post_init__(self) -> None:  # static fields must hash: tuples of plain numbers
        object.__setattr__(self, "planar", tuple(int(i) for i in self.planar))
        object.__setattr__(self, "turn", tuple(float(t) for t in self.turn))

    def step(self, x: Array, u: Array, dt: float) -> Array:
        """One control period from state ``x`` (nx,) under input ``u`` (nu,)."""
        return self.step_fn(self.params, x, u, dt)

    def start(self, ref_row: Array) -> Array:
        """The state (nx,) on a reference row (8,), moving with it."""
        return self.start_fn(self.params, ref_row)

    def planar_state(self, x: Array) -> Array:
        """``(x, y, θ, ẋ, ẏ, θ̇)`` (..., 6) of states ``x`` (..., nx)."""
        return x[..., np.asarray(self.planar)]

    def as_dict(self) -> dict:
        """Name and parameters, for cache keys and manifests; for functions defined outside the package, a
        digest of their modules' source (the package's own code is in the keys' fingerprint already)."""
        fns = (self.step_fn, self.start_fn, self.unicycle_rates, self.unicycle_accel, self.tracker)
        code = source_digests(fns)
        return {"name": self.name, **self.params._asdict(), **({"code": code} if code else {})}

    def replace(self, **changes: Any) -> Robot:
        return dataclasses.replace(self, **changes)


jax.tree_util.register_dataclass(
    Robot,
    data_fields=["params"],
    meta_fields=[f.name for f in dataclasses.fields(Robot) if f.name != "params"],
)


def source_digests(objects: Any) -> dict[str, str]:
    """sha256 (16 hex digits) of the source of each module outside ``gpcjax`` that defines one of ``objects``
    (functions or classes; ``None`` skipped), keyed by module name: a cache key changes when that code does."""
    out = {}
    for obj in objects:
        module = getattr(obj, "__module__", None)
        if obj is None or module is None or module == "gpcjax" or module.startswith("gpcjax."):
            continue
        try:
            src = inspect.getsource(sys.modules[module]).encode()
        except (KeyError, OSError, TypeError):  # no source file: the function's bytecode
            src = getattr(getattr(obj, "__code__", None), "co_code", repr(obj).encode())
        out[module] = hashlib.sha256(src).hexdigest()[:16]
    return out


def validate(robot: Robot) -> None:
    """Raise ``ValueError`` naming the field when a robot's sizes or hooks do not fit together."""
    if robot.nx < 6 or robot.nu < 1:
        raise ValueError(f"robot {robot.name!r}: nx >= 6 and nu >= 1 needed, got nx={robot.nx}, nu={robot.nu}")
    if len(robot.planar) != 6 or tuple(robot.planar[:2]) != (0, 1) or not all(0 <= i < robot.nx for i in robot.planar):
        raise ValueError(
            f"robot {robot.name!r}: planar must be six rows of x in [0, {robot.nx}) holding (x, y, θ, ẋ, ẏ, θ̇), "
            f"the position first (0, 1); got {robot.planar}"
        )
    if len(robot.turn) != robot.nu:
        raise ValueError(f"robot {robot.name!r}: turn must have nu={robot.nu} entries, got {robot.turn}")
    if (robot.unicycle_rates is None) != (robot.unicycle_accel is None):
        raise ValueError(f"robot {robot.name!r}: unicycle_rates and unicycle_accel come together")
    x = jax.eval_shape(robot.start, jax.ShapeDtypeStruct((8,), np.float64))
    if x.shape != (robot.nx,):
        raise ValueError(f"robot {robot.name!r}: start returns shape {x.shape}, nx={robot.nx} declared")
    xn = jax.eval_shape(
        lambda x, u: robot.step(x, u, 0.1),
        jax.ShapeDtypeStruct((robot.nx,), np.float64),
        jax.ShapeDtypeStruct((robot.nu,), np.float64),
    )
    if xn.shape != (robot.nx,):
        raise ValueError(f"robot {robot.name!r}: step returns shape {xn.shape}, nx={robot.nx} declared")


def require_unicycle(robot: Robot, what: str) -> None:
    """Raise ``ValueError`` if ``robot`` lacks the unicycle hooks ``what`` needs, or has other than two inputs."""
    if robot.unicycle_rates is None or robot.nu != 2:
        raise ValueError(
            f"{what} needs a robot with the unicycle hooks (unicycle_rates, unicycle_accel) and two inputs; "
            f"robot {robot.name!r} has nu={robot.nu} and {'no' if robot.unicycle_rates is None else 'the'} hooks"
        )


# --------------------------------------------------------------------------- registry


class RobotEntry(NamedTuple):
    """A registered robot: its parameter class (the config group's keys), ``make(params) -> Robot`` and the
    parameters that may be zero (every other one must be > 0)."""

    params: type
    make: Callable[[Any], Robot]
    may_be_zero: tuple[str, ...] = ()


ROBOTS: dict[str, RobotEntry] = {}


def register(name: str, params: type, make: Callable[[Any], Robot], may_be_zero: tuple[str, ...] = ()) -> None:
    """Make ``robot=<name>`` available: ``params`` is a NamedTuple of floats (the config group's keys)."""
    ROBOTS[name] = RobotEntry(params, make, may_be_zero)


def names() -> list[str]:
    """The registered robots' names."""
    _register_builtin()
    return sorted(ROBOTS)


def entry(name: str) -> RobotEntry:
    """The registry entry of ``name``, or with ``name = "package.module:ATTR"`` the :class:`RobotEntry` that
    module defines (imported on first use: a robot outside the package, chosen from the command line);
    ``ValueError`` naming ``robot.name`` if there is none."""
    _register_builtin()
    if name not in ROBOTS and ":" in name:
        module, attr = name.split(":", 1)
        try:
            found = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as e:
            raise ValueError(f"robot.name: cannot load {name!r} ({e})") from e
        if not isinstance(found, RobotEntry):
            raise ValueError(f"robot.name: {name!r} is a {type(found).__name__}, not a gpcjax.robot.RobotEntry")
        ROBOTS[name] = found
    if name not in ROBOTS:
        raise ValueError(f"robot.name: unknown robot {name!r}; registered: {sorted(ROBOTS)} (or 'module:ENTRY')")
    return ROBOTS[name]


def make(name: str, params: Any = None) -> Robot:
    """The registered robot ``name`` with ``params`` (default: its parameter class's defaults)."""
    e = entry(name)
    robot = e.make(e.params() if params is None else params)
    validate(robot)
    return robot


def ddmr(params: Any = None) -> Robot:
    """The paper's differential-drive robot (:mod:`gpcjax.dynamics`), with ``params`` a ``DDMRParams``."""
    return make("ddmr", params)


def _register_builtin() -> None:
    if "ddmr" not in ROBOTS:
        from gpcjax import dynamics, holonomic

        register("ddmr", dynamics.DDMRParams, dynamics.robot)
        register("holonomic", holonomic.HolonomicParams, holonomic.robot, may_be_zero=("drag",))
