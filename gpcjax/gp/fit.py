"""Learning the GP: standardisation, ML-II with optax (Adam or L-BFGS) in a jitted ``lax.scan``,
inducing-point initialisation, and the fitted multi-output model with its predictions.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import asdict, dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from gpcjax.gp import kernels
from gpcjax.gp import model as M

Array = jax.Array

KINDS = ("exact", "sgpr")


@dataclass(frozen=True)
class FitConfig:
    """How to fit (``conf/gp/*.yaml`` mirrors it).

    Attributes:
        kind: ``exact`` (Cholesky; up to a few thousand points) or ``sgpr`` (Titsias).
        kernel: one of :data:`gpcjax.gp.kernels.KERNELS` (default Matérn-5/2; the paper's is ``rbf``).
        n_inducing: m for ``sgpr``.
        learn_inducing: also optimise the inducing inputs (default; ``False`` leaves them where
            k-means put them).
        optimizer: ``lbfgs`` (optax.lbfgs with its zoom line search) or ``adam``.
        steps: optimiser steps. lr: Adam's step size. seed: subset / k-means seed.
        max_exact: an ``exact`` fit on more points raises (O(n³)).
        hyper_subset: ML-II runs on a seeded random subset of this many points (``None``: all);
            the final posterior (SGPR weights / exact Cholesky) always conditions on every point.
            One SGPR value-and-gradient on 28,800 points with m = 512 costs ~1.2 s here, so
            learning on all of them takes minutes; the subset keeps a fit near a minute.
        refine_steps: with a subset, this many further Adam steps of ML-II on every point,
            starting from the subset's optimum (0: none).
    """

    kind: str = "sgpr"
    kernel: str = "matern52"
    n_inducing: int = 512
    learn_inducing: bool = True
    optimizer: str = "adam"
    steps: int = 100
    lr: float = 0.05
    seed: int = 0
    max_exact: int = 5000
    hyper_subset: int | None = 6000
    refine_steps: int = 0


# the fit configuration is static metadata of a GPModel pytree (hashable, no leaves)
jax.tree_util.register_pytree_node(FitConfig, lambda c: ((), c), lambda c, _: c)


class Scaler(NamedTuple):
    """Per-column standardisation of inputs and outputs."""

    x_mean: Array
    x_std: Array
    y_mean: Array
    y_std: Array


class GPModel(NamedTuple):
    """A fitted zero-mean GP over ``o`` outputs (leading axis o on ``predictor`` leaves)."""

    config: FitConfig
    scaler: Scaler
    predictor: M.Predictor

    @property
    def input_dim(self) -> int:
        return int(self.scaler.x_mean.shape[0])

    @property
    def n_outputs(self) -> int:
        return int(self.scaler.y_mean.shape[0])


class FitReport(NamedTuple):
    objective: np.ndarray  # (steps+refine_steps+1, o): LML (or bound) per point per output, before each step + final
    seconds: float
    n_train: int  # points the posterior conditions on
    n_hyper: int  # points the hyperparameters were learnt on


def check_training_data(X: np.ndarray, Y: np.ndarray) -> None:
    """Raise ``ValueError`` naming rows with NaN/inf, or shape mismatches."""
    X, Y = np.asarray(X), np.asarray(Y)
    if X.ndim != 2 or Y.ndim != 2 or X.shape[0] != Y.shape[0]:
        raise ValueError(f"training data: X must be (n, d) and Y (n, o) with the same n; got {X.shape}, {Y.shape}")
    bad = ~(np.isfinite(X).all(axis=1) & np.isfinite(Y).all(axis=1))
    if bad.any():
        rows = np.nonzero(bad)[0]
        raise ValueError(f"training data: {rows.size} rows contain NaN or inf, e.g. rows {rows[:10].tolist()}")


def make_scaler(X: np.ndarray, Y: np.ndarray) -> Scaler:
    xs = X.std(axis=0)
    ys = Y.std(axis=0)
    return Scaler(
        x_mean=jnp.asarray(X.mean(axis=0)),
        x_std=jnp.asarray(np.where(xs > 1e-12, xs, 1.0)),
        y_mean=jnp.asarray(Y.mean(axis=0)),
        y_std=jnp.asarray(np.where(ys > 1e-12, ys, 1.0)),
    )


def kmeans(X: Array, m: int, seed: int, iters: int = 15) -> Array:
    """k-means centres (m, d) by Lloyd iterations from a random subset (empty clusters keep theirs)."""
    key = jax.random.PRNGKey(seed)
    C = X[jax.random.choice(key, X.shape[0], (m,), replace=False)]

    def body(C, _):
        d2 = jnp.sum(X**2, 1)[:, None] - 2 * X @ C.T + jnp.sum(C**2, 1)[None]
        a = jnp.argmin(d2, axis=1)
        onehot = jax.nn.one_hot(a, m, dtype=X.dtype)
        cnt = onehot.sum(0)
        newC = (onehot.T @ X) / jnp.maximum(cnt, 1.0)[:, None]
        return jnp.where(cnt[:, None] > 0, newC, C), None

    return jax.lax.scan(body, C, None, length=iters)[0]


def init_raw(d: int, n_outputs: int) -> M.RawParams:
    """Length scales √d (standardised inputs: unit-order scaled distances), unit signal variance,
    noise variance 0.1, α = 1; stacked over outputs."""
    one = M.unconstrain(jnp.full(d, np.sqrt(d)), 1.0, 0.1, 1.0)
    return jax.tree.map(lambda a: jnp.broadcast_to(a, (n_outputs, *a.shape)), one)


def objective(cfg: FitConfig, params, X: Array, y: Array) -> Array:
    """Negative LML (or SGPR bound) per point of ONE output ``y`` (n,). ``params = (raw, Z)``."""
    raw, Z = params
    if cfg.kind == "exact":
        return -M.exact_lml(cfg.kernel, raw, X, y) / X.shape[0]
    return -M.sgpr_elbo(cfg.kernel, raw, Z, X, y) / X.shape[0]


def _validate(cfg: FitConfig, n: int) -> None:
    kernels.get(cfg.kernel)
    if cfg.kind not in KINDS:
        raise ValueError(f"gp.kind: must be one of {list(KINDS)}, got {cfg.kind!r}")
    if cfg.optimizer not in ("lbfgs", "adam"):
        raise ValueError(f"gp.optimizer: must be 'lbfgs' or 'adam', got {cfg.optimizer!r}")
    if cfg.kind == "exact" and n > cfg.max_exact:
        raise ValueError(f"gp.kind=exact on {n} points exceeds gp.max_exact={cfg.max_exact} (O(n³)); use sgpr")
    if cfg.kind == "sgpr" and not 1 <= cfg.n_inducing <= n:
        raise ValueError(f"gp.n_inducing: must be in [1, {n}], got {cfg.n_inducing}")


def inducing_inputs(cfg: FitConfig, Xs: Array) -> Array:
    """The m initial inducing inputs (m, d) among the standardised rows ``Xs`` (n, d): k-means centres."""
    return jax.jit(kmeans, static_argnums=(1, 2))(Xs, cfg.n_inducing, cfg.seed)


def _optimise(cfg: FitConfig, params, X, y, steps: int, progress: bool, label: str = ""):
    """``steps`` optimiser steps for ONE output ``y`` (n,): jitted scans of up to 5 steps,
    a progress line after each. Outputs are fitted one after another by :func:`fit` (a ``vmap``
    of this loop over the two torques stalled XLA's CPU compiler at m = 512 here)."""
    learn_Z = cfg.learn_inducing and cfg.kind == "sgpr"

    def freeze(g):
        return (g[0], g[1] if learn_Z else jnp.zeros_like(g[1]))

    if cfg.optimizer == "adam":
        opt = optax.adam(cfg.lr)

        def step(carry, X, y):
            p, s = carry
            v, g = jax.value_and_grad(lambda q: objective(cfg, q, X, y))(p)
            u, s = opt.update(freeze(g), s, p)
            return (optax.apply_updates(p, u), s), v
    else:
        opt = optax.lbfgs()

        def step(carry, X, y):
            p, s = carry
            loss = lambda q: objective(cfg, q, X, y)  # noqa: E731
            v, g = optax.value_and_grad_from_state(loss)(p, state=s)
            g = freeze(g)
            u, s = opt.update(g, s, p, value=v, grad=g, value_fn=loss)
            return (optax.apply_updates(p, u), s), v

    # scans of 5 steps: the first fit (100 or 150 steps) and the refits (25, 50) share one compiled program
    chunk = next(c for c in (5, 2, 1) if steps % c == 0)
    run = _runner(step, chunk)
    carry = (params, opt.init(params))
    hist: list[float] = []  # objective before each step, then the final one
    t0 = time.perf_counter()
    while len(hist) < steps:
        carry, vals = run(carry, X, y)
        hist.extend(np.asarray(vals).tolist())
        if progress:
            el, done = time.perf_counter() - t0, len(hist)
            print(
                f"[gpcjax gp]{label} step {done}/{steps} on {X.shape[0]} points: objective/n = {-hist[-1]:.5f} "
                f"({el:.1f} s, ETA {el / done * (steps - done):.0f} s)",
                flush=True,
            )
    hist.append(float(_final_objective(cfg, carry[0], X, y)))
    return carry[0], np.asarray(hist)


def _runner(step, chunk: int):
    # the data go in as arguments: closed-over arrays would become compile-time constants
    @jax.jit
    def run(carry, X, y):
        return jax.lax.scan(lambda c, _: step(c, X, y), carry, None, length=chunk)

    return run


@partial(jax.jit, static_argnums=0)
def _final_objective(cfg, params, X, y):
    return objective(cfg, params, X, y)


def fit(
    X: np.ndarray,
    Y: np.ndarray,
    cfg: FitConfig = FitConfig(),
    progress: bool = True,
    init: M.RawParams | None = None,
) -> tuple[GPModel, FitReport]:
    """Fit an independent GP per output column of ``Y`` (n, o) on inputs ``X`` (n, d).

    ``init``: hyperparameters to start ML-II from (``RawParams`` stacked over the o outputs,
    e.g. ``previous_model.predictor.raw`` — their standardised units change slightly with the
    data's scaler); default :func:`init_raw`.
    """
    check_training_data(X, Y)
    _validate(cfg, X.shape[0])
    t0 = time.perf_counter()
    sc = make_scaler(np.asarray(X), np.asarray(Y))
    Xs = (jnp.asarray(X) - sc.x_mean) / sc.x_std
    Ys = (jnp.asarray(Y) - sc.y_mean) / sc.y_std
    d, o = Xs.shape[1], Ys.shape[1]
    if cfg.kind == "sgpr":
        Z = inducing_inputs(cfg, Xs)
    else:
        Z = jnp.zeros((0, d))
    n = Xs.shape[0]
    Xh, Yh = Xs, Ys
    subset = cfg.hyper_subset is not None and cfg.hyper_subset < n
    if subset:
        sub = np.random.default_rng(cfg.seed).choice(n, cfg.hyper_subset, replace=False)
        Xh, Yh = Xs[sub], Ys[sub]
    raw_init = init_raw(d, o) if init is None else init
    if jax.tree.leaves(raw_init)[0].shape[0] != o or raw_init.lengthscale.shape[-1] != d:
        raise ValueError(f"fit: init hyperparameters for {raw_init.lengthscale.shape} (o, d), data has ({o}, {d})")
    preds, hists = [], []
    for j in range(o):  # an independent GP per output, each with its own hyperparameters
        raw0 = jax.tree.map(lambda a: a[j], raw_init)
        params, hist = _optimise(cfg, (raw0, Z), Xh, Yh[:, j], cfg.steps, progress, f" output {j}")
        if subset and cfg.refine_steps > 0:
            refine = dataclasses.replace(cfg, optimizer="adam")
            params, h2 = _optimise(refine, params, Xs, Ys[:, j], cfg.refine_steps, progress, f" output {j} (all)")
            hist = np.concatenate([hist[:-1], h2])
        preds.append(_predictor(cfg, *params, Xs, Ys[:, j]))
        hists.append(hist)
    hist = np.stack(hists, axis=1)
    pred = jax.tree.map(lambda *a: jnp.stack(a), *preds)
    jax.block_until_ready(pred)
    secs = time.perf_counter() - t0
    if progress:
        print(
            f"[gpcjax gp] {cfg.kind}/{cfg.kernel} on {X.shape[0]} points: final objective/n per output = "
            f"{np.array2string(-hist[-1], precision=5)}, {secs:.1f} s",
            flush=True,
        )
    n_hyper = cfg.hyper_subset if subset and cfg.refine_steps == 0 else n
    report = FitReport(objective=-hist, seconds=secs, n_train=n, n_hyper=n_hyper)
    return GPModel(config=cfg, scaler=sc, predictor=pred), report


@partial(jax.jit, static_argnums=0)
def _predictor(cfg: FitConfig, raw, Z, X, y) -> M.Predictor:
    if cfg.kind == "exact":
        return M.exact_predictor(cfg.kernel, raw, X, y)
    return M.sgpr_predictor(cfg.kernel, raw, Z, X, y)


def predict_point(model: GPModel, x: Array) -> tuple[Array, Array, Array]:
    """(mean (o,), latent var (o,), var with noise (o,)) at one raw input ``x`` (d,), raw units."""
    sc = model.scaler
    xs = (x - sc.x_mean) / sc.x_std
    m, v, vn = jax.vmap(lambda p: M.predict_one(model.config.kernel, p, xs))(model.predictor)
    return m * sc.y_std + sc.y_mean, v * sc.y_std**2, vn * sc.y_std**2


def predict(model: GPModel, X: Array) -> tuple[Array, Array, Array]:
    """Batched :func:`predict_point`: each of the three (n, o). A wrong input width raises with both shapes."""
    X = jnp.asarray(X)
    if X.ndim != 2 or X.shape[1] != model.input_dim:
        raise ValueError(f"GP expects inputs (n, {model.input_dim}); got {tuple(X.shape)}")
    return _predict_batch(model, X)


@jax.jit
def _predict_batch(model: GPModel, X: Array):
    return jax.vmap(lambda x: predict_point(model, x))(X)


def with_output_gain(model: GPModel, gain: float) -> GPModel:
    """The same GP with its outputs scaled by ``gain`` > 0: mean ``gain · μ``, variances
    ``gain² σ²`` (the output standardisation ``y_mean``, ``y_std`` times ``gain``), so every
    controller, checkpoint and export built from it applies the gain. ``gain = 1``: ``model``."""
    if not (np.isfinite(gain) and gain > 0):
        raise ValueError(f"output gain: must be a finite number > 0, got {gain!r}")
    if gain == 1.0:
        return model
    sc = model.scaler
    return model._replace(scaler=sc._replace(y_mean=sc.y_mean * gain, y_std=sc.y_std * gain))


def inducing_raw(model: GPModel) -> np.ndarray:
    """The inducing inputs (o, m, d) of an ``sgpr`` model in raw input units."""
    if model.config.kind != "sgpr":
        raise ValueError(f"inducing_raw: a {model.config.kind!r} model has no inducing inputs")
    sc = model.scaler
    return np.asarray(model.predictor.support * sc.x_std + sc.x_mean)


def hyperparameters(model: GPModel) -> dict[str, np.ndarray]:
    """Constrained hyperparameters per output (standardised units)."""
    kp, noise = jax.vmap(M.constrain)(model.predictor.raw)
    return {
        "lengthscale": np.asarray(kp.lengthscale),
        "variance": np.asarray(kp.variance),
        "noise": np.asarray(noise),
        "alpha": np.asarray(kp.alpha),
    }


def config_dict(cfg: FitConfig) -> dict:
    return asdict(cfg)
