"""The cost protocol: what the simulator, the MPC and the supervisors know of a running cost.

A cost is a pytree (a NamedTuple of its weights, e.g. :class:`gpcjax.cost.CostParams`, the paper's) with methods
on the robot's planar state ``s = (x, y, θ, ẋ, ẏ, θ̇)`` (:meth:`gpcjax.robot.Robot.planar_state`):

* ``running(s, ref_row, obstacle_xy) -> C`` (scalar): the closed loop's running cost, the MPC's stage cost
  (``eq:opt``) and the switching rule's ``C_g`` (``eq:cg``) — required;
* ``collision(s, obstacle_xy)`` (scalar): its obstacle term alone (the look-ahead supervisor's
  ``lookahead_cost="collision"``) — optional.

A cost whose running cost is a weighted least-squares tracking term plus a proximity term,
``C = Σ_i w_i e_i(s, r)² + φ(d)`` with ``d`` the robot–obstacle distance, declares that structure and the
MPC's Gauss–Newton model (:func:`gpcjax.mpc.gauss_newton_model`) is built from it:

* ``residual(s, ref_row) -> e`` (m,) and ``weights() -> w`` (m,);
* ``residual_rows``: a tuple of planar rows when ``∂e/∂s`` selects them (``e_i = s[rows_i] − r_i``, angles
  wrapped), ``None`` to have the Jacobian computed;
* ``proximity(d) -> (φ, φ', φ'')``.

A cost without ``residual`` (:func:`least_squares`) has the MPC's ``gauss_newton`` solver fall back to
``newton`` (the exact Hessian). Costs are registered by name (:data:`COSTS`) or named ``"package.module:Class"``;
the config's ``cost.name`` picks one and the ``cost`` group's other keys set its weights.
"""

from __future__ import annotations

import importlib
from typing import Any, Protocol

import jax

Array = jax.Array


class Cost(Protocol):
    """A running cost on the planar state (see the module docstring)."""

    def running(self, s: Array, ref_row: Array, obstacle_xy: Array) -> Array: ...


def least_squares(cost: Any) -> bool:
    """Whether ``cost`` declares the least-squares structure the Gauss–Newton model needs."""
    return all(hasattr(cost, f) for f in ("residual", "weights", "proximity"))


COSTS: dict[str, type] = {}


def register(name: str, cls: type) -> None:
    """Make ``cost.name=<name>`` available: ``cls`` a NamedTuple of floats (the config group's keys)."""
    COSTS[name] = cls


def cost_class(name: str) -> type:
    """The registered cost class ``name``, or with ``name = "package.module:Class"`` that class (imported on first
    use: a cost outside the package, chosen from the command line); ``ValueError`` naming ``cost.name`` if there
    is none."""
    if "paper" not in COSTS:
        from gpcjax.cost import CostParams

        register("paper", CostParams)
    if name not in COSTS and ":" in name:  # name and residual_rows are class attributes, not fields
        module, attr = name.split(":", 1)
        try:
            found = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as e:
            raise ValueError(f"cost.name: cannot load {name!r} ({e})") from e
        if not (isinstance(found, type) and hasattr(found, "_fields") and hasattr(found, "running")):
            raise ValueError(f"cost.name: {name!r} is not a NamedTuple class with a running method")
        static = sorted({"name", "residual_rows"} & set(found._fields))
        if static:
            raise ValueError(f"cost.name: {name!r} declares {static} as fields; they must be plain class attributes")
        COSTS[name] = found
    if name not in COSTS:
        raise ValueError(f"cost.name: unknown cost {name!r}; registered: {sorted(COSTS)} (or 'module:Class')")
    return COSTS[name]


def as_dict(cost: Any) -> dict:
    """Name and weights, for cache keys and manifests; for a cost class defined outside the package, its module
    and a digest of the module's source (:func:`gpcjax.robot.source_digests`)."""
    from gpcjax.robot import source_digests

    cls = type(cost)
    code = source_digests([cls])
    name = getattr(cost, "name", None) or f"{cls.__module__}:{cls.__qualname__}"
    return {"name": name, **cost._asdict(), **({"code": code} if code else {})}
