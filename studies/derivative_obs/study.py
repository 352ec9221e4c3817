"""The MPC's slope as derivative observations in the deployed GP's final posterior, per seed and split (RULE.md).

    git checkout derivative-obs-study   # gpcjax.gp.derivatives left the package with the rejection
    python studies/derivative_obs/study.py --out studies/derivative_obs/scores.json [--seeds 0,1,2]

For each seed and split: the default run's deployed GP (``training.train_gpc`` from the GP cache: the
chosen DAgger round and gain), DAgger replayed from the cached first fit to that round keeping the
visited states (checked to reproduce the deployed model), the encounter states' directional derivatives
of the MPC's decision along the constraint manifold (``gpcjax.sensitivity``), the posterior over the same
inducing inputs at the same hyperparameters with them (``gpcjax.gp.derivatives.sgpr_predictor``), the
gain chosen again on *select*; then the baseline (the deployed GPC) and the candidate, the GPC alone on
*held out*, *select* and *judge* and the paper's supervisor on held out and judge. Resumes: a scored
cell is kept. Stops by the rule's stopping criterion.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from functools import cache
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import gpcjax  # noqa: F401  (float64)
from gpcjax import dataset, devices, features, gpc, mpc, scenarios, sim
from gpcjax import sensitivity as SE
from gpcjax.calibration import ENCOUNTER_DISTANCE
from gpcjax.cli import composed, enable_compilation_cache
from gpcjax.config import parse
from gpcjax.experiments import loops, training
from gpcjax.experiments.stages import build_envs, dataset_spec
from gpcjax.gp import derivatives as D
from gpcjax.gp import fit as gpfit
from gpcjax.gp import model as M

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "fast_dagger"))
from score import score, supervisor  # noqa: E402  (the studies' scorers)

SPLITS = ("env", "trajectory")
H = np.array([0.05, 0.05, 0.05, 0.02, 0.05])  # m, m, rad, m/s, rad/s: the central difference each slope stands for
AGREE_NM = 1e-3  # N·m: the re-solved first torque must match the label to this
BLOCK = 512  # states per compiled call
LANES = dataset.DatasetSpec.block  # states solved side by side
REFINE_BASELINE = Path(__file__).resolve().parent.parent / "closed_loop_refine" / "scores.json"


def states_of(x, ref, obstacle, tau, horizon: int, tau_max: float, keep=None) -> dict:
    """Labelled states of (E, T, ...) closed loops, flattened environment-major (rows ``keep`` of
    them): the warm start of a re-solve is the scaled labels of steps t … t+N−1 (the last repeated),
    the previous input the label of step t−1."""
    tau = np.asarray(tau)
    E, T = tau.shape[:2]
    idx = np.minimum(np.arange(T)[:, None] + np.arange(horizon)[None, :], T - 1)
    scaled = np.clip(tau / tau_max, -1.0, 1.0)
    prev = np.concatenate([np.zeros_like(scaled[:, :1]), scaled[:, :-1]], axis=1)
    ref = np.asarray(ref)
    out = {
        "x": np.asarray(x).reshape(-1, 10),
        "ref": ref.reshape(-1, *ref.shape[2:]),
        "obstacle": np.asarray(obstacle).reshape(-1, 4),
        "tau": tau.reshape(-1, 2),
        "warm": scaled[:, idx].reshape(-1, horizon, 2),
        "u_prev": prev.reshape(-1, 2),
    }
    return out if keep is None else {k: v[keep] for k, v in out.items()}


def aggregate(rp, model, envs):
    """One DAgger round as :func:`gpcjax.experiments.training.aggregate` computes it (the same
    rollout and kept rows), also returning the kept states."""
    feat = rp.features
    params = gpc.ShadowParams(gp=loops.make_controller(rp, model, feat), mpc=(rp.robot, rp.cost))
    spm = loops.sim_params(rp, feat)
    B = dataset.DatasetSpec.block
    run = lambda prm, robot, cost, e: sim.rollout(gpc.shadow_policy(rp.mpc), prm, e, robot, cost, spm, B)  # noqa: E731
    rec = devices.run_split(run, (params, rp.robot, rp.cost), (envs,), envs.n_envs, B)
    T = spm.n_steps
    X = np.asarray(features.batch(feat, rec.x[:, :T], rec.obs_ref, rec.obstacle[:, :T]))
    Y = np.asarray(rec.info["tau_mpc"]).reshape(-1, 2)
    ok = np.isfinite(X).all(1) & np.isfinite(Y).all(1)
    dist = np.linalg.norm(np.asarray(rec.x[:, :T, :2]) - np.asarray(rec.obstacle[:, :T, :2]), axis=-1)
    ok &= training.keep_until_collision(dist, rp.scenario.collision_radius).ravel()
    st = states_of(rec.x[:, :T], rec.obs_ref, rec.obstacle[:, :T], rec.info["tau_mpc"], rp.mpc.horizon, rp.tau_max, ok)
    return X[ok], Y[ok], st


def replay(rp, ds, envs, train, spec, rounds: int, log=print):
    """The cached first fit and ``rounds`` DAgger rounds after it: ``(model, X, Y, states)``."""
    model, _, (X, Y) = training.first_fit(rp, ds, train, rp.gp, rp.features, spec.key, log=lambda *_: None)
    states = [states_of(ds.x[train], ds.ref[train], ds.obstacle[train], ds.tau[train], rp.mpc.horizon, rp.tau_max)]
    refit = replace(rp.gp, steps=rp.gpc.dagger_steps)
    train_envs = scenarios.take(envs, train)
    for r in range(1, rounds + 1):
        Xa, Ya, st = aggregate(rp, model, train_envs)
        X, Y = np.concatenate([X, Xa]), np.concatenate([Y, Ya])
        states.append(st)
        log(f"  replay round {r}/{rounds}: {len(Xa)} states, refitting on {len(X)}")
        model, _ = gpfit.fit(X, Y, refit, progress=False, init=model.predictor.raw)
    return model, X, Y, {k: np.concatenate([s[k] for s in states]) for k in states[0]}


def slope_one(mp, robot, cp, spec, x, ref, obstacle, tau, warm, u_prev):
    """At one labelled state: its features (d,), the features' derivatives along the manifold
    directions (5, d), the MPC decision's slopes along them (5, 2) and whether the state is usable."""
    N = mp.horizon
    data = mpc.OCPData(x0=x, ref=ref[: N + 1], obstacle=obstacle, u_prev=u_prev)
    U, _, fallback = mpc.solve(mp, robot, cp, data, warm)
    sens = SE.solution_sensitivity(mp, robot, cp, data, U)
    J = SE.decision_sensitivity(sens, mp.tau_max).x0  # (2, 10)
    s0 = jnp.zeros(len(SE.DIRECTIONS))
    dx = jax.jacfwd(lambda s: SE.lift(robot, x, s))(s0)  # (10, 5)
    df = jax.jacfwd(lambda s: features.features(spec, SE.lift(robot, x, s), ref, obstacle))(s0)  # (d, 5)
    ok = (
        ~fallback
        & jnp.all(jnp.abs(mp.tau_max * U[0] - tau) < AGREE_NM)
        & jnp.all(jnp.isfinite(J))
        & jnp.all(jnp.isfinite(df))
        & (sens.min_curvature > 0)
    )
    return features.features(spec, x, ref, obstacle), df.T, (J @ dx).T, ok


@cache
def _slopes_fn(mp, robot, cp, spec):
    """:func:`slope_one` over a block of states, in lanes of 8: each lane group's solver loop stops
    with its own slowest state (a vmap over the whole block runs every state to the block's slowest)."""
    one = lambda a: slope_one(mp, robot, cp, spec, *a)  # noqa: E731
    return jax.jit(lambda *a: jax.lax.map(one, a, batch_size=LANES))


def slopes(rp, states: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """``(F (k, d), V (k, 5, d), G (k, 5, 2), stats)`` at the usable encounter states of ``states``."""
    dist = np.linalg.norm(states["x"][:, :2] - states["obstacle"][:, :2], axis=1)
    rows = np.nonzero(dist < ENCOUNTER_DISTANCE)[0]
    fn = _slopes_fn(rp.mpc, rp.robot, rp.cost, rp.features)
    names = ("x", "ref", "obstacle", "tau", "warm", "u_prev")
    pad = (-rows.size) % BLOCK
    idx = np.concatenate([rows, np.repeat(rows[:1], pad)])
    out = [[], [], [], []]
    for i in range(0, idx.size, BLOCK):
        r = idx[i : i + BLOCK]
        for acc, a in zip(out, fn(*(states[k][r] for k in names)), strict=True):
            acc.append(np.asarray(a))
    F, V, G, ok = (np.concatenate(a)[: rows.size] for a in out)
    ok &= np.isfinite(F).all(1) & np.isfinite(G).all((1, 2))
    return F[ok], V[ok], G[ok], {"encounter_states": int(rows.size), "used": int(ok.sum())}


def with_slopes(model: gpfit.GPModel, X, Y, F, V, G) -> tuple[gpfit.GPModel, float]:
    """``model``'s posterior recomputed on ``X, Y`` and the slopes (same hyperparameters, inducing
    inputs and scaler), and the largest difference (standardised units) between the recomputation
    without slopes and ``model`` in the mean at 2,000 of the training inputs (a check that the data
    are the model's)."""
    sc, cfg, pred = model.scaler, model.config, model.predictor
    Xs = (jnp.asarray(X) - sc.x_mean) / sc.x_std
    Ys = (jnp.asarray(Y) - sc.y_mean) / sc.y_std
    k, d = F.shape[0], F.shape[1]
    Xd = jnp.repeat((jnp.asarray(F) - sc.x_mean) / sc.x_std, len(H), axis=0)  # (5k, d), direction-minor
    Vd = jnp.asarray(V).reshape(-1, d) / sc.x_std
    post = jax.jit(D.sgpr_predictor, static_argnums=0)
    preds, check = [], 0.0
    none = jnp.zeros((0, d))
    for j in range(Y.shape[1]):
        raw = jax.tree.map(lambda a: a[j], pred.raw)
        Z = pred.support[j]
        s2 = M.constrain(raw)[1]
        lam = jnp.tile(s2 / (2.0 * jnp.asarray(H) ** 2), k)
        g = jnp.asarray(G[..., j]).reshape(-1) / sc.y_std[j]
        preds.append(post(cfg.kernel, raw, Z, Xs, Ys[:, j], Xd, Vd, g, lam))
        same = post(cfg.kernel, raw, Z, Xs, Ys[:, j], none, none, jnp.zeros(0), 1.0)
        mean = jax.jit(jax.vmap(lambda p, x: M.predict_one(cfg.kernel, p, x)[0], in_axes=(None, 0)))
        sub = Xs[:: max(1, len(Xs) // 2000)]
        own = jax.tree.map(lambda a: a[j], pred)
        check = max(check, float(jnp.max(jnp.abs(mean(same, sub) - mean(own, sub)))))
    return model._replace(predictor=jax.tree.map(lambda *a: jnp.stack(a), *preds)), check


def scored(rp, model, ds, train, sets) -> dict:
    ctrl = loops.make_controller(rp, model, rp.features)
    out = {name: score(rp, ctrl, val) for name, val in sets.items()}
    for name in ("held out", "judge"):
        out[f"supervisor {name}"] = supervisor(rp, model, ds.cost[train], sets[name])
    return out


def one(rp, split: str, judge_seed: int, log=print) -> dict:
    t0 = time.perf_counter()
    envs = build_envs(rp)
    spec = dataset_spec(rp)
    ds = dataset.generate(spec, rp.cache_dir / "datasets", progress=False)
    train, test = training.split_rows(ds, rp.scenario, split, rp.gpc.test_fraction, rp.seed)
    deployed, metrics = training.train_gpc(
        rp, ds, envs, train, rp.gp, rp.features, rp.gpc, spec.key, log=lambda *_: None
    )
    rounds, gain = int(metrics.get("dagger_selected", rp.gpc.dagger_rounds)), float(metrics.get("gain", 1.0))
    model, X, Y, states = replay(rp, ds, envs, train, spec, rounds, log)
    same = bool(
        np.array_equal(np.asarray(gpfit.with_output_gain(model, gain).predictor.w), np.asarray(deployed.predictor.w))
    )
    log(f"  replayed round {rounds} (gain {gain}): {'bit-identical to' if same else 'DIFFERS from'} the deployed model")
    t1 = time.perf_counter()
    F, V, G, stats = slopes(rp, states)
    log(f"  slopes: {stats['used']} of {stats['encounter_states']} encounter states ({time.perf_counter() - t1:.0f} s)")
    cand, check = with_slopes(model, X, Y, F, V, G)
    sets = {
        "held out": training.Validation(scenarios.take(envs, test), ds.total_cost[test]),
        "select": training.validation_set(rp, ds, train, rp.gpc.validation_seed, log=lambda *_: None),
        "judge": training.validation_set(rp, ds, train, judge_seed, log=lambda *_: None),
    }
    cand, gain_metrics = training.choose_gain(rp, cand, rp.features, rp.gpc.gains, sets["select"], log=lambda *_: None)
    base = deployed if same else gpfit.with_output_gain(model, gain)
    return {
        "dagger_round": rounds,
        "replay_bit_identical": same,
        "posterior_check": check,
        "slopes": stats,
        "n_train": int(len(X)),
        "baseline": {**scored(rp, base, ds, train, sets), "gain": gain},
        "candidate": {**scored(rp, cand, ds, train, sets), **gain_metrics},
        "seconds": time.perf_counter() - t0,
    }


def stop_reason(cells: dict, base_sums: dict) -> str | None:
    """The rule's stopping criterion on the cells scored so far (``base_sums``: the baseline's six-cell
    GPC-alone collision sums, from the closed-loop refinement study's scores of the same models)."""
    for s in ("held out", "judge"):
        n = sum(c["candidate"][s]["collisions"] for c in cells.values())
        if n > base_sums[s]:
            return f"GPC-alone collisions on {s}: {n} > the baseline's six-cell {base_sums[s]}"
        for k, c in cells.items():
            cap = max(1.02, c["baseline"][f"supervisor {s}"]["median"])
            if c["candidate"][f"supervisor {s}"]["median"] > cap:
                return f"supervisor median on {s} in {k}: {c['candidate'][f'supervisor {s}']['median']:.4f} > {cap:.4f}"
    return None


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--judge-seed", type=int, default=2000)
    ap.add_argument("--cache-dir", default="runs/cache")
    a = ap.parse_args()
    cache_dir = Path(a.cache_dir).resolve()
    enable_compilation_cache(cache_dir / "jax")
    ref = json.loads(REFINE_BASELINE.read_text())["cells"]
    base_sums = {s: sum(c["baseline"][s]["collisions"] for c in ref.values()) for s in ("held out", "judge")}
    results = json.loads(a.out.read_text()) if a.out.exists() else {"cells": {}}
    for seed in (int(s) for s in a.seeds.split(",")):
        for split in SPLITS:
            key = f"{seed}/{split}"
            if key in results["cells"]:
                continue
            if (why := stop_reason(results["cells"], base_sums)) is not None:
                results["stopped"] = why
                break
            print(f"{key}:", flush=True)
            rp = parse(composed(f"seed={seed}", f"cache_dir={cache_dir}"))
            results["cells"][key] = cell = one(rp, split, a.judge_seed)
            print(key, json.dumps({k: cell[k] for k in ("baseline", "candidate")}), flush=True)
            save(a.out, results)
    if (why := stop_reason(results["cells"], base_sums)) is not None:
        results["stopped"] = why
        print("stopped:", why, flush=True)
        save(a.out, results)


def save(path: Path, results: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(results, indent=1))
    tmp.replace(path)


if __name__ == "__main__":
    main()
