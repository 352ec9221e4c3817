"""The GPC as one deployable object: features + GP + torque bound, fast to query, saved as a unit.

A :class:`Controller` holds everything a decision needs, precomputed once from a fitted
:class:`~gpcjax.gp.fit.GPModel`:

* per output ``o``, the ARD metric folded into the raw (unstandardised) feature units: with
  ``s`` the inputs' standardisation scale and ``ℓ`` the length scales on the standardised inputs,
  ``q = 1/(ℓ² s²)`` (o, d), the support points in raw units ``c`` and ``Zq = q ⊙ c`` stacked over
  the outputs into one (o·m, d) matrix, with ``zq = Σ q c²`` (o, m). The scaled squared distance
  of both torques' kernel vectors at one raw feature vector ``f`` is then one matrix–vector
  product, ``r² = zq + q·f² − 2 Zq f``, and ``k = κ(r²)`` (the profile of ``gpcjax.gp.kernels``):
  no standardisation of ``f`` per decision (measured on this 2-core CPU, old and new side by
  side in one process: 1.1 µs of a 13.7 µs prediction). Its rounding grows with an input's ``|x_mean / x_std|``
  (:data:`MAX_OFFSET` is the largest taken; the default features' is 13);
* the weights ``w`` (mean ``μ = kᵀw``, the predictor of ``gpcjax.gp.model``) and the
  variance term ``kᵀ W k`` in one of three forms (``variance``):

  - ``"exact"``: ``W`` (o, m, m) in float64 — the reference;
  - ``"float32"``: ``kᵀ W k = |Vᵀ k|²`` with the full factor ``V`` (o, m, m), ``W = V Vᵀ``, and
    ``k`` in float32 (half the memory traffic). The factor, not ``W`` itself: ``W``'s entries are as
    large as ``K_uu⁻¹``'s and the float32 quadratic form in them cancels catastrophically
    (measured: predictive std off by up to 47× its value), while ``|Vᵀ k|²`` sums squares;
  - ``"lowrank"``: ``W ≈ V Vᵀ`` with ``V`` (o, m, r): ``W`` restricted to the ``r`` directions
    that the kernel vectors at the support points occupy most (:func:`_lowrank_factor`; its
    error on held-out data: :func:`variance_error`);

* the :class:`~gpcjax.features.FeatureSpec` and ``tau_max`` as static fields, so a controller
  cannot be run with the wrong features, and a restored checkpoint is a working controller.

:func:`decide` is the policy step (features → mean → clipped torque, and the variance only when
asked for); :func:`compile_decide` compiles it for one controller, the call a control loop
makes; :func:`export_npz` writes the same arrays for the numpy-only runtime
(:mod:`gpcjax.runtime`).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gpcjax import features
from gpcjax.gp import kernels
from gpcjax.gp import model as M
from gpcjax.gp.fit import GPModel
from gpcjax.runio import atomic_write_bytes
from gpcjax.runtime import NPZ_FORMAT

Array = jax.Array

VARIANCE_PATHS = ("exact", "float32", "lowrank")
# largest |x_mean / x_std| of an input the raw-unit kernel distance takes: its rounding in r² is
# ~offset² × 1e-16 (measured: torque error 2.5e-11 N·m at 1e3, 3e-5 at 1e6; the default features: 13)
MAX_OFFSET = 1e4


@dataclasses.dataclass(frozen=True)
class Controller:
    """A deployable GPC (a pytree; the last four fields are static).

    Attributes:
        x_mean, x_std: (d,) input standardisation (the GP's; the decision does not use them).
        y_mean, y_std: (o,) output standardisation.
        inv_ls: (o, d) inverse ARD length scales 1/ℓ on the standardised inputs.
        qd: (o, d) the ARD metric in raw feature units, 1/(ℓ² x_std²).
        Zq: (o·m, d) the support points in raw units times ``qd``, output-major. zq: (o, m) their
        squared ``qd``-norms. w: (o, m) mean weights.
        prior: (o,) kernel variance σ_f². noise: (o,) noise variance σ². alpha: (o,) RQ shape.
        Wv: the variance term: (o, m, m) ``W`` in float64 (``exact``), or ``V`` with
            ``W ≈ V Vᵀ``: (o, m, m) in float32 (``float32``), (o, m, r) (``lowrank``).
        spec: the features. tau_max: the torque bound. kernel: the kernel name.
        variance: one of :data:`VARIANCE_PATHS`.
    """

    x_mean: Array
    x_std: Array
    y_mean: Array
    y_std: Array
    inv_ls: Array
    qd: Array
    Zq: Array
    zq: Array
    w: Array
    prior: Array
    noise: Array
    alpha: Array
    Wv: Array
    spec: features.FeatureSpec
    tau_max: float
    kernel: str
    variance: str

    @property
    def input_dim(self) -> int:
        return int(self.x_mean.shape[0])

    @property
    def n_support(self) -> int:
        return int(self.zq.shape[1])


_META = ["spec", "tau_max", "kernel", "variance"]
_DATA = [f.name for f in dataclasses.fields(Controller) if f.name not in _META]
jax.tree_util.register_dataclass(Controller, data_fields=_DATA, meta_fields=_META)


def from_model(
    model: GPModel, spec: features.FeatureSpec, tau_max: float, variance: str = "exact", rank: int = 32
) -> Controller:
    """Precompute a :class:`Controller` from a fitted GP (any kind, any kernel).

    ``rank``: directions kept for ``variance="lowrank"`` (capped at m; :func:`_lowrank_factor`).
    """
    features.validate(spec)
    if variance not in VARIANCE_PATHS:
        raise ValueError(f"controller variance: must be one of {list(VARIANCE_PATHS)}, got {variance!r}")
    if model.input_dim != spec.dim:
        raise ValueError(f"GP input dimension {model.input_dim} does not match features of dimension {spec.dim}")
    if not tau_max > 0:
        raise ValueError(f"tau_max: must be > 0, got {tau_max}")
    kernels.profile(model.config.kernel)  # names the choices for an unknown kernel
    p = model.predictor
    kp, noise = jax.vmap(M.constrain)(p.raw)
    sc = model.scaler
    x_mean, x_std = np.asarray(sc.x_mean), np.asarray(sc.x_std)
    offset = np.abs(x_mean) / x_std
    if offset.max() > MAX_OFFSET:  # the raw-unit r² would lose ~offset² × 1e-16 to rounding
        j = int(offset.argmax())
        raise ValueError(
            f"controller: GP input {j} has mean {x_mean[j]:.6g} = {offset[j]:.3g} × its std {x_std[j]:.3g}; the "
            f"raw-unit kernel distance needs |mean / std| <= {MAX_OFFSET:g} (centre that feature)"
        )
    inv_ls = 1.0 / np.asarray(kp.lengthscale)  # (o, d), standardised units
    qd = (inv_ls / x_std) ** 2  # (o, d), raw units
    C = np.asarray(p.support) * x_std + x_mean  # (o, m, d) support points in raw units
    Zq = (C * qd[:, None, :]).reshape(-1, C.shape[-1])
    zq = np.sum(C * C * qd[:, None, :], axis=-1)
    W = np.asarray(p.W)
    if variance == "exact":
        Wv = jnp.asarray(W)
    elif variance == "float32":
        Wv = jnp.asarray(_lowrank_factor(model, kp, W, W.shape[1]), dtype=jnp.float32)
    else:
        Wv = jnp.asarray(_lowrank_factor(model, kp, W, rank))
    return Controller(
        x_mean=jnp.asarray(x_mean),
        x_std=jnp.asarray(x_std),
        y_mean=jnp.asarray(sc.y_mean),
        y_std=jnp.asarray(sc.y_std),
        inv_ls=jnp.asarray(inv_ls),
        qd=jnp.asarray(qd),
        Zq=jnp.asarray(Zq),
        zq=jnp.asarray(zq),
        w=jnp.asarray(p.w),
        prior=jnp.asarray(kp.variance),
        noise=jnp.asarray(noise),
        alpha=jnp.asarray(kp.alpha),
        Wv=Wv,
        spec=spec,
        tau_max=float(tau_max),
        kernel=model.config.kernel,
        variance=variance,
    )


def _lowrank_factor(model: GPModel, kp: kernels.KernelParams, W: np.ndarray, rank: int) -> np.ndarray:
    """``V`` (o, m, r) with ``W ≈ V Vᵀ`` where kernel vectors live.

    ``W = R Rᵀ`` (its eigenpairs, negative rounding clipped); ``V = R P`` with ``P`` (m, r) the
    ``r`` leading principal directions of ``{Rᵀ k(z)}`` over the support points ``z`` (k-means
    centres of the training inputs, so a stand-in for the data). ``V Vᵀ = R P Pᵀ Rᵀ ≤ W``: the
    variance is only ever overestimated, and ``r = m`` is exact. The plain ``r`` largest
    eigenpairs of ``W`` would be the wrong ones: they are ``K_uu⁻¹``'s near-null directions, which
    no kernel vector reaches (measured on the default run's controller, held-out states, r = 32:
    median relative std error 199 % that way, 2.5 % this way; ``benchmarks/gpc.py``).
    """
    r = min(int(rank), W.shape[1])
    if r < 1:
        raise ValueError(f"controller rank: must be >= 1, got {rank}")
    lam, U = np.linalg.eigh(0.5 * (W + np.swapaxes(W, 1, 2)))  # ascending, per output
    R = U * np.sqrt(np.maximum(lam, 0.0))[:, None, :]
    if r == W.shape[1]:  # every direction: any orthonormal P gives R P Pᵀ Rᵀ = W
        return R
    Z = np.asarray(model.predictor.support)  # (o, m, d), standardised
    V = []
    for j in range(W.shape[0]):
        kp_j = jax.tree.map(lambda a: a[j], kp)
        T = np.asarray(kernels.gram(model.config.kernel, kp_j, jnp.asarray(Z[j]), jnp.asarray(Z[j]))) @ R[j]
        _, P = np.linalg.eigh(T.T @ T)  # ascending
        V.append(R[j] @ P[:, -r:])
    return np.stack(V)


def kernel_vector(c: Controller, f: Array) -> Array:
    """``k(x)`` (o, m) at one raw feature vector ``f`` (d,), in the precision of the support points
    ``c.Zq`` (float64; float32 after :func:`with_float32_mean`)."""
    o, m = c.zq.shape
    f = f.astype(c.Zq.dtype)
    r2 = jnp.maximum(c.zq + (c.qd @ (f * f))[:, None] - 2.0 * (c.Zq @ f).reshape(o, m), 0.0)
    prof = kernels.profile(c.kernel)
    prior, alpha = c.prior.astype(r2.dtype), c.alpha.astype(r2.dtype)
    return jax.vmap(lambda v, al, r: prof(kernels.KernelParams(None, v, al), r))(prior, alpha, r2)


def with_float32_mean(c: Controller) -> Controller:
    """``c`` with its kernel vector and mean ``kᵀw`` computed in float32 (``Zq``, ``zq``, ``qd``, ``w``
    stored so): half the memory the decision reads, for a deployment that accepts a torque error of
    float32 rounding (measured by ``benchmarks/gpc.py`` against ``c`` on held-out states). An
    approximate path: the pipeline's closed loops use ``c`` itself. The variance path is ``c``'s,
    fed the float32 kernel vector. Not exported to the numpy runtime (:func:`export_npz`)."""
    f32 = {k: jnp.asarray(getattr(c, k), dtype=jnp.float32) for k in ("Zq", "zq", "qd", "w")}
    return dataclasses.replace(c, **f32)


def _quad(c: Controller, k: Array) -> Array:
    """``kᵀ W k`` per output (o,) by the configured variance path."""
    if c.variance == "exact":
        return jnp.einsum("om,omn,on->o", k, c.Wv, k)
    # float32, lowrank: W ≈ V Vᵀ, kᵀ W k = |Vᵀ k|² in V's precision
    return jnp.sum(jnp.einsum("omr,om->or", c.Wv, k.astype(c.Wv.dtype)) ** 2, axis=-1).astype(k.dtype)


def predict(c: Controller, f: Array, with_variance: bool = True) -> tuple[Array, Array | None]:
    """Mean torque (o,) before clipping and, if asked, the predictive variance with noise (o,),
    in N·m and (N·m)², at one raw feature vector ``f`` (d,)."""
    k = kernel_vector(c, f)
    mean = jnp.sum(k * c.w, axis=-1).astype(f.dtype)
    mean = mean * c.y_std + c.y_mean
    if not with_variance:
        return mean, None
    var = jnp.maximum(c.prior - _quad(c, k), 0.0) + c.noise
    return mean, var * c.y_std**2


def decide(c: Controller, x: Array, ref_rows: Array, obstacle: Array, with_variance: bool = True):
    """One GPC decision: ``(u (nu,), variance (nu,) or None)`` from the robot state ``x`` (nx,),
    the reference rows from now on ``ref_rows`` (P+1, 8) and the obstacle state (4,)."""
    f = features.features(c.spec, x, ref_rows, obstacle)
    mean, var = predict(c, f, with_variance)
    return jnp.clip(mean, -c.tau_max, c.tau_max), var


def compile_decide(
    c: Controller,
    with_variance: bool = True,
    ref_rows: int | None = None,
    packed: bool = False,
    safety: Callable[[Array, Array, Array], Array] | None = None,
):
    """:func:`decide` of this one controller compiled ahead of time, for a control loop:
    ``f(x (nx,), ref_rows (R, 8), obstacle (4,)) -> (u (nu,), variance (nu,) or None)``, or with
    ``packed`` ``f(obs (nx + 8 R + 4,))`` on :func:`pack_observation`'s one flat array (one
    argument to transfer and check per call instead of three).

    The controller's arrays are constants of the compiled program, so a call passes three arrays
    and nothing else: no pytree of the controller flattened per call (measured on this 2-core
    CPU: ~20 µs of a 45 µs decision when the controller is an argument; ``benchmarks/gpc.py``).
    ``ref_rows``: rows R of the reference the caller passes (default: the features' preview + 1).
    ``safety``: a torque filter ``(x, obstacle, tau) -> tau`` compiled into the same call (e.g.
    :func:`gpcjax.barrier.torque_filter`).
    """
    R = c.spec.max_preview + 1 if ref_rows is None else int(ref_rows)
    if R < c.spec.max_preview + 1:
        raise ValueError(f"compile_decide: ref_rows={R} < the features' preview + 1 = {c.spec.max_preview + 1}")
    dtype = jax.tree.leaves(c)[0].dtype

    def run(x, ref, ob):
        tau, var = decide(c, x, ref, ob, with_variance)
        return (tau if safety is None else safety(x, ob, tau)), var

    if packed:
        # the three parts materialised as the unpacked call's arguments are: without the barrier XLA fused the
        # slices into the features and those into the kernel vector, recomputing the barrier features per
        # kernel entry (d = 45: 252 against 60 µs unpacked on this 2-core CPU)
        nx = c.spec.nx
        f = jax.jit(lambda obs: run(*jax.lax.optimization_barrier(unpack_observation(obs, R, nx))))
        return f.lower(jax.ShapeDtypeStruct((packed_size(R, nx),), dtype)).compile()
    shapes = [jax.ShapeDtypeStruct(s, dtype) for s in ((c.spec.nx,), (R, 8), (4,))]
    return jax.jit(run).lower(*shapes).compile()


def packed_size(ref_rows: int, nx: int = 10) -> int:
    """Length of :func:`pack_observation`'s array for ``ref_rows`` reference rows and state size ``nx``."""
    return int(nx) + 8 * int(ref_rows) + 4


def pack_observation(x, ref_rows, obstacle) -> np.ndarray:
    """The robot state (nx,), the reference rows (R, 8) and the obstacle state (4,) as one flat
    float64 array (nx + 8 R + 4,), the argument of ``compile_decide(..., packed=True)``."""
    x, ref_rows, obstacle = (np.asarray(a, dtype=np.float64) for a in (x, ref_rows, obstacle))
    if x.ndim != 1 or ref_rows.ndim != 2 or ref_rows.shape[1] != 8 or obstacle.shape != (4,):
        raise ValueError(
            f"pack_observation: want x (nx,), ref_rows (R, 8), obstacle (4,); got {x.shape}, "
            f"{ref_rows.shape}, {obstacle.shape}"
        )
    return np.concatenate([x, ref_rows.ravel(), obstacle])


def unpack_observation(obs: Array, ref_rows: int, nx: int = 10) -> tuple[Array, Array, Array]:
    """Inverse of :func:`pack_observation`: ``(x (nx,), ref_rows (R, 8), obstacle (4,))``."""
    R = int(ref_rows)
    return obs[:nx], obs[nx : nx + 8 * R].reshape(R, 8), obs[nx + 8 * R :]


@jax.jit
def predict_batch(c: Controller, F: Array) -> tuple[Array, Array]:
    """:func:`predict` over rows of ``F`` (n, d): means and variances, each (n, o)."""
    return jax.vmap(lambda f: predict(c, f))(F)


def variance_error(approx: Controller, exact: Controller, F: Array) -> dict[str, float]:
    """Largest and median absolute error of ``approx``'s predictive standard deviation against
    ``exact``'s over the feature rows ``F`` (n, d), in N·m, and the largest relative to exact."""
    _, va = predict_batch(approx, jnp.asarray(F))
    _, ve = predict_batch(exact, jnp.asarray(F))
    sa, se = np.sqrt(np.asarray(va)), np.sqrt(np.asarray(ve))
    err = np.abs(sa - se)
    return {
        "std_err_max": float(err.max()),
        "std_err_median": float(np.median(err)),
        "std_err_rel_max": float((err / se).max()),
    }


# --------------------------------------------------------------------------- saving


def metadata(c: Controller) -> dict[str, Any]:
    """The static half of a controller as plain JSON values."""
    return {"features": c.spec._asdict(), "tau_max": c.tau_max, "kernel": c.kernel, "variance": c.variance}


def save(model: GPModel, c: Controller, path: Path, extra: dict | None = None) -> Path:
    """Checkpoint (orbax, through :func:`gpcjax.gp.checkpoint.save`) the GP that ``c`` was built
    from, with ``c``'s features, bound and variance path; :func:`restore` rebuilds ``c``."""
    from gpcjax.gp import checkpoint

    return checkpoint.save(model, path, metadata={"controller": metadata(c), **(extra or {})})


def restore(path: Path, rank: int = 32, variance: str | None = None) -> tuple[Controller, GPModel, dict]:
    """A working controller from a checkpoint written by :func:`save`: ``(controller, GP, config)``.
    ``variance`` overrides the saved variance path."""
    from gpcjax.gp import checkpoint

    model, cfg = checkpoint.restore(path)
    meta = cfg["metadata"].get("controller")
    if meta is None:
        raise checkpoint.CheckpointError(f"{path}: a GP checkpoint without controller metadata (features, tau_max)")
    f = meta["features"]
    spec = features.FeatureSpec.from_dict(f)
    if model.input_dim != spec.dim:
        raise checkpoint.CheckpointError(
            f"{path}: GP input dimension {model.input_dim} != feature dimension {spec.dim}"
        )
    c = from_model(model, spec, meta["tau_max"], variance or meta["variance"], rank)
    return c, model, cfg


def export_npz(c: Controller, path: Path) -> Path:
    """Write ``c`` to one ``.npz`` for :mod:`gpcjax.runtime` (numpy only; written atomically)."""
    import io

    if c.Zq.dtype != np.float64:
        raise ValueError(
            "export_npz: the numpy runtime evaluates the float64 controller; export it, not its float32 mean"
        )

    arrays = {k: np.asarray(getattr(c, k)) for k in _DATA if getattr(c, k) is not None}
    arrays["meta"] = np.array(json.dumps({"format": NPZ_FORMAT, **metadata(c)}))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return atomic_write_bytes(Path(path), buf.getvalue())
