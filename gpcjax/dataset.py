"""The GPC training set: closed-loop MPC decisions in every environment.

:func:`generate` runs all environments' MPC closed loops through the one simulator as one
jitted ``vmap`` (sharded over every JAX device along the environment axis), in time chunks:
each chunk is written atomically with the closed-loop carry at its end, so an interrupted run
resumes from the last finished chunk. A finished data set lives in ``<cache>/<key>/`` where
``key`` hashes everything that determines it (robot, scenario, cost, MPC settings,
environments): a later run asking for the same settings loads it instead of regenerating.

Per step it stores the raw ingredients of the GP features (robot state, the reference rows
``t … t+N``, obstacle state), the label (applied torques), the running cost, the solver's
iterations / converged / fallback flags and the solve time (the chunk's wall time per step,
for the whole batch, compile time excluded). :func:`training_arrays` turns them into ``(X, Y)`` for either frame.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gpcjax import dynamics, features, mpc, scenarios, sim
from gpcjax.cost import CostParams
from gpcjax.runio import atomic_write_bytes, file_lock, write_json

FORMAT_VERSION = 1


@dataclasses.dataclass(frozen=True)
class DatasetSpec:
    """Everything that determines a data set."""

    robot: dynamics.DDMRParams
    scenario: scenarios.ScenarioParams
    cost: CostParams
    mpc: mpc.MPCParams
    envs: tuple[int, ...] | None = None
    modified_seed: int | None = None

    def as_dict(self) -> dict:
        sc = dataclasses.asdict(self.scenario)
        sc["trajectory_overrides"] = [dataclasses.asdict(t) for t in self.scenario.trajectory_overrides]
        return {
            "format": FORMAT_VERSION,
            "robot": self.robot._asdict(),
            "scenario": sc,
            "cost": self.cost._asdict(),
            "mpc": self.mpc._asdict(),
            "envs": None if self.envs is None else list(self.envs),
            "modified_seed": self.modified_seed,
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
        x: (E, T, 10) robot state when the decision was made. x_final: (E, 10).
        ref: (E, T, N+1, 8) reference rows t … t+N. obstacle: (E, T, 4).
        tau: (E, T, 2) applied torques (the labels u_t). cost: (E, T) running cost C(x_t).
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
    """The MPC's closed-loop states (T+1, 10) of row ``r``, the final state included."""
    return np.concatenate([ds.x[r], ds.x_final[r][None]])


def training_arrays(
    ds: Dataset, spec: features.FeatureSpec, envs: Sequence[int] | None = None, steps: slice | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(X (n, d), Y (n, 2))`` for environments ``envs`` (rows of ``ds``; default all) and time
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
    Y = ds.tau[rows, sl].reshape(-1, 2)
    return X, Y


# --------------------------------------------------------------------------- sharding


def shard_envs(tree: Any) -> Any:
    """Place a pytree with leading environment axis across all devices (``jax.sharding``).

    With one device, or a batch not divisible by the device count, it stays where it is.
    """
    devs = jax.devices()
    n = len(devs)
    leaves = jax.tree.leaves(tree)
    if n == 1 or not leaves or leaves[0].shape[0] % n:
        return tree
    mesh = jax.sharding.Mesh(np.array(devs), ("env",))
    shard = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("env"))
    return jax.device_put(tree, shard)


# --------------------------------------------------------------------------- chunk I/O


def _save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def _flatten(prefix: str, tree: Any) -> dict[str, np.ndarray]:
    leaves = jax.tree.leaves(tree)
    return {f"{prefix}{i}": np.asarray(a) for i, a in enumerate(leaves)}


def _unflatten(prefix: str, like: Any, arrays: dict) -> Any:
    treedef = jax.tree.structure(like)
    n = treedef.num_leaves
    return jax.tree.unflatten(treedef, [jnp.asarray(arrays[f"{prefix}{i}"]) for i in range(n)])


def _log(msg: str) -> None:
    print(f"[gpcjax dataset {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def generate(
    spec: DatasetSpec, cache_root: Path, chunk_steps: int = 50, progress: bool = True, stop_after: int | None = None
) -> Dataset:
    """Generate (or load) the MPC data set of ``spec`` under ``cache_root/<spec.key>/``.

    ``stop_after`` (chunks) ends early after writing that many new chunks (for resume tests);
    it then returns ``None``.
    """
    mpc.validate(spec.mpc)
    out = Path(cache_root) / spec.key
    final_path = out / "dataset.npz"
    with file_lock(Path(cache_root) / f".{spec.key}.lock"):  # parallel sweep jobs: one generates
        if final_path.exists() and (out / "manifest.json").exists():
            if progress:
                _log(f"reusing {out}")
            return load(out)
        envs = spec.make_envs()
        return _generate(spec, envs, out, chunk_steps, progress, stop_after)


def _generate(spec, envs, out, chunk_steps, progress, stop_after):
    scenarios.check_finite(envs)
    final_path = out / "dataset.npz"
    spm = spec.sim_params()
    policy = mpc.mpc_policy(spec.mpc)
    params = (spec.robot, spec.cost)
    T = spm.n_steps
    bounds = [(a, min(a + chunk_steps, T)) for a in range(0, T, chunk_steps)]
    chunk_dir = out / "chunks"
    chunk_dir.mkdir(parents=True, exist_ok=True)
    write_json(out / "spec.json", spec.as_dict())

    t_wall = time.perf_counter()
    envs_d = shard_envs(envs)
    carry = sim.init_carry(policy, params, envs_d, spm)
    template_rows = None
    chunks: list[dict] = []
    t_start = time.perf_counter()
    new_chunks, resumed = 0, 0
    compute_s = compile_s = 0.0
    compiled: dict[int, Any] = {}
    for ci, (a, b) in enumerate(bounds):
        path = chunk_dir / f"chunk_{ci:04d}.npz"
        if path.exists():
            with np.load(path) as z:
                arrays = dict(z)
            carry = shard_envs(_unflatten("carry_", carry, arrays))
            chunks.append(arrays)
            resumed += 1
            continue
        carry = shard_envs(carry)  # the compiled chunk expects env-sharded inputs
        if b - a not in compiled:  # ahead-of-time compile, timed apart from the solves
            t0 = time.perf_counter()
            compiled[b - a] = sim.rollout_chunk.lower(
                policy, params, envs_d, spec.robot, spec.cost, spm, carry, b - a
            ).compile()
            compile_s += time.perf_counter() - t0
        t0 = time.perf_counter()
        carry, rows = compiled[b - a](params, envs_d, spec.robot, spec.cost, carry)
        jax.block_until_ready(rows)
        el = time.perf_counter() - t0
        compute_s += el
        template_rows = rows
        arrays = {
            **_flatten("rows_", rows),
            **_flatten("carry_", carry),
            "solve_ms": np.full(b - a, 1000.0 * el / (b - a)),
        }
        _save_npz(path, arrays)
        chunks.append(arrays)
        new_chunks += 1
        if progress:
            done = b
            rate = (done - bounds[resumed][0]) / max(time.perf_counter() - t_start, 1e-9)
            eta = (T - done) / max(rate, 1e-9)
            _log(
                f"steps {done}/{T} ({100 * done / T:.0f}%), {rate:.1f} steps/s for {envs.n_envs} envs, "
                f"ETA {eta:.0f} s" + (f" (resumed {resumed} chunks)" if resumed and ci == resumed else "")
            )
        if stop_after is not None and new_chunks >= stop_after:
            return None
    if template_rows is None:  # everything resumed: build a template to unflatten into
        _, template_rows = jax.eval_shape(
            lambda c: sim.rollout_chunk(policy, params, envs_d, spec.robot, spec.cost, spm, c, 1), carry
        )
    row_list = [_unflatten("rows_", template_rows, c) for c in chunks]
    rec = sim.concat_chunks(row_list, carry, envs, spec.cost)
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
    _save_npz(final_path, ds._asdict())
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
    }
    write_json(out / "manifest.json", manifest)
    for p in chunk_dir.glob("chunk_*.npz"):
        p.unlink()
    return ds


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
