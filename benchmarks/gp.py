"""GP benchmark on the real MPC data set: the exact GP on a subset beside the sparse GP on all.

Writes ``benchmarks/results/gp.md`` (and prints it). For each configuration, on the default
90-environment data set split by environment as the pipeline splits it (seed 0: 72 training,
18 held-out environments, body features, d = 24, both torques):

* fit wall time (k-means, ML-II with optax, posterior; compilation included, as a user meets it);
* held-out accuracy: normalised RMSE of the torques (mean over both) and the share of MPC
  torques inside the ±2σ band (noise included; well calibrated is near 0.95);
* a single jitted query (mean and variance of both torques at one feature vector): median µs
  over repeated calls after compilation, and its spread;
* batched throughput: points per second of one jitted call on every held-out point.

Usage: ``python benchmarks/gp.py [--quick] [--queries 2000] [--only 1,4 --out gp_m256.md]``. The data set is generated
(~40 s) or reused from ``runs/cache/datasets``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import gpcjax
from gpcjax import dataset, scenarios
from gpcjax.cost import CostParams
from gpcjax.experiments.training import gp_accuracy, split_rows
from gpcjax.features import FeatureSpec
from gpcjax.gp import fit as gpfit
from gpcjax.mpc import MPCParams
from gpcjax.robot import ddmr

OUT = Path(__file__).resolve().parent / "results"
CACHE = Path(__file__).resolve().parent.parent / "runs" / "cache" / "datasets"

BASE = gpfit.FitConfig()
CONFIGS: list[tuple[str, gpfit.FitConfig, int | None]] = [
    # (label, config, training points: None = all training environments)
    ("exact, 2,000-point subset", dataclasses.replace(BASE, kind="exact", hyper_subset=None), 2000),
    ("SGPR m=512, ML-II on a 6,000 subset", BASE, None),
    ("SGPR m=512, + 20 ML-II steps on all", dataclasses.replace(BASE, refine_steps=20), None),
    (
        "SGPR m=512, optax L-BFGS (30 steps) on a 6,000 subset",
        dataclasses.replace(BASE, optimizer="lbfgs", steps=30),
        None,
    ),
    ("SGPR m=256, ML-II on a 6,000 subset", dataclasses.replace(BASE, n_inducing=256), None),
]


def single_query_us(model: gpfit.GPModel, X: np.ndarray, n: int, mean_only: bool = False) -> tuple[float, float, float]:
    """(median, 10th and 90th percentile) µs of one jitted predict_point call on a (d,) input
    (``mean_only``: the same call with only the mean used, so XLA drops the variance)."""
    f = jax.jit(lambda m, x: gpfit.predict_point(m, x)[0]) if mean_only else jax.jit(gpfit.predict_point)
    xs = [jnp.asarray(x) for x in X[:n]]
    jax.block_until_ready(f(model, xs[0]))
    ts = []
    for x in xs:
        t = time.perf_counter()
        jax.block_until_ready(f(model, x))
        ts.append(1e6 * (time.perf_counter() - t))
    return float(np.median(ts)), float(np.percentile(ts, 10)), float(np.percentile(ts, 90))


def numpy_quadratic_form_us(W: np.ndarray, n: int) -> float:
    """Median µs of ``k_o @ W_o @ k_o`` for both outputs in numpy (BLAS): the memory-bound floor."""
    rng = np.random.default_rng(0)
    ts = []
    for _ in range(n):
        k = rng.normal(size=W.shape[:2])
        t = time.perf_counter()
        [k[o] @ (W[o] @ k[o]) for o in range(W.shape[0])]
        ts.append(1e6 * (time.perf_counter() - t))
    return float(np.median(ts))


def batch_throughput(model: gpfit.GPModel, X: np.ndarray, repeat: int = 5) -> float:
    """Points per second of one jitted batched prediction on all of ``X``."""
    Xj = jnp.asarray(X)
    jax.block_until_ready(gpfit.predict(model, Xj))
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(gpfit.predict(model, Xj))
        ts.append(time.perf_counter() - t)
    return X.shape[0] / float(np.median(ts))


def main() -> None:
    gpcjax.setup()  # the CLI's process settings: devices per core, BLAS threads, inline dispatch
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer ML-II steps (30) for a fast look")
    ap.add_argument("--queries", type=int, default=2000, help="single queries timed per model")
    ap.add_argument("--only", default="", help="comma list of config indices to run (default: all)")
    ap.add_argument("--out", default="gp.md", help="results file name under benchmarks/results/")
    args = ap.parse_args()
    spec = dataset.DatasetSpec(robot=ddmr(), scenario=scenarios.ScenarioParams(), cost=CostParams(), mpc=MPCParams())
    ds = dataset.generate(spec, CACHE, progress=True)
    train, test = split_rows(ds, spec.scenario, "env", 0.2, 0)
    feat = FeatureSpec()
    Xtr, Ytr = dataset.training_arrays(ds, feat, train)
    Xte, Yte = dataset.training_arrays(ds, feat, test)
    rng = np.random.default_rng(0)
    lines = [
        f"# GP benchmark ({time.strftime('%Y-%m-%d %H:%M')}, {jax.devices()[0].platform}, "
        f"{jax.device_count()} device(s))",
        "",
        f"Data: default MPC data set `{spec.key}`, {len(train)} training / {len(test)} held-out environments "
        f"(env split, seed 0); {len(Xtr)} training points, {len(Xte)} held-out points, d = {Xtr.shape[1]}, "
        f"2 torques (an independent GP each). ML-II: Adam, lr {BASE.lr}, "
        f"{30 if args.quick else BASE.steps} steps unless the row says otherwise; RBF ARD kernel; body features "
        "weighted by the obstacle proximity, scale 1 m (the `gp.features` defaults); MPC data only, no DAgger.",
        "",
        "| model | points conditioned on | ML-II on | fit (s) | held-out NRMSE | ±2σ coverage | "
        "single query µs (median) | p10–p90 | mean only µs | batched (points/s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    picks = [int(i) for i in args.only.split(",")] if args.only else range(len(CONFIGS))
    gemv: dict[int, float] = {}
    for i in picks:
        label, cfg, n_sub = CONFIGS[i]
        if args.quick:
            cfg = dataclasses.replace(cfg, steps=min(cfg.steps, 30))
        X, Y = Xtr, Ytr
        if n_sub is not None:
            rows = rng.choice(len(Xtr), n_sub, replace=False)
            X, Y = Xtr[rows], Ytr[rows]
        print(f"--- {label}: {len(X)} points", flush=True)
        model, rep = gpfit.fit(X, Y, cfg)
        acc = gp_accuracy(model, Xte, Yte)
        q50, q10, q90 = single_query_us(model, Xte, args.queries)
        qm = single_query_us(model, Xte, args.queries, mean_only=True)[0]
        thr = batch_throughput(model, Xte)
        if cfg.kind == "sgpr":
            gemv[cfg.n_inducing] = numpy_quadratic_form_us(np.asarray(model.predictor.W), args.queries)
        lines.append(
            f"| {label} | {rep.n_train} | {rep.n_hyper} | {rep.seconds:.1f} | {acc['test_nrmse']:.3f} | "
            f"{acc['test_coverage_2sigma']:.3f} | {q50:.1f} | {q10:.1f}–{q90:.1f} | {qm:.1f} | {thr:,.0f} |"
        )
        print(lines[-1], flush=True)
    lines += [
        "",
        "Fit times include compilation and k-means. Query times: one `jax.jit(predict_point)` call on one "
        "(24,) feature vector returning mean, latent and noisy variance of both torques, timed with "
        "`block_until_ready`, after a warm-up call. The machine is shared: compare rows of one run.",
    ]
    if gemv:
        lines += [
            "",
            "The variance term kᵀWk reads W (m × m per torque) on every query, so a single query is memory-bound. "
            "Reference in this run, `numpy` (BLAS) computing only kᵀWk for both torques, median µs: "
            + ", ".join(f"m = {m}: {us:.1f}" for m, us in sorted(gemv.items()))
            + ".",
        ]
    OUT.mkdir(exist_ok=True)
    text = "\n".join(lines) + "\n"
    (OUT / args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
