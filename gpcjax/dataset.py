"""The GPC training set: closed-loop MPC decisions in every environment.

:func:`generate` runs all environments' MPC closed loops through the one simulator as one
jitted ``vmap`` (sharded over every JAX device along the environment axis), in time chunks:
each chunk is written atomically with the closed-loop carry at its end, so an interrupted run
resumes from the last finished chunk. A finished data set lives in ``<cache>/<key>/`` where
``key`` hashes everything that determines it (robot, scenario, cost, MPC settings,
environments, and a fingerprint of the code that runs the closed loop, ``gpcjax.fingerprint``):
a later run asking for the same settings loads it instead of regenerating.

Per step it stores the raw ingredients of the GP features (robot state, the reference rows
``t … t+N``, obstacle state), the label (applied torques), the running cost, the solver's
iterations / converged / fallback flags and the solve time (the chunk's wall time per step,
for the whole batch, compile time excluded). :func:`training_arrays` turns them into ``(X, Y)`` for either frame.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import time
import uuid
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gpcjax import devices, features, fingerprint, mpc, scenarios, sim
from gpcjax.objective import Cost, as_dict
from gpcjax.robot import Robot
from gpcjax.runio import file_lock, write_json, write_npz

# tells a data set this process generated from one it reused (``made_by`` in the manifest)
PROCESS_TOKEN = uuid.uuid4().hex

FORMAT_VERSION = 1


@dataclasses.dataclass(frozen=True)
class DatasetSpec:
    """Everything that determines a data set."""

    robot: Robot
    scenario: scenarios.ScenarioParams
    cost: Cost
    mpc: mpc.MPCParams
    envs: tuple[int, ...] | None = None
    modified_seed: int | None = None
    block: int = 8  # lanes per vmap block (sim.rollout_chunk): the same bits on any number of devices

    def as_dict(self) -> dict:
        sc = dataclasses.asdict(self.scenario)
        sc["trajectory_overrides"] = [dataclasses.asdict(t) for t in self.scenario.trajectory_overrides]
        return {
            "format": FORMAT_VERSION,
            "robot": self.robot.as_dict(),
            "scenario": sc,
            "cost": as_dict(self.cost),
            "mpc": self.mpc._asdict(),
            "envs": None if self.envs is None else list(self.envs),
            "modified_seed": self.modified_seed,
            "block": self.block,
            "code": fingerprint.code(fingerprint.DATASET_MODULES),
        }

    @property
    def key(self) -> str:
        """Cache key: a hash of :meth:`as_dict` with floats at 12 significant digits, so a value
        typed in a config (0.000125) and the same value computed in Python (1.25e-4 + 3e-20)
        share one data set."""
        blob = json.dumps(_rounded(self.as_dict()), sort_keys=True, default=float).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def sim_params(self) -> sim.SimParams:
        sp = self.scenario
        return sim.SimParams(dt=sp.dt, n_steps=sp.n_steps, preview=self.mpc.horizon, tau_max=self.mpc.tau_max)

    @property
    def n_envs(self) -> int:
        """Environments of the data set: the selection, else every (robot, obstacle) pair."""
        return len(self.envs) if self.envs is not None else len(scenarios.env_pairs(len(self.scenario.trajectories)))

    def make_envs(self) -> scenarios.Envs:
        sp = self.scenario if self.modified_seed is None else scenarios.modified(self.scenario, self.modified_seed)
        envs = scenarios.make_envs(sp, self.robot)
        return envs if self.envs is None else scenarios.select(envs, list(self.envs), sp)


def _rounded(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _rounded(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_rounded(x) for x in v]
    if isinstance(v, float):
        return float(f"{v:.12g}")
    return v


class Dataset(NamedTuple):
    """A generated data set (numpy arrays; E environments, T steps, N horizon).

    Attributes:
        x: (E, T, nx) robot state when the decision was made. x_final: (E, nx).
        ref: (E, T, N+1, 8) reference rows t … t+N. obstacle: (E, T, 4).
        tau: (E, T, nu) applied inputs (the labels u_t). cost: (E, T) running cost C(x_t).
        env_id: (E,). time: (T,) seconds. iters: (E, T). converged, fallback: (E, T) bool.
        solve_ms: (T,) batched step wall time per step (all E environments together).
        tracking_rmse, min_obstacle_distance, total_cost: (E,); collision: (E,) bool.
    """

    x: np.ndarray
    x_final: np.ndarray
    ref: np.ndarray
    obstacle: np.ndarray
    tau: np.ndarray
    cost: np.ndarray
    env_id: np.ndarray
    time: np.ndarray
    iters: np.ndarray
    converged: np.ndarray
    fallback: np.ndarray
    solve_ms: np.ndarray
    tracking_rmse: np.ndarray
    min_obstacle_distance: np.ndarray
    collision: np.ndarray
    total_cost: np.ndarray

    @property
    def n_envs(self) -> int:
        return self.x.shape[0]

    @property
    def n_steps(self) -> int:
        return self.x.shape[1]


def path(ds: Dataset, r: int) -> np.ndarray:
    """The MPC's closed-loop states (T+1, nx) of row ``r``, the final state included."""
    return np.concatenate([ds.x[r], ds.x_final[r][None]])


def training_arrays(
    ds: Dataset, spec: features.FeatureSpec, envs: Sequence[int] | None = None, steps: slice | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(X (n, d), Y (n, nu))`` for environments ``envs`` (rows of ``ds``; default all) and time
    slice ``steps``; rows are ordered environment-major."""
    features.validate(spec)
    if spec.max_preview > ds.ref.shape[2] - 1:
        raise ValueError(
            f"features.preview up to {spec.max_preview} needs a data set with horizon >= it; "
            f"this one stores {ds.ref.shape[2] - 1}"
        )
    rows = np.arange(ds.n_envs) if envs is None else np.asarray(envs)
    sl = steps or slice(None)
    X = np.asarray(features.batch(spec, ds.x[rows, sl], ds.ref[rows, sl], ds.obstacle[rows, sl]))
    Y = ds.tau[rows, sl].reshape(-1, ds.tau.shape[-1])
    return X, Y


# --------------------------------------------------------------------------- sharding


def shard_envs(tree: Any) -> Any:
    """Place a pytree with leading environment axis across all devices (``jax.sharding``).

    With one device, or a batch not divisible by the device count, it stays where it is.
    (The data-set generator and DAgger use :mod:`gpcjax.devices` instead, which gives the
    one-device result to the bit.)
    """
    devs = jax.devices()
    n = len(devs)
    leaves = jax.tree.leaves(tree)
    if n == 1 or not leaves or leaves[0].shape[0] % n:
        return tree
    mesh = jax.sharding.Mesh(np.array(devs), ("env",))
    return jax.device_put(tree, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("env")))


# --------------------------------------------------------------------------- watchdog


class GenerationStalled(RuntimeError):
    """A stage made no progress within its time limit (see :class:`Watchdog`)."""


class Watchdog(NamedTuple):
    """Progress and stall limits of a long batched computation.

    A chunk may run for ``max(floor_s, factor × the last finished chunk's time per step × its
    steps)`` (the first chunk: ``floor_s``); past that the stage stops with
    :class:`GenerationStalled`. While a chunk runs, a progress line is printed every
    ``heartbeat_s`` seconds. Not part of any cache key.
    """

    factor: float = 10.0
    floor_s: float = 300.0
    heartbeat_s: float = 30.0

    def limit(self, sec_per_step: float | None, steps: int) -> float:
        return self.floor_s if sec_per_step is None else max(self.floor_s, self.factor * sec_per_step * steps)


def await_calls(
    calls: Sequence[Any], limit_s: float, heartbeat_s: float, what: str, log=None
) -> tuple[list[Any], float]:
    """Run ``calls`` (thunks, e.g. one device's part each) concurrently (:func:`gpcjax.devices.start_each`)
    and block until every result is computed: ``(results, seconds waited)``.

    Prints ``what`` with the time elapsed every ``heartbeat_s`` seconds (through ``log``);
    raises :class:`GenerationStalled` after ``limit_s`` seconds. A computation that is stuck
    inside XLA cannot be cancelled from Python: it runs on a daemon thread, so the caller gets
    the error (and can exit) while the stuck computation is abandoned.
    """
    t0 = time.perf_counter()
    running = devices.start_each(calls)
    while running.alive():
        el = time.perf_counter() - t0
        if el >= limit_s:
            raise GenerationStalled(f"{what}: no result after {el:.0f} s (limit {limit_s:.0f} s)")
        alive = next(t for t in running.threads if t.is_alive())
        alive.join(timeout=max(min(heartbeat_s, limit_s - el), 1e-3))
        if alive.is_alive() and log is not None and time.perf_counter() - t0 < limit_s:
            log(f"{what}: still running after {time.perf_counter() - t0:.0f} s")
    return running.outcome(), time.perf_counter() - t0


# --------------------------------------------------------------------------- chunk I/O


def _flatten(prefix: str, tree: Any) -> dict[str, np.ndarray]:
    leaves = jax.tree.leaves(tree)
    return {f"{prefix}{i}": np.asarray(a) for i, a in enumerate(leaves)}


def _unflatten(prefix: str, like: Any, arrays: dict) -> Any:
    treedef = jax.tree.structure(like)
    n = treedef.num_leaves
    return jax.tree.unflatten(treedef, [jnp.asarray(arrays[f"{prefix}{i}"]) for i in range(n)])


def _log(msg: str) -> None:
    print(f"[gpcjax dataset {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def chunk_path(chunk_dir: Path, a: int, b: int) -> Path:
    """File of the chunk holding steps ``a … b−1``: the range is in its name and its contents."""
    return Path(chunk_dir) / f"chunk_{a:06d}_{b:06d}.npz"


def _find_chunk(chunk_dir: Path, a: int, T: int) -> tuple[Path, int] | None:
    """A finished chunk starting at step ``a`` (the longest one that ends by ``T``), or None."""
    found = []
    for p in chunk_dir.glob(f"chunk_{a:06d}_*.npz"):
        try:
            b = int(p.stem.split("_")[2])
        except (IndexError, ValueError):
            continue
        if a < b <= T:
            found.append((b, p))
    if not found:
        return None
    b, p = max(found)
    return p, b


def generate(
    spec: DatasetSpec,
    cache_root: Path,
    chunk_steps: int = 50,
    progress: bool = True,
    stop_after: int | None = None,
    watchdog: Watchdog = Watchdog(),
    refresh: bool = False,
) -> Dataset:
    """Generate (or load) the MPC data set of ``spec`` under ``cache_root/<spec.key>/``.

    ``refresh``: delete the cached entry (data set and chunks) and generate it anew. A cached
    data set that cannot be read or fails :func:`validate` is regenerated too (its finished
    chunks are reused).

    ``stop_after`` (chunks) ends early after writing that many new chunks (for resume tests);
    it then returns ``None``. A resumed run reuses every finished chunk whose step range fits,
    whatever ``chunk_steps`` wrote it, and computes only the missing steps. ``watchdog`` bounds
    the time a chunk may take (:class:`GenerationStalled` names the stage and the settings; the
    chunks written so far stay and a rerun resumes from them).
    """
    mpc.validate(spec.mpc)
    if chunk_steps < 1:
        raise ValueError(f"chunk_steps: must be >= 1, got {chunk_steps}")
    if spec.block < 1:
        raise ValueError(f"dataset block: must be >= 1, got {spec.block}")
    out = Path(cache_root) / spec.key
    final_path = out / "dataset.npz"
    with file_lock(Path(cache_root) / f".{spec.key}.lock"):  # parallel sweep jobs: one generates
        if refresh and out.exists():
            if progress:
                _log(f"refreshing {out}: deleting the cached data set and its chunks")
            shutil.rmtree(out)
        if final_path.exists() and (out / "manifest.json").exists():
            try:
                ds = load(out)
                validate(ds, spec.n_envs, spec.scenario.n_steps, spec.mpc.horizon, spec.robot)
            except Exception as e:  # numpy / zipfile raise several types for a damaged file
                if progress:
                    _log(f"cached data set at {out} unusable ({type(e).__name__}: {e}); regenerating")
                final_path.unlink()
            else:
                if progress:
                    _log(f"reusing {out}")
                return ds
        envs = spec.make_envs()
        return _generate(spec, envs, out, chunk_steps, progress, stop_after, watchdog)


def compile_all(lowered: Sequence[Any]) -> list[Any]:
    """``[l.compile() for l in lowered]``, the compiles run concurrently in threads (XLA compiles
    without the GIL). The per-device programs of one chunk are the same program placed on different
    devices, which XLA:CPU compiles once each: on two cores two at once take ~0.7 of the time of two
    in a row (horizon 20: 15.4 against 21.3 s). The executables are those of the loop."""
    if len(lowered) < 2:
        return [lo.compile() for lo in lowered]
    with ThreadPoolExecutor(len(lowered), thread_name_prefix="gpcjax-compile") as pool:
        return list(pool.map(lambda lo: lo.compile(), lowered))


def _generate(spec, envs, out, chunk_steps, progress, stop_after, watchdog=Watchdog()):
    scenarios.check_finite(envs)
    final_path = out / "dataset.npz"
    spm = spec.sim_params()
    policy = mpc.mpc_policy(spec.mpc)
    params = (spec.robot, spec.cost)
    T, E = spm.n_steps, envs.n_envs
    chunk_dir = out / "chunks"
    chunk_dir.mkdir(parents=True, exist_ok=True)
    write_json(out / "spec.json", spec.as_dict())
    n_dev = len(jax.devices())
    settings = (
        f"solver {spec.mpc.solver}, horizon {spec.mpc.horizon}, {E} environments on {n_dev} device(s), "
        f"{T} steps, key {spec.key}"
    )
    log = _log if progress else None

    t_wall = time.perf_counter()
    # one part per device, each a multiple of the block size, run by the same one-device program
    env_parts = devices.split(devices.pad_rows(envs, spec.block * n_dev))
    params_d = [jax.device_put((params, spec.robot, spec.cost), d) for d in jax.devices()]
    carry = [sim.init_carry(policy, p[0], e, spm) for p, e in zip(params_d, env_parts)]
    template_rows = None
    chunks: list[dict] = []
    new_chunks, resumed, computed_steps = 0, 0, 0
    compute_s = compile_s = 0.0
    sec_per_step = None
    compiled: dict[tuple[int, int], Any] = {}
    a = 0
    while a < T:
        found = _find_chunk(chunk_dir, a, T)
        if found is not None:
            path, b = found
            with np.load(path) as z:
                arrays = dict(z)
            if "t_range" not in arrays or list(arrays["t_range"]) != [a, b]:
                raise ValueError(f"{path}: its stored step range does not match its name; delete it")
            carry = devices.split(devices.pad_rows(_unflatten("carry_", carry[0], arrays), spec.block * n_dev))
            chunks.append(arrays)
            resumed += 1
            a = b
            continue
        b = min(a + chunk_steps, T)
        if (b - a, 0) not in compiled:  # ahead-of-time compile (one per device), timed apart from the solves
            if progress:
                _log(f"compiling a {b - a}-step chunk ({settings})")
            t0 = time.perf_counter()
            lowered = [
                sim.rollout_chunk.lower(policy, p[0], e, p[1], p[2], spm, c, b - a, spec.block)
                for p, e, c in zip(params_d, env_parts, carry)
            ]
            for i, exe in enumerate(compile_all(lowered)):
                compiled[b - a, i] = exe
            compile_s += time.perf_counter() - t0
        t0 = time.perf_counter()
        calls = [
            partial(compiled[b - a, i], p[0], e, p[1], p[2], c)
            for i, (p, e, c) in enumerate(zip(params_d, env_parts, carry))
        ]
        what = f"MPC data set, steps {a}-{b} of {T}"
        try:  # one thread per device: with inline dispatch a loop would run the parts one after another
            outs, _ = await_calls(calls, watchdog.limit(sec_per_step, b - a), watchdog.heartbeat_s, what, log)
        except GenerationStalled as e:
            raise GenerationStalled(
                f"{e}; {settings}. The {resumed + new_chunks} finished chunk(s) stay in {chunk_dir} and a rerun "
                "resumes from them. Raise mpc.stall_floor_s if this stage is just slow; if it is stuck, "
                "try GPCJAX_CPU_DEVICES=1."
            ) from None
        el = time.perf_counter() - t0
        compute_s += el
        computed_steps += b - a
        sec_per_step = el / (b - a)
        carry = [o[0] for o in outs]
        rows, carry_real = devices.join([o[1] for o in outs], E), devices.join(carry, E)
        template_rows = rows
        arrays = {
            **_flatten("rows_", rows),
            **_flatten("carry_", carry_real),
            "solve_ms": np.full(b - a, 1000.0 * el / (b - a)),
            "t_range": np.array([a, b]),
        }
        write_npz(chunk_path(chunk_dir, a, b), arrays)
        chunks.append(arrays)
        new_chunks += 1
        if progress:
            rate = computed_steps / max(compute_s, 1e-9)
            _log(
                f"steps {b}/{T} ({100 * b / T:.0f}%), {rate:.1f} steps/s for {E} envs, "
                f"ETA {(T - b) / max(rate, 1e-9):.0f} s" + (f" (resumed {resumed} chunks)" if resumed else "")
            )
        a = b
        if stop_after is not None and new_chunks >= stop_after:
            return None
    if template_rows is None:  # everything resumed: build a template to unflatten into
        _, template_rows = jax.eval_shape(
            lambda c: sim.rollout_chunk(policy, params, env_parts[0], spec.robot, spec.cost, spm, c, 1), carry[0]
        )
    row_list = [_unflatten("rows_", template_rows, c) for c in chunks]
    rec = sim.concat_chunks(row_list, jax.tree.map(jnp.asarray, devices.join(carry, E)), envs, spec.robot, spec.cost)
    summ = sim.summarize(rec, spec.scenario.collision_radius)
    ds = Dataset(
        x=np.asarray(rec.x[:, :-1]),
        x_final=np.asarray(rec.x[:, -1]),
        ref=np.asarray(rec.obs_ref),
        obstacle=np.asarray(rec.obstacle[:, :-1]),
        tau=np.asarray(rec.tau),
        cost=np.asarray(rec.cost[:, :-1]),
        env_id=np.asarray(envs.env_id),
        time=np.arange(T) * spm.dt,
        iters=np.asarray(rec.info["iters"]),
        converged=np.asarray(rec.info["converged"]),
        fallback=np.asarray(rec.info["fallback"]),
        solve_ms=np.concatenate([c["solve_ms"] for c in chunks]),
        tracking_rmse=np.asarray(summ["tracking_rmse"]),
        min_obstacle_distance=np.asarray(summ["min_obstacle_distance"]),
        collision=np.asarray(summ["collision"]),
        total_cost=np.asarray(summ["total_cost"]),
    )
    validate(ds, E, T, spec.mpc.horizon, spec.robot)
    write_npz(final_path, ds._asdict())
    manifest = {
        "key": spec.key,
        "spec": spec.as_dict(),
        "shapes": {k: list(v.shape) for k, v in ds._asdict().items()},
        "versions": _versions(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "compute_seconds_this_run": compute_s,
        "wall_seconds_this_run": time.perf_counter() - t_wall,
        "compile_seconds_this_run": compile_s,
        "chunks_resumed": resumed,
        "chunk_steps": chunk_steps,
        "devices": [str(d) for d in jax.devices()],
        "made_by": PROCESS_TOKEN,
    }
    write_json(out / "manifest.json", manifest)
    for p in chunk_dir.glob("chunk_*.npz"):
        p.unlink()
    return ds


def validate(ds: Dataset, n_envs: int, n_steps: int, horizon: int, robot: Robot) -> None:
    """Raise ``ValueError`` naming the field if a data set's shapes disagree with its settings
    (``n_envs`` environments, ``n_steps`` steps, preview ``horizon``, the robot's ``nx`` and ``nu``)
    or a state, input or cost is not finite, before it is cached."""
    nx, nu = robot.nx, robot.nu
    want = {
        "x": (n_envs, n_steps, nx),
        "x_final": (n_envs, nx),
        "ref": (n_envs, n_steps, horizon + 1, 8),
        "obstacle": (n_envs, n_steps, 4),
        "tau": (n_envs, n_steps, nu),
        "cost": (n_envs, n_steps),
        "time": (n_steps,),
        "solve_ms": (n_steps,),
        "iters": (n_envs, n_steps),
    }
    for f, shape in want.items():
        if getattr(ds, f).shape != shape:
            raise ValueError(f"data set field {f!r} has shape {getattr(ds, f).shape}, expected {shape}")
    for f in ("x", "x_final", "tau", "cost"):
        a = getattr(ds, f)
        if not np.isfinite(a).all():
            row = int(np.nonzero(~np.isfinite(a.reshape(n_envs, -1)).all(axis=1))[0][0])
            raise ValueError(f"data set field {f!r} is not finite in environment row {row}")


def load(path: Path) -> Dataset:
    """Load a finished data set from its folder (``dataset.npz`` + ``manifest.json``)."""
    path = Path(path)
    if not (path / "dataset.npz").exists():
        raise FileNotFoundError(f"no dataset.npz in {path}")
    with np.load(path / "dataset.npz") as z:
        missing = [f for f in Dataset._fields if f not in z]
        if missing:
            raise ValueError(f"{path / 'dataset.npz'} lacks fields {missing}; regenerate it")
        return Dataset(**{f: z[f] for f in Dataset._fields})


def made_by_this_process(path: Path) -> bool:
    """Whether this process generated the data set in ``path`` (not one it found or waited for)."""
    return manifest(path).get("made_by") == PROCESS_TOKEN


def manifest(path: Path) -> dict:
    return json.loads((Path(path) / "manifest.json").read_text())


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for pkg in ("gpcjax", "jax", "jaxlib", "jaxopt", "optax", "numpy"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


def summary_metrics(ds: Dataset, seconds: float | None) -> dict[str, Any]:
    """The ``dataset.*`` keys of ``metrics.json``."""
    out = {
        "n_envs": int(ds.n_envs),
        "n_steps": int(ds.n_steps),
        "n_samples": int(ds.n_envs * ds.n_steps),
        "mpc_collisions": int(ds.collision.sum()),
        "mpc_tracking_rmse_mean": float(ds.tracking_rmse.mean()),
        "mpc_min_obstacle_distance": float(ds.min_obstacle_distance.min()),
    }
    if seconds is not None:
        out["seconds"] = float(seconds)
    return out
