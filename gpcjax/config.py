"""Turn a plain (Hydra-composed) config mapping into typed parameters, checking every value.

Hydra stays at the edge: :mod:`gpcjax.cli` converts the ``DictConfig`` to a ``dict`` and calls
:func:`parse`; the numerical core only ever sees the NamedTuples / dataclasses built here. A bad
value raises :class:`ConfigError` with one line naming the key and what is allowed, before any
compute.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from gpcjax import mpc, objective, scenarios
from gpcjax import robot as robots
from gpcjax.constants import TAU_MAX
from gpcjax.cost import CostParams


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type, or out of range."""


Check = Callable[[Any], str | None]


def positive(v: Any) -> str | None:
    return None if v > 0 else "must be > 0"


def nonnegative(v: Any) -> str | None:
    return None if v >= 0 else "must be >= 0"


def at_least_one(v: Any) -> str | None:
    return None if v >= 1 else "must be >= 1"


def one_of(*allowed: Any) -> Check:
    return lambda v: None if v in allowed else f"must be one of {list(allowed)}"


def _fields(cls) -> dict[str, tuple[Any, Any]]:
    """name -> (annotation, default) for a NamedTuple or dataclass."""
    hints = typing.get_type_hints(cls)
    if dataclasses.is_dataclass(cls):
        return {f.name: (hints[f.name], f.default) for f in dataclasses.fields(cls) if f.init and f.repr}
    return {n: (hints[n], cls._field_defaults.get(n)) for n in cls._fields}


def _coerce(key: str, ann: Any, v: Any) -> Any:
    origin = typing.get_origin(ann)
    if ann is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {v!r}")
        if not math.isfinite(v):
            raise ConfigError(f"{key}: must be finite, got {v!r}")
        return float(v)
    if ann is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(f"{key}: expected an integer, got {v!r}")
        return v
    if ann is bool:
        if not isinstance(v, bool):
            raise ConfigError(f"{key}: expected true or false, got {v!r}")
        return v
    if ann is str:
        if not isinstance(v, str):
            raise ConfigError(f"{key}: expected a string, got {v!r}")
        return v
    if origin is tuple:
        if isinstance(v, (str, bytes)) or not isinstance(v, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {v!r}")
        args = typing.get_args(ann)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(f"{key}[{i}]", args[0], x) for i, x in enumerate(v))
        if len(args) != len(v):
            raise ConfigError(f"{key}: expected {len(args)} values, got {len(v)}")
        return tuple(_coerce(f"{key}[{i}]", a, x) for i, (a, x) in enumerate(zip(args, v)))
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(ann)
        if v is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(key, a, v)
            except ConfigError:
                pass
        raise ConfigError(f"{key}: {v!r} is not a valid {ann}")
    return v


def build(cls, section: Mapping[str, Any] | None, prefix: str, checks: Mapping[str, Check] = {}):
    """Instantiate ``cls`` (NamedTuple or dataclass) from ``section``, checking keys and values."""
    section = dict(section or {})
    fields = _fields(cls)
    unknown = sorted(set(section) - set(fields))
    if unknown:
        raise ConfigError(f"{prefix}.{unknown[0]}: unknown key; allowed: {sorted(fields)}")
    kwargs = {}
    for name, (ann, _default) in fields.items():
        if name not in section:
            continue
        key = f"{prefix}.{name}"
        v = _coerce(key, ann, section[name])
        if name in checks:
            msg = checks[name](v)
            if msg:
                raise ConfigError(f"{key}: {msg}, got {v!r}")
        kwargs[name] = v
    return cls(**kwargs)


SCENARIO_CHECKS: dict[str, Check] = {
    "dt": positive,
    "duration": positive,
    "pad": nonnegative,
    "collision_radius": positive,
    "clear_start": nonnegative,
    "meet_window": lambda w: None if 0 <= w[0] <= w[1] <= 1 else "must satisfy 0 <= lo <= hi <= 1",
    "trajectories": lambda ts: next(
        (
            f"unknown trajectory {t!r}; allowed: {list(scenarios.TRAJECTORY_NAMES)}"
            for t in ts
            if t not in scenarios.TRAJECTORY_NAMES
        ),
        None if len(ts) >= 2 else "needs at least two trajectories",
    ),
}
COST_CHECKS: dict[str, Check] = {
    "q_pos": nonnegative,
    "q_theta": nonnegative,
    "q_vel": nonnegative,
    "q_omega": nonnegative,
    "q_c": nonnegative,
    "k": positive,
    "r_th": positive,
}


def parse_robot(section: Mapping[str, Any] | None) -> robots.Robot:
    """``robot``: ``name`` (a registered robot, :data:`gpcjax.robot.ROBOTS`, or ``"module:ENTRY"``; default
    ``ddmr``) and its parameters, each > 0 (>= 0 where the robot's entry allows it)."""
    section = dict(section or {})
    name = section.pop("name", "ddmr")
    try:
        entry = robots.entry(str(name))
    except ValueError as e:
        raise ConfigError(str(e)) from e
    checks = {f: nonnegative if f in entry.may_be_zero else positive for f in entry.params._fields}
    params = build(entry.params, section, "robot", checks)
    try:
        return robots.make(name, params)
    except ValueError as e:
        raise ConfigError(str(e)) from e


def parse_scenario(section: Mapping[str, Any] | None) -> scenarios.ScenarioParams:
    section = dict(section or {})
    section.pop("envs", None)
    sp = build(scenarios.ScenarioParams, section, "scenario", SCENARIO_CHECKS)
    if sp.run_steps is not None and sp.run_steps < 1:
        raise ConfigError(f"scenario.run_steps: must be >= 1 or null, got {sp.run_steps}")
    if abs(round(sp.duration / sp.dt) * sp.dt - sp.duration) > 1e-9 * sp.duration:
        raise ConfigError(f"scenario.duration: must be a multiple of scenario.dt={sp.dt}, got {sp.duration}")
    return sp


def parse_env_selection(section: Mapping[str, Any] | None, sp: scenarios.ScenarioParams) -> list[int] | None:
    """``scenario.envs``: null (all), or a list of indices / ``"robot|obstacle"`` names."""
    envs = (section or {}).get("envs")
    if envs is None:
        return None
    if isinstance(envs, (int, str)):
        envs = [envs]
    names = scenarios.env_names(sp)
    out = []
    for i, e in enumerate(envs):
        if isinstance(e, bool) or not isinstance(e, (int, str)):
            raise ConfigError(f"scenario.envs[{i}]: expected an index or a 'robot|obstacle' name, got {e!r}")
        if isinstance(e, str):
            if e not in names:
                raise ConfigError(f"scenario.envs[{i}]: unknown environment {e!r}")
            e = names.index(e)
        if not 0 <= e < len(names):
            raise ConfigError(f"scenario.envs[{i}]: index {e} out of range [0, {len(names) - 1}]")
        out.append(e)
    return out


def parse_cost(section: Mapping[str, Any] | None) -> Any:
    """``cost``: ``name`` (a registered cost, :data:`gpcjax.objective.COSTS`; default ``paper``) and its
    weights (the paper's checked by :data:`COST_CHECKS`, another's each >= 0)."""
    section = dict(section or {})
    name = str(section.pop("name", "paper"))
    try:
        cls = objective.cost_class(name)
    except ValueError as e:
        raise ConfigError(str(e)) from e
    checks = COST_CHECKS if cls is CostParams else {f: nonnegative for f in cls._fields}
    return build(cls, section, "cost", checks)


MPC_CHECKS: dict[str, Check] = {
    "horizon": at_least_one,
    "solver": one_of(*mpc.SOLVERS),
    "iters": at_least_one,
    "tol": nonnegative,
    "delta": nonnegative,
    "r_u": nonnegative,
    "r_du": nonnegative,
    "lr": positive,
    "starts": one_of(1, 3),
    "turn": nonnegative,
    "encounter_dist": lambda v: None if v is None or v >= 0 else "must be >= 0 or null",
    "encounter_iters": at_least_one,
    "encounter_share": lambda v: None if 0 < v <= 1 else "must be in (0, 1]",
}


def parse_mpc(section: Mapping[str, Any] | None, dt: float, tau_max: float):
    """``mpc`` group → (MPCParams with the scenario's dt and the torque bound, chunk_steps,
    the data-set generation :class:`~gpcjax.dataset.Watchdog`)."""
    from gpcjax.dataset import Watchdog

    section = dict(section or {})
    chunk = _coerce("mpc.chunk_steps", int, section.pop("chunk_steps", run_default("chunk_steps")))
    if chunk < 1:
        raise ConfigError(f"mpc.chunk_steps: must be >= 1, got {chunk}")
    wd = {}
    for key, field in (("stall_factor", "factor"), ("stall_floor_s", "floor_s"), ("heartbeat_s", "heartbeat_s")):
        v = _coerce(f"mpc.{key}", float, section.pop(key, Watchdog._field_defaults[field]))
        if not v > 0:
            raise ConfigError(f"mpc.{key}: must be > 0, got {v}")
        wd[field] = v
    for k in ("dt", "tau_max"):
        if k in section:
            raise ConfigError(f"mpc.{k}: set {'scenario.dt' if k == 'dt' else 'tau_max'} instead")
    mp = build(mpc.MPCParams, section, "mpc", MPC_CHECKS)._replace(dt=dt, tau_max=tau_max)
    return mp, chunk, Watchdog(**wd)


def parse_gp(section: Mapping[str, Any] | None):
    from gpcjax.features import FRAMES, FeatureSpec
    from gpcjax.gp.fit import KINDS, FitConfig
    from gpcjax.gp.kernels import KERNELS

    section = dict(section or {})
    if "dt" in (section.get("features") or {}):
        raise ConfigError("gp.features.dt: set scenario.dt instead (the features use the control period)")
    for k in ("planar", "nx", "barrier_offset", "lateral"):
        if k in (section.get("features") or {}):
            raise ConfigError(f"gp.features.{k}: set by the robot (robot=<name>) or gpc.barrier_offset, not here")
    feat = build(
        FeatureSpec,
        section.pop("features", None),
        "gp.features",
        {
            "frame": one_of(*FRAMES),
            "preview": lambda p: None if p and min(p) >= 0 else "needs offsets >= 0",
            "obstacle_scale": lambda v: None if v is None or v > 0 else "must be > 0 or null",
        },
    )
    cfg = build(
        FitConfig,
        section,
        "gp",
        {
            "kind": one_of(*KINDS),
            "kernel": one_of(*KERNELS),
            "n_inducing": positive,
            "optimizer": one_of("adam", "lbfgs"),
            "steps": positive,
            "lr": positive,
            "max_exact": positive,
            "hyper_subset": lambda v: None if v is None or v > 0 else "must be > 0 or null",
            "refine_steps": nonnegative,
        },
    )
    return cfg, feat


def parse_gpc(section: Mapping[str, Any] | None):
    from gpcjax.controller import VARIANCE_PATHS
    from gpcjax.gpc import DAGGER_KEEP, DAGGER_SELECT, LOOKAHEAD_COSTS, GPCParams

    p = build(
        GPCParams,
        section,
        "gpc",
        {
            "split": one_of("env", "trajectory"),
            "variance": one_of(*VARIANCE_PATHS),
            "variance_rank": positive,
            "test_fraction": lambda v: None if 0 < v < 1 else "must be in (0, 1)",
            "timing_envs": nonnegative,
            "timing_steps": positive,
            "std_gate": lambda v: None if v is None or v > 0 else "must be > 0 or null",
            "switch_quantile": lambda v: None if v is None or 0 < v < 1 else "must be in (0, 1) or null",
            "dagger_rounds": nonnegative,
            "dagger_steps": nonnegative,
            "refine_rounds": nonnegative,
            "refine_steps": positive,
            "refine_reg": nonnegative,
            "dagger_keep": one_of(*DAGGER_KEEP),
            "dagger_select": one_of(*DAGGER_SELECT),
            "gains": lambda v: None if v and min(v) > 0 else "needs one or more gains > 0",
            "lookahead_cost": one_of(*LOOKAHEAD_COSTS),
            "lookahead_distance": positive,
            "barrier_radius": lambda v: None if v is None or v > 0 else "must be > 0 or null (the cost's r_th)",
            "barrier_offset": nonnegative,
            "barrier_gamma": positive,
            "second_split": lambda v: None if v in (None, "env", "trajectory") else "must be env, trajectory or null",
        },
    )
    if p.barrier_radius is not None and p.barrier_offset >= p.barrier_radius:
        raise ConfigError(
            f"gpc.barrier_offset: {p.barrier_offset!r} must be below gpc.barrier_radius={p.barrier_radius!r} "
            "(the axle is kept R - l from the obstacle)"
        )
    if p.switch_quantile is not None and p.alpha != 0:
        raise ConfigError(
            f"gpc.alpha: {p.alpha!r} has no effect while gpc.switch_quantile={p.switch_quantile!r} sets α; "
            "add gpc.switch_quantile=null to use it"
        )
    return p


EXPERIMENTS = ("pipeline", "smoke", "s1", "s2", "s5", "table3", "timing", "showcase")


@dataclasses.dataclass(frozen=True)
class ExperimentParams:
    """``experiment`` group: which experiment, and the knobs of the paper's experiments.

    Attributes:
        name: one of :data:`EXPERIMENTS`.
        env: environment of ``s1``/``s2`` (index or ``"robot|obstacle"``); null: the paper's
            first showcase environment.
        n_train, n_test: environments of ``s5`` (seeded choice; the paper: 6 and 4).
        n_seen, n_heldout: ``table3`` environments from the training / held-out split.
        slsqp_envs: environments the SLSQP MPC is timed on (``timing``; 0: none).
    """

    name: str = "pipeline"
    env: int | str | None = None
    n_train: int = 6
    n_test: int = 4
    n_seen: int = 3
    n_heldout: int = 3
    slsqp_envs: int = 1


def parse_experiment(section: Mapping[str, Any] | None, sp: scenarios.ScenarioParams) -> ExperimentParams:
    ep = build(
        ExperimentParams,
        section,
        "experiment",
        {
            "name": one_of(*EXPERIMENTS),
            "n_train": positive,
            "n_test": positive,
            "n_seen": nonnegative,
            "n_heldout": nonnegative,
            "slsqp_envs": nonnegative,
        },
    )
    if ep.env is not None:
        names = scenarios.env_names(sp)
        if isinstance(ep.env, str) and ep.env not in names:
            raise ConfigError(f"experiment.env: unknown environment {ep.env!r}")
        if isinstance(ep.env, int) and not 0 <= ep.env < len(names):
            raise ConfigError(f"experiment.env: index {ep.env} out of range [0, {len(names) - 1}]")
    return ep


@dataclasses.dataclass(frozen=True)
class RunParams:
    """Everything a run needs, typed and checked (built by :func:`parse`). The defaults of the
    top-level keys are this class's (``conf/config.yaml`` mirrors them), those of each group its
    parameter class's (``conf/<group>/*.yaml`` mirror them)."""

    robot: robots.Robot
    scenario: scenarios.ScenarioParams
    cost: objective.Cost
    envs: list[int] | None
    mpc: mpc.MPCParams
    watchdog: Any
    gp: Any
    features: Any
    gpc: Any
    experiment: ExperimentParams
    chunk_steps: int = 50  # mpc.chunk_steps: the data set's steps per resumable chunk
    tau_max: float = TAU_MAX  # the input bound |u_i| <= tau_max (the robot's units; the DDMR's N m), the set U
    seed: int = 0
    figures: bool = True
    cache_dir: Path = Path("runs/cache")
    refresh_cache: bool = False  # cache: refresh


def run_default(name: str) -> Any:
    """The default of :class:`RunParams`' field ``name``."""
    return RunParams.__dataclass_fields__[name].default


def parse(cfg: Mapping[str, Any]) -> RunParams:
    """Check a whole config mapping (as composed by Hydra) and return :class:`RunParams`."""
    from gpcjax import features

    sp = parse_scenario(cfg.get("scenario"))
    tau_max = _coerce("tau_max", float, cfg.get("tau_max", run_default("tau_max")))
    if tau_max <= 0:
        raise ConfigError(f"tau_max: must be > 0, got {tau_max!r}")
    exp = parse_experiment(cfg.get("experiment"), sp)
    mp, chunk, watchdog = parse_mpc(cfg.get("mpc"), sp.dt, tau_max)
    robot = parse_robot(cfg.get("robot"))
    gp_cfg, feat = parse_gp(cfg.get("gp"))
    # offsets -> seconds for the encounter features; the robot's state layout
    gpc = _filter_for(parse_gpc(cfg.get("gpc")), robot)
    cost = parse_cost(cfg.get("cost"))
    if gpc.lookahead and gpc.lookahead_cost == "collision" and not hasattr(cost, "collision"):
        raise ConfigError("gpc.lookahead_cost: 'collision' needs a cost with a collision method")
    # the barrier features look from the filter's point
    feat = features.for_robot(feat._replace(dt=sp.dt, barrier_offset=gpc.barrier_offset), robot)
    if feat.max_preview > mp.horizon:
        raise ConfigError(f"gp.features.preview: offsets up to {feat.max_preview} exceed mpc.horizon={mp.horizon}")
    if sp.pad < mp.horizon:
        raise ConfigError(f"scenario.pad: must be >= mpc.horizon={mp.horizon}, got {sp.pad}")
    return RunParams(
        robot=robot,
        mpc=mp,
        chunk_steps=chunk,
        watchdog=watchdog,
        gp=gp_cfg,
        features=feat,
        gpc=gpc,
        scenario=sp,
        cost=cost,
        envs=parse_env_selection(cfg.get("scenario"), sp),
        tau_max=tau_max,
        seed=_coerce("seed", int, cfg.get("seed", run_default("seed"))),
        experiment=exp,
        figures=_coerce("figures", bool, cfg.get("figures", run_default("figures"))),
        cache_dir=Path(_coerce("cache_dir", str, cfg.get("cache_dir", str(run_default("cache_dir"))))),
        refresh_cache=parse_cache_mode(cfg.get("cache", CACHE_MODES[run_default("refresh_cache")])),
    )


def _filter_for(gp_params: Any, robot: robots.Robot) -> Any:
    """``gpc.barrier`` (the safety filter's closed loop and timing) holds only for a robot with the unicycle
    hooks and two inputs (:func:`gpcjax.robot.require_unicycle`); for any other it is off, and its keys absent."""
    if gp_params.barrier and (robot.unicycle_rates is None or robot.nu != 2):
        return dataclasses.replace(gp_params, barrier=False)
    return gp_params


CACHE_MODES = ("use", "refresh")  # indexed by RunParams.refresh_cache


def parse_cache_mode(v: Any) -> bool:
    """``cache``: ``use`` (reuse cached data sets and fits) or ``refresh`` (rebuild this run's)."""
    if v not in CACHE_MODES:
        raise ConfigError(f"cache: must be 'use' or 'refresh', got {v!r}")
    return v == "refresh"
