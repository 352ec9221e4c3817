"""Is the sparse GP's capacity, or its hyperparameters, what keeps the GPC from imitating the MPC?

``python benchmarks/capacity.py RUN_DIR [--m 512,1024,2048] [--sod 1500] [--sod-steps 50] [--exact-all]``

``RUN_DIR``: a finished ``python -m gpcjax`` run (its ``gp_checkpoint``: the env split's final
model, its training rows and features). On the MPC data of the run's training environments (no
DAgger states) it rebuilds the SGPR posterior

1. with the run's own hyperparameters and ``m`` inducing inputs (k-means, as the fit places
   them) for each ``--m``: more basis functions, the same ML-II;
2. with hyperparameters from an exact GP's ML-II on ``--sod`` random training states ("subset of
   data": no sparse approximation in the objective, so no noise inflated to cover it), for each
   ``--m``;
3. with ``--exact-all``: the *exact* GP posterior mean with those exact-GP hyperparameters,
   conditioned on every training state (no inducing inputs at all: the n × n Cholesky, minutes
   and 2 n² doubles of memory at n = 28,800). If even this GPC collides in its own training
   environments, neither capacity nor hyperparameters are what it lacks.

For each it reports the learnt noise, the held-out torque RMSE on tracking and encounter states
(obstacle within 1.5 m), and the GPC alone in closed loop on the training environments (in
sample) and on the held-out ones: median / p90 GPC/MPC total-cost ratio and collisions. Writes
``benchmarks/results/capacity.md``. Nothing here is chosen on the held-out environments; they are
reported beside the in-sample loops.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg as sla
from imitation import gpc_alone, load_run, near_rows
from threadpoolctl import threadpool_limits

import gpcjax  # noqa: F401  (float64)
from gpcjax import controller, dataset
from gpcjax.experiments import pipeline
from gpcjax.gp import fit as gpfit
from gpcjax.gp import kernels
from gpcjax.gp import model as M
from gpcjax.runio import write_text

OUT = Path(__file__).resolve().parent / "results" / "capacity.md"
NEAR = 1.5  # m: encounter states


def posterior(cfg: gpfit.FitConfig, raw: M.RawParams, sc: gpfit.Scaler, X: np.ndarray, Y: np.ndarray, m: int):
    """The SGPR model with hyperparameters ``raw`` (stacked over the outputs) conditioned on every
    row of ``X, Y`` through ``m`` k-means inducing inputs."""
    cfg = replace(cfg, kind="sgpr", n_inducing=m)
    Xs = (jnp.asarray(X) - sc.x_mean) / sc.x_std
    Ys = (jnp.asarray(Y) - sc.y_mean) / sc.y_std
    Z = gpfit.inducing_inputs(cfg, Xs)
    preds = [gpfit._predictor(cfg, jax.tree.map(lambda a, j=j: a[j], raw), Z, Xs, Ys[:, j]) for j in range(Y.shape[1])]
    pred = jax.tree.map(lambda *a: jnp.stack(a), *preds)
    return gpfit.GPModel(config=cfg, scaler=sc, predictor=jax.block_until_ready(pred), mean=None)


@jax.jit
def mean_batch(c: controller.Controller, F: jax.Array) -> jax.Array:
    """The controller's mean torque (n, o) before clipping at the rows of ``F`` (n, d)."""
    return jax.vmap(lambda f: controller.predict(c, f, with_variance=False)[0])(F)


def exact_mean_model(kernel: str, raw: M.RawParams, sc: gpfit.Scaler, X: np.ndarray, Y: np.ndarray, block: int = 2048):
    """The exact GP's posterior *mean* (weights ``(K + σ² I)⁻¹ y`` per output) conditioned on every
    row of ``X, Y``, as a mean-only :class:`~gpcjax.gp.fit.GPModel`: its ``W`` is empty (o, 0, 0),
    so only ``with_variance=False`` decisions may use it (an n × n ``W`` would not fit in memory).

    The Gram matrix is built in row blocks; the Cholesky runs in scipy's LAPACK on one BLAS thread:
    OpenBLAS 0.3.31's multithreaded ``potrf`` crashed (segmentation fault) on this machine for
    n ≥ 20,000 (n = 15,000 was fine), on one thread it does not."""
    Xs = (X - np.asarray(sc.x_mean)) / np.asarray(sc.x_std)
    Ys = (Y - np.asarray(sc.y_mean)) / np.asarray(sc.y_std)
    n, o = Ys.shape
    gram = jax.jit(lambda kp, A, B: kernels.gram(kernel, kp, A, B))
    ws = []
    for j in range(o):
        kp, noise = M.constrain(jax.tree.map(lambda a, j=j: a[j], raw))
        K = np.empty((n, n))
        for a in range(0, n, block):
            K[a : a + block] = np.asarray(gram(kp, jnp.asarray(Xs[a : a + block]), jnp.asarray(Xs)))
        K[np.diag_indices(n)] += float(noise)
        with threadpool_limits(1, user_api="blas"):
            cf = sla.cho_factor(K, lower=True, overwrite_a=True, check_finite=False)
            ws.append(sla.cho_solve(cf, Ys[:, j], check_finite=False))
        del K, cf
    cfg = gpfit.FitConfig(kind="exact", kernel=kernel, max_exact=n, hyper_subset=None)
    Xj = jnp.asarray(Xs)
    pred = M.Predictor(support=jnp.stack([Xj] * o), w=jnp.asarray(np.stack(ws)), W=jnp.zeros((o, 0, 0)), raw=raw)
    return gpfit.GPModel(config=cfg, scaler=sc, predictor=pred, mean=None)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--m", default="512,1024,2048")
    ap.add_argument("--sod", type=int, default=1500, help="states of the exact GP's ML-II (0: skip)")
    ap.add_argument("--sod-steps", type=int, default=50)
    ap.add_argument("--exact-all", action="store_true", help="also the exact GP on every training state (needs --sod)")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    rp, ctrl, model, ds, train, test = load_run(args.run_dir)
    X, Y = dataset.training_arrays(ds, ctrl.spec, train)
    Xt, Yt = dataset.training_arrays(ds, ctrl.spec, test)
    near_t = near_rows(ds, test, NEAR)
    envs_all = pipeline.build_envs(rp)

    def row(label: str, mdl: gpfit.GPModel, secs: float) -> str:
        c = controller.from_model(mdl, ctrl.spec, ctrl.tau_max)
        mu = np.concatenate([np.asarray(mean_batch(c, jnp.asarray(Xt[a : a + 1024]))) for a in range(0, len(Xt), 1024)])
        err = np.sqrt(np.mean((mu - Yt) ** 2, axis=1))
        rmse = [np.sqrt(np.mean(err[sel] ** 2)) for sel in (~near_t, near_t)]
        _, noise = jax.vmap(M.constrain)(mdl.predictor.raw)
        line = (
            f"| {label} | {mdl.predictor.support.shape[1]} | {np.array2string(np.asarray(noise), precision=4)} | "
            f"{rmse[0]:.4f} | {rmse[1]:.4f} | {gpc_alone(rp, c, ds, envs_all, train)} | "
            f"{gpc_alone(rp, c, ds, envs_all, test)} | {secs:.0f} |"
        )
        print(line, flush=True)
        return line

    lines = [
        "# Capacity or hyperparameters? (`benchmarks/capacity.py`)",
        "",
        f"`python benchmarks/capacity.py {args.run_dir} --m {args.m} --sod {args.sod} --sod-steps {args.sod_steps}"
        f"{' --exact-all' if args.exact_all else ''}` "
        "on this 2-core CPU. Every posterior below conditions on the MPC data of the run's "
        f"{len(train)} training environments ({len(X)} states, no DAgger states); the first row is the run's own "
        "final (DAgger) model for reference. Noise: the learnt noise variance per torque in standardised units "
        "(1 = the labels' variance). RMSE in N·m on the held-out environments' MPC states, tracking vs encounter "
        f"(obstacle within {NEAR} m). Closed loops: the GPC alone, GPC/MPC total-cost median / p90 / collisions, "
        f"on the {len(train)} training environments (in sample) and the {len(test)} held out. s: seconds to build "
        "the posterior.",
        "",
        "| hyperparameters | m | noise | RMSE tracking | RMSE encounter | in sample | held out | s |",
        "|---|---|---|---|---|---|---|---|",
        row("the run's final model (DAgger, its own ML-II)", model, 0.0),
    ]
    raws = [("the run's final hyperparameters (its SGPR ML-II)", model.predictor.raw)]
    if args.sod > 0:
        sub = np.random.default_rng(0).choice(len(X), args.sod, replace=False)
        cfg = gpfit.FitConfig(
            kind="exact", kernel=model.config.kernel, steps=args.sod_steps, hyper_subset=None, max_exact=args.sod
        )
        t0 = time.perf_counter()
        ex, _ = gpfit.fit(X[sub], Y[sub], cfg, progress=False)
        print(f"exact ML-II on {args.sod} states: {time.perf_counter() - t0:.0f} s", flush=True)
        raws.append((f"exact GP's ML-II on {args.sod} random states", ex.predictor.raw))
    sc = gpfit.make_scaler(X, Y)
    for label, raw in raws:
        for m in (int(v) for v in args.m.split(",")):
            t0 = time.perf_counter()
            mdl = posterior(model.config, raw, sc, X, Y, m)
            lines.append(row(label, mdl, time.perf_counter() - t0))
    if args.exact_all and args.sod > 0:
        t0 = time.perf_counter()
        mdl = exact_mean_model(model.config.kernel, raws[-1][1], sc, X, Y)
        lines.append(row(f"{raws[-1][0]}; exact posterior on all {len(X)} states", mdl, time.perf_counter() - t0))
    write_text(args.out, "\n".join(lines) + "\n")
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
