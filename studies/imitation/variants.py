"""Structural variants of the GPC's first fit, and the DAgger refit's budget (2026-12-16).

``python benchmarks/variants.py RUN_DIR [--steps 50] [--variants zero,tracker,...] [--first-budgets 150:6000,...]
[--budgets 50:6000,...] [--scales 0.5,0.25] [--out FILE]``

On the MPC data of ``RUN_DIR``'s training environments (its env split, features and GP settings,
inducing inputs learnt), first fits of ``--steps`` ML-II steps of:

* ``zero``: the pipeline's GP (the paper's zero mean) — the reference row;
* ``tracker``: the GP on the residual of the feedback-linearising tracker
  (:mod:`gpcjax.policies`, gains ``--kp``/``--kd``, clipped to τ_max); the controller applies
  ``clip(u_tracker + μ)``: away from the data the tracker, not zero torque;
* ``tracker_gated``: the same with the tracker's share ``1 − g(d)`` faded out near the obstacle
  (:func:`gpcjax.controller.gate`, radius 2 m, width 1 m), so that the GP alone acts in encounters;
* ``two_noise``: SGPR with one noise variance for the encounter states (obstacle within 1.5 m)
  and one for the others (:func:`gpcjax.gp.model.sgpr_elbo` with per-point noise): the single
  noise level is set by the encounter residuals and shrinks the tracking torques too;
* ``u_prev``: the previously applied torque as two more inputs (is the MPC's label, which depends on
  its warm start, a function of the state?); in closed loop the GPC feeds back its own last torque.

Reported: learnt noise, RMSE and gain (least-squares slope of the GP's torque on the MPC's) per
state class, and the GPC alone in closed loop on the training environments (where a choice may be
made) and held out (reported only). ``--first-budgets steps:subset``: first fits with the given ML-II
steps and hyperparameter subset; ``--budgets``: the same for the refit after one DAgger round driven
by the run's final model; each scored by the bound on *every* point as well as on its subset (the
inducing inputs, 512 × d coordinates per torque, overfit a small subset). Empty: skipped.
``--scales 0.5,0.25``: the default first fit with its signal and noise variances re-estimated on every point
(closed form in an eigendecomposition, :func:`rescaled_on_every_point`) and with its noise scaled at
prediction by each factor.

Writes ``--out`` (default ``benchmarks/results/variants.md``; the committed ``budgets.md`` and
``scales.md`` are the first-fit budgets and the scales alone, their commands in their headers).
A closed loop through an encounter is chaotic: the same model up to rounding moves the collision
count by several in 72 environments; read these rows as one draw.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from imitation import RESULTS, gain, gpc_alone, load_run, near_rows
from scipy.optimize import minimize

from gpcjax import controller, dataset, features, scenarios, sim
from gpcjax.experiments import closed_loop, pipeline
from gpcjax.gp import fit as gpfit
from gpcjax.gp import kernels
from gpcjax.gp import model as M
from gpcjax.policies import TRACKER, TrackerParams
from gpcjax.runio import write_text

NEAR = 1.5  # m: encounter states
GATE = (2.0, 1.0)  # radius, width (m) of the tracker's fade-out in tracker_gated
VARIANTS = ("zero", "tracker", "tracker_gated", "two_noise", "u_prev")


def tracker_torque(tp: TrackerParams, tau_max: float, gated: bool):
    """u(x, ref row (8,), obstacle (4,)): the tracker's clipped torque, faded out near the obstacle if ``gated``."""

    def u(x, ref0, ob):
        obs = sim.Observation(x=x, ref=ref0[None], obstacle=ob, t=jnp.zeros((), int))
        tau = jnp.clip(TRACKER.apply(tp, (), obs)[0], -tau_max, tau_max)
        if not gated:
            return tau
        return (1.0 - controller.gate(jnp.linalg.norm(x[:2] - ob[:2]), *GATE)) * tau

    return u


def residual_policy(u) -> sim.Policy:
    def apply(c, state, obs):
        mean, _ = controller.predict(c, features.features(c.spec, obs.x, obs.ref, obs.obstacle), False)
        return jnp.clip(u(obs.x, obs.ref[0], obs.obstacle) + mean, -c.tau_max, c.tau_max), state, {}

    return sim.Policy(init=lambda p, o: (), apply=apply)


def uprev_policy(spec: features.FeatureSpec, tau_max: float) -> sim.Policy:
    def apply(model, last, obs):
        f = features.features(spec, obs.x, obs.ref, obs.obstacle)
        tau = jnp.clip(gpfit.predict_point(model, jnp.concatenate([f, last]))[0], -tau_max, tau_max)
        return tau, tau, {}

    return sim.Policy(init=lambda p, o: jnp.zeros(2), apply=apply)


def fit_two_noise(X, Y, focus, cfg: gpfit.FitConfig) -> tuple[gpfit.GPModel, np.ndarray]:
    """SGPR with a noise variance per class (``focus`` rows / the others), Adam on the pipeline's
    subset, inducing inputs learnt; returns the model (its ``raw`` noise: the tracking states')
    and the two learnt noises per output (o, 2) (standardised)."""
    sc = gpfit.make_scaler(X, Y)
    Xs, Ys = (jnp.asarray(X) - sc.x_mean) / sc.x_std, (jnp.asarray(Y) - sc.y_mean) / sc.y_std
    Z0 = gpfit.inducing_inputs(cfg, Xs)
    sub = np.random.default_rng(cfg.seed).choice(len(X), cfg.hyper_subset, replace=False)
    f_all, f_sub = jnp.asarray(focus), jnp.asarray(focus[sub])
    opt = optax.adam(cfg.lr)

    def lam(p, f):
        return jnp.where(f, jax.nn.softplus(p[2]) + M.NOISE_FLOOR, M.constrain(p[0])[1])

    def loss(p, X, y, f):
        return -M.sgpr_elbo(cfg.kernel, p[0], p[1], X, y, lam(p, f)) / X.shape[0]

    @jax.jit
    def steps(p, s, X, y, f):
        def body(c, _):
            g = jax.grad(loss)(c[0], X, y, f)
            u, s = opt.update(g, c[1], c[0])
            return (optax.apply_updates(c[0], u), s), None

        return jax.lax.scan(body, (p, s), None, length=cfg.steps)[0]

    raw0, preds, noises = gpfit.init_raw(Xs.shape[1], Ys.shape[1]), [], []
    for j in range(Ys.shape[1]):
        r = jax.tree.map(lambda a: a[j], raw0)
        p, _ = steps((r, Z0, r.noise), opt.init((r, Z0, r.noise)), Xs[sub], Ys[sub, j], f_sub)
        preds.append(M.sgpr_predictor(cfg.kernel, p[0], p[1], Xs, Ys[:, j], lam(p, f_all)))
        noises.append([float(M.constrain(p[0])[1]), float(jax.nn.softplus(p[2]) + M.NOISE_FLOOR)])
    pred = jax.tree.map(lambda *a: jnp.stack(a), *preds)
    return gpfit.GPModel(config=cfg, scaler=sc, predictor=pred), np.asarray(noises)


class Run(NamedTuple):
    """One finished run, loaded once for every section: ``imitation.load_run``'s six, its
    environments, and the training / held-out MPC data with their encounter masks."""

    dir: Path
    rp: Any
    ctrl: controller.Controller
    model: gpfit.GPModel
    ds: dataset.Dataset
    train: np.ndarray
    test: np.ndarray
    envs_all: scenarios.Envs
    X: np.ndarray
    Y: np.ndarray
    Xt: np.ndarray
    Yt: np.ndarray
    near: np.ndarray
    near_t: np.ndarray


def load(run_dir: Path) -> Run:
    rp, ctrl, model, ds, train, test = load_run(run_dir)
    X, Y = dataset.training_arrays(ds, ctrl.spec, train)
    Xt, Yt = dataset.training_arrays(ds, ctrl.spec, test)
    near, near_t = near_rows(ds, train, NEAR), near_rows(ds, test, NEAR)
    return Run(run_dir, rp, ctrl, model, ds, train, test, pipeline.build_envs(rp), X, Y, Xt, Yt, near, near_t)


def arg(v: str) -> str:
    """A command-line value as typed: an empty one quoted."""
    return v or "''"


def fmt(v) -> str:
    return " / ".join(f"{x:.3f}" for x in np.ravel(v))


def first_fits(run: Run, steps: int, variants: list[str], kp: float, kd: float) -> list[str]:
    rp, ctrl, model, ds, train, test, envs_all, X, Y, Xt, Yt, near, near_t = run[1:]
    run_dir = run.dir
    cfg = replace(model.config, steps=steps, learn_inducing=True)
    tp = TrackerParams(robot=rp.robot, kp=kp, kd=kd)

    def obs_rows(rows):
        return ds.x[rows].reshape(-1, 10), ds.ref[rows][:, :, 0].reshape(-1, 8), ds.obstacle[rows].reshape(-1, 4)

    def uprev(rows):
        return np.concatenate([np.zeros((len(rows), 1, 2)), ds.tau[rows, :-1]], axis=1).reshape(-1, 2)

    lines = [
        f"## First fits of {steps} steps on `{run_dir}`'s training MPC data ({len(X)} states)",
        "",
        f"Tracker gains kp = {kp}, kd = {kd}. Noise: standardised (1 = the labels' variance; two_noise: tracking / "
        "encounter). RMSE (N·m) and gain (left / right) of the controller's torque before clipping against the MPC's.",
        "",
        "| variant | noise | RMSE tracking / encounter | gain tracking | gain encounter | held-out encounter gain "
        "| GPC alone, training envs | held out | fit s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for v in variants:
        t0 = time.perf_counter()
        Xf, Xtf, base, base_t, policy, spec = X, Xt, 0.0, 0.0, None, None
        if v in ("tracker", "tracker_gated"):
            u = jax.jit(jax.vmap(tracker_torque(tp, ctrl.tau_max, v == "tracker_gated")))
            base, base_t = np.asarray(u(*obs_rows(train))), np.asarray(u(*obs_rows(test)))
            policy = residual_policy(tracker_torque(tp, ctrl.tau_max, v == "tracker_gated"))
        if v == "u_prev":
            Xf, Xtf = np.concatenate([X, uprev(train)], 1), np.concatenate([Xt, uprev(test)], 1)
        if v == "two_noise":
            mdl, noises = fit_two_noise(X, Y, dataset.focus_rows(ds, NEAR, train), cfg)
            noise = fmt(noises)
        elif v in VARIANTS:
            mdl, _ = gpfit.fit(Xf, Y - base, cfg, progress=False)
            noise = fmt(gpfit.hyperparameters(mdl)["noise"])
        else:
            raise ValueError(f"--variants: unknown {v!r}; one of {list(VARIANTS)}")
        secs = time.perf_counter() - t0
        mu = np.asarray(gpfit.predict(mdl, Xf)[0]) + base
        mut = np.asarray(gpfit.predict(mdl, Xtf)[0]) + base_t
        if v == "u_prev":
            params, policy, spec = mdl, uprev_policy(ctrl.spec, ctrl.tau_max), ctrl.spec
        else:
            params = closed_loop.make_controller(rp, mdl, ctrl.spec)
        rmse = [np.sqrt(np.mean((mu[m] - Y[m]) ** 2)) for m in (~near, near)]
        line = (
            f"| {v} | {noise} | {rmse[0]:.4f} / {rmse[1]:.4f} | {fmt(gain(mu[~near], Y[~near]))} | "
            f"{fmt(gain(mu[near], Y[near]))} | {fmt(gain(mut[near_t], Yt[near_t]))} | "
            f"{gpc_alone(rp, params, ds, envs_all, train, policy, spec)} | "
            f"{gpc_alone(rp, params, ds, envs_all, test, policy, spec)} | {secs:.0f} |"
        )
        print(line, flush=True)
        lines.append(line)
    return lines


def budgets(run: Run, specs: list[str], dagger: bool) -> list[str]:
    """ML-II budgets ``steps:subset`` on the run's training MPC data (``dagger`` False: first fits
    from the default start) or on that data joined by one DAgger round driven by the run's final
    model (refits from k-means inputs and the final model's hyperparameters), each scored by
    the bound per point on its subset and on *every* point, and by the held-out RMSE."""
    rp, ctrl, model, ds, train, _, envs_all, X, Y, Xt, Yt, near, _ = run[1:]
    run_dir = run.dir
    XX, YY, init = X, Y, None
    if dagger:
        Xa, Ya, summ, _ = closed_loop.aggregate(rp, ctrl, scenarios.take(envs_all, train), "until_collision")
        XX, YY, init = np.concatenate([X, Xa]), np.concatenate([Y, Ya]), model.predictor.raw
        title = (
            f"DAgger refit budgets: one round driven by `{run_dir}`'s final model ({len(Xa)} states labelled, "
            f"{int(summ['collision'].sum())} collisions) joined to the MPC data: {len(XX)} points; refits from "
            "k-means inducing inputs and the final model's hyperparameters"
        )
    else:
        title = f"First-fit budgets on `{run_dir}`'s training MPC data ({len(XX)} points), inducing inputs learnt"
    lines = [
        f"## {title}",
        "",
        "Bound: per point, per torque. Held-out RMSE: the GP mean on the held-out environments' MPC data (N·m).",
        "",
        "| steps | subset | noise | bound on the subset | bound on every point | held-out RMSE "
        "| encounter gain (MPC data) | GPC alone, training envs | fit s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for b in specs:
        steps, sub = (int(x) for x in b.split(":"))
        cfg = replace(model.config, steps=steps, hyper_subset=sub, learn_inducing=True)
        t0 = time.perf_counter()
        mdl, rep = gpfit.fit(XX, YY, cfg, progress=False, init=init)
        secs = time.perf_counter() - t0
        sc = mdl.scaler
        Xs, Ys = (jnp.asarray(XX) - sc.x_mean) / sc.x_std, (jnp.asarray(YY) - sc.y_mean) / sc.y_std
        raw, Z = mdl.predictor.raw, mdl.predictor.support
        full = [
            float(M.sgpr_elbo(cfg.kernel, jax.tree.map(lambda a, j=j: a[j], raw), Z[j], Xs, Ys[:, j])) / len(XX)
            for j in range(Ys.shape[1])
        ]
        held = np.sqrt(np.mean((np.asarray(gpfit.predict(mdl, Xt)[0]) - Yt) ** 2))
        mu = np.asarray(gpfit.predict(mdl, X[near])[0])
        c = closed_loop.make_controller(rp, mdl, ctrl.spec)
        line = (
            f"| {steps} | {sub} | {fmt(gpfit.hyperparameters(mdl)['noise'])} | {fmt(rep.objective[-1])} | "
            f"{fmt(full)} | "
            f"{held:.5f} | {fmt(gain(mu, Y[near]))} | {gpc_alone(rp, c, ds, envs_all, train)} | {secs:.0f} |"
        )
        print(line, flush=True)
        lines.append(line)
    return lines


def rescaled_on_every_point(kernel: str, raw: M.RawParams, Z, Xs, y) -> tuple[float, float, float, float]:
    """``(σ_f², σ², bound before, bound after)`` per point: the signal and noise variances that
    maximise the bound on *every* point with ``Z`` and the length scales kept. With the kernel at
    unit variance, ``Ã = L̃⁻¹ K̃_mn K̃_nm L̃⁻ᵀ = Q diag(λ) Qᵀ`` and ``b̂ = Qᵀ L̃⁻¹ K̃_mn y`` (one
    O(n m²) pass and one eigendecomposition), the bound is, with ``r = σ_f²/σ²``,
    ``−½ Σ log(1 + rλ) − n/2 log 2πσ² − yᵀy/2σ² + σ_f²/(2σ⁴) Σ b̂²/(1 + rλ) − n σ_f²/2σ² + r Σλ/2``
    (stationary kernel: ``k(x, x) = σ_f²``), O(m) per evaluation; maximised by Nelder–Mead."""
    kp, t0 = M.constrain(raw)
    k1 = kp._replace(variance=jnp.ones(()))
    m, n = Z.shape[0], Xs.shape[0]
    Lt = jnp.linalg.cholesky(kernels.gram(kernel, k1, Z, Z) + 1e-8 * jnp.eye(m))  # the same jitter as the bound
    Kmn = kernels.gram(kernel, k1, Z, Xs)
    A = M._tri(Lt, M._tri(Lt, Kmn @ Kmn.T).T)
    lam, Q = np.linalg.eigh(np.asarray(0.5 * (A + A.T)))
    lam = np.maximum(lam, 0.0)
    bh2 = np.asarray(Q.T @ M._tri(Lt, Kmn @ y)) ** 2
    yy = float(y @ y)

    def neg(p):
        s, t = np.exp(p)
        r = s / t
        v = -0.5 * np.sum(np.log1p(r * lam)) - 0.5 * n * np.log(2 * np.pi * t) - yy / (2 * t)
        return -(v + 0.5 * s / t**2 * np.sum(bh2 / (1 + r * lam)) - n * s / (2 * t) + 0.5 * r * lam.sum()) / n

    x0 = np.log([float(kp.variance), float(t0)])
    res = minimize(neg, x0, method="Nelder-Mead", options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 2000})
    s, t = np.exp(res.x)
    return float(s), float(t), -float(neg(x0)), -float(res.fun)


def scales(run: Run, steps: int, noise_factors: list[float]) -> list[str]:
    """The default first fit (``steps`` on the pipeline's subset) with its signal / noise variances
    re-estimated on every point (:func:`rescaled_on_every_point`), or its noise scaled at
    prediction by each of ``noise_factors`` (< 1: less shrinkage of the posterior mean)."""
    rp, ctrl, model, ds, train, _, envs_all, X, Y, _, _, near, _ = run[1:]
    run_dir = run.dir
    cfg = replace(model.config, steps=steps, learn_inducing=True)
    mdl, _ = gpfit.fit(X, Y, cfg, progress=False)
    sc = mdl.scaler
    Xs, Ys = (jnp.asarray(X) - sc.x_mean) / sc.x_std, (jnp.asarray(Y) - sc.y_mean) / sc.y_std
    outs = range(Ys.shape[1])
    raws = [jax.tree.map(lambda a, j=j: a[j], mdl.predictor.raw) for j in outs]
    resc = [rescaled_on_every_point(cfg.kernel, raws[j], mdl.predictor.support[j], Xs, Ys[:, j]) for j in outs]
    lines = [
        f"## The first fit's scale parameters ({steps} steps on the {cfg.hyper_subset}-state subset, `{run_dir}`'s "
        f"training MPC data, {len(X)} states)",
        "",
        "Re-estimated: σ_f² and σ² maximise the bound on every training state, the inducing inputs and length "
        f"scales kept (bound per point before: {fmt([r[2] for r in resc])}, after: {fmt([r[3] for r in resc])}). "
        "Noise × f: the posterior on every point with the noise variance scaled.",
        "",
        "| variant | σ_f² | σ² | encounter gain (MPC data) | GPC alone, training envs |",
        "|---|---|---|---|---|",
    ]
    variants = [("subset ML-II (the pipeline's)", [M.constrain(r)[0].variance for r in raws], None)]
    variants.append(("σ_f², σ² re-estimated on every point", [r[0] for r in resc], [r[1] for r in resc]))
    variants += [(f"noise × {f}", [M.constrain(r)[0].variance for r in raws], f) for f in noise_factors]
    for name, svar, noise in variants:
        preds = []
        for j in outs:
            kp, t = M.constrain(raws[j])
            t = t if noise is None else (t * noise if isinstance(noise, float) else noise[j])
            raw = M.unconstrain(kp.lengthscale, svar[j], t, kp.alpha)
            preds.append(M.sgpr_predictor(cfg.kernel, raw, mdl.predictor.support[j], Xs, Ys[:, j]))
        mm = mdl._replace(predictor=jax.tree.map(lambda *a: jnp.stack(a), *preds))
        mu = np.asarray(gpfit.predict(mm, X[near])[0])
        c = closed_loop.make_controller(rp, mm, ctrl.spec)
        hp = gpfit.hyperparameters(mm)
        line = (
            f"| {name} | {fmt(hp['variance'])} | {fmt(hp['noise'])} | {fmt(gain(mu, Y[near]))} | "
            f"{gpc_alone(rp, c, ds, envs_all, train)} |"
        )
        print(line, flush=True)
        lines.append(line)
    return lines


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--kp", type=float, default=1.0)
    ap.add_argument("--kd", type=float, default=2.0)
    ap.add_argument("--first-budgets", default="150:6000,100:12000,150:9000")
    ap.add_argument("--budgets", default="50:6000,150:6000,50:18000")
    ap.add_argument("--scales", default="", help="noise factors, e.g. 0.5,0.25: the scale-parameter table")
    ap.add_argument("--scale-steps", type=int, default=150)
    ap.add_argument("--out", type=Path, default=RESULTS / "variants.md")
    a = ap.parse_args(argv)
    variants = [v for v in a.variants.split(",") if v]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        ap.error(f"--variants: unknown {bad}; choose from {list(VARIANTS)}")
    lines = [
        "# Structural variants of the GPC's first fit; DAgger refit budgets (`benchmarks/variants.py`)",
        "",
        f"`python benchmarks/variants.py {a.run_dir} --steps {a.steps} --variants {arg(a.variants)} --kp {a.kp} "
        f"--kd {a.kd} --first-budgets {arg(a.first_budgets)} --budgets {arg(a.budgets)}"
        + (f" --scales {a.scales} --scale-steps {a.scale_steps}" if a.scales else "")
        + "` on this 2-core CPU. "
        f"GPC alone: GPC/MPC total-cost median / p90 / collisions. Encounter: obstacle within {NEAR} m.",
    ]
    run = load(a.run_dir)
    if variants:
        lines += ["", *first_fits(run, a.steps, variants, a.kp, a.kd)]
    if a.first_budgets:
        lines += ["", *budgets(run, a.first_budgets.split(","), dagger=False)]
    if a.budgets:
        lines += ["", *budgets(run, a.budgets.split(","), dagger=True)]
    if a.scales:
        lines += ["", *scales(run, a.scale_steps, [float(f) for f in a.scales.split(",")])]
    write_text(a.out, "\n".join(lines) + "\n")
    print(f"-> {a.out}")


if __name__ == "__main__":
    main()
