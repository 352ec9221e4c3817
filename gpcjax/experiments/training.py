"""Training the GPC: the train/test split, the first fit on the MPC's data, DAgger on the training
environments, and the choice of the model and of the output gain on validation environments."""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, replace
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gpcjax import controller, dataset, devices, features, fingerprint, gpc, refine, scenarios, sim
from gpcjax.experiments.clock import stage
from gpcjax.experiments.gpcache import cached_model, dagger_material, fit_gp, fit_metrics
from gpcjax.experiments.loops import make_controller, sim_params, versus_mpc
from gpcjax.experiments.stages import dataset_spec
from gpcjax.gp import fit as gpfit
from gpcjax.gpc import GPCParams


def split_rows(ds: dataset.Dataset, sp: scenarios.ScenarioParams, how: str, test_fraction: float, seed: int):
    """(train rows, test rows) of ``ds``: by environment, or by robot trajectory (no test
    reference curve appears in training)."""
    rng = np.random.default_rng(seed)
    rows = np.arange(ds.n_envs)
    if how == "env":
        n_test = max(1, int(round(test_fraction * ds.n_envs)))
        test = np.sort(rng.choice(rows, n_test, replace=False))
    elif how == "trajectory":
        robot_traj = np.array([scenarios.env_pairs(len(sp.trajectories))[int(e)][0] for e in ds.env_id])
        trajs = np.unique(robot_traj)
        n_test = max(1, int(round(test_fraction * len(trajs))))
        held = rng.choice(trajs, n_test, replace=False)
        test = rows[np.isin(robot_traj, held)]
    else:
        raise ValueError(f"gpc.split: must be 'env' or 'trajectory', got {how!r}")
    train = np.setdiff1d(rows, test)
    if train.size == 0:
        raise ValueError("gpc.test_fraction leaves no training environment")
    return train, test


def gp_accuracy(model: gpfit.GPModel, X: np.ndarray, Y: np.ndarray) -> dict[str, float]:
    """Held-out normalised RMSE of the torques (mean over both) and the ±2σ coverage."""
    mu, _, var = (np.asarray(a) for a in gpfit.predict(model, X))
    nrmse = np.sqrt(np.mean((mu - Y) ** 2, axis=0)) / np.maximum(Y.std(axis=0), 1e-12)
    cover = np.mean(np.abs(mu - Y) <= 2 * np.sqrt(var))
    return {"test_nrmse": float(nrmse.mean()), "test_coverage_2sigma": float(cover)}


class Validation(NamedTuple):
    """Validation environments (:func:`validation_set`): ``envs`` (E rows) and the MPC's
    closed-loop total cost on each, ``mpc_total_cost`` (E,), the ratios' denominator."""

    envs: scenarios.Envs
    mpc_total_cost: np.ndarray


def validation_set(rp, ds: dataset.Dataset, train: np.ndarray, seed: int, log=print) -> Validation:
    """Validation environments: the training environments' (robot, obstacle) pairs in the slightly
    modified scenario :func:`gpcjax.scenarios.modified` ``(seed)``, with the MPC's closed loops on
    them (a cached data set of the same robot, cost and MPC) — new geometry built from training
    pairs only — and the MPC's total cost on each."""
    spec = replace(dataset_spec(rp), modified_seed=int(seed))
    log(f"validation environments: the {len(train)} training pairs, modified scenario seed {seed} ({spec.key})")
    mds = dataset.generate(spec, rp.cache_dir / "datasets", chunk_steps=rp.chunk_steps, watchdog=rp.watchdog)
    rows = np.nonzero(np.isin(mds.env_id, ds.env_id[train]))[0]
    return Validation(scenarios.take(spec.make_envs(), rows), np.asarray(mds.total_cost[rows]))


def gpc_alone_score(
    rp, ctrl: controller.Controller, val: Validation, policy: sim.Policy | None = None, spec=None
) -> dict[str, float]:
    """The GPC ``ctrl`` alone (mean; or ``policy`` with ``ctrl`` as its params and features ``spec``,
    default ``ctrl.spec``) on ``val``: ``collisions``, median and p90 of its total cost over the MPC's
    (``cost_ratio_median``, ``cost_ratio_p90``)."""
    spm = sim_params(rp, spec or ctrl.spec)
    rec = sim.rollout(policy or gpc.gpc_policy(False), ctrl, val.envs, rp.robot, rp.cost, spm)
    s = versus_mpc(sim.summarize(rec, rp.scenario.collision_radius), val.mpc_total_cost)
    return {k: s[k] for k in ("collisions", "cost_ratio_median", "cost_ratio_p90")}


def selection_key(score: dict[str, float]) -> tuple[int, float]:
    """How ``gpc.dagger_select=validation`` ranks models: fewest collisions, then lowest median."""
    return score["collisions"], score["cost_ratio_median"]


def chosen_model(scores: list[dict[str, float]]) -> int:
    """Index of the model ``gpc.dagger_select=validation`` takes (:func:`selection_key`; the earliest on a tie)."""
    return min(range(len(scores)), key=lambda i: selection_key(scores[i]))


def first_fit(rp, ds: dataset.Dataset, train: np.ndarray, fit_cfg, feat, dataset_key: str, log=print):
    """The GPC's first fit on the MPC data of the ``train`` rows (cached, :func:`fit_gp`):
    ``(model, gp metrics, (X, Y))`` with the data it saw."""
    X, Y = dataset.training_arrays(ds, feat, train)
    model, gp_metrics = fit_gp(rp.cache_dir, dataset_key, X, Y, fit_cfg, feat, train, log, rp.refresh_cache)
    return model, gp_metrics, (X, Y)


def keep_until_collision(dist: np.ndarray, radius: float) -> np.ndarray:
    """(E, T) mask of each row's steps up to and including its first with ``dist < radius``
    (all steps of a row that never comes that close); ``dist``: (E, T) robot–obstacle distances."""
    hit = np.asarray(dist) < radius
    first = np.where(hit.any(axis=1), hit.argmax(axis=1), hit.shape[1])
    return np.arange(hit.shape[1])[None, :] <= first[:, None]


# MPC instances per vmap block of DAgger's labels: the shadow's block of lanes, so the labels are the shadow's bits
LABEL_BLOCK = dataset.DatasetSpec.block


@partial(jax.jit, static_argnames=("mp", "block"))
def _label_blocks(mp, robot, cost, obs: sim.Observation, states, block: int):
    return sim.in_blocks(lambda o, s: gpc.shadow_labels(mp, (robot, cost), o, s), block, obs, states)


@partial(jax.jit, static_argnames=("mp",))
def _shadow_states(mp, robot, cost, obs0: sim.Observation, tau_g):
    return jax.vmap(lambda o, g: gpc.shadow_states(mp, (robot, cost), o, g))(obs0, tau_g)


def shadow_labels(rp, rec: sim.Record, block: int = LABEL_BLOCK) -> np.ndarray:
    """The MPC's labels (E, T, nu) at every state of the GPC's batched closed loop ``rec`` (a
    :func:`gpcjax.sim.rollout` of :func:`gpcjax.gpc.gpc_policy`): what :func:`gpcjax.gpc.shadow_policy`
    labels along the same loop, solved as one batch over all E·T states (blocks of ``block``
    instances on every device) instead of inside the time scan. Exact because the shadow's MPC
    state follows the GPC's decisions only (:func:`gpcjax.gpc.shadow_states`); a step whose
    decision was not finite (``rec.tau_ok`` False) passes NaN on, as the shadow does."""
    E, T = rec.tau.shape[:2]
    tau_g = jnp.where(jnp.asarray(rec.tau_ok)[..., None], jnp.asarray(rec.tau), jnp.nan)
    obs = sim.Observation(
        x=jnp.asarray(rec.x[:, :T]),
        ref=jnp.asarray(rec.obs_ref),
        obstacle=jnp.asarray(rec.obstacle[:, :T]),
        t=jnp.broadcast_to(jnp.arange(T), (E, T)),
    )
    states = _shadow_states(rp.mpc, rp.robot, rp.cost, jax.tree.map(lambda a: a[:, 0], obs), tau_g)
    flat = lambda t: jax.tree.map(lambda a: a.reshape(E * T, *a.shape[2:]), t)  # noqa: E731
    run = lambda robot, cost, o, st: _label_blocks(rp.mpc, robot, cost, o, st, block)  # noqa: E731
    tau = devices.run_split(run, (rp.robot, rp.cost), (flat(obs), flat(states)), E * T, block)
    return np.asarray(tau).reshape(E, T, -1)


def aggregate(
    rp, ctrl: controller.Controller, envs: scenarios.Envs, keep: str = "all"
) -> tuple[np.ndarray, np.ndarray, dict]:
    """One DAgger round's data: the GPC ``ctrl`` in closed loop on ``envs``, the MPC labelling every
    state it visits (:func:`shadow_labels`: the shadow's labels, solved as one batch); returns
    features of the visited states (n, d), the MPC's torques there (n, 2) (rows with a non-finite
    value dropped; with ``keep="until_collision"`` also every state after an environment's first
    collision, :func:`keep_until_collision`) and the rollouts' summary (collisions, cost)."""
    if keep not in gpc.DAGGER_KEEP:
        raise ValueError(f"gpc.dagger_keep: must be one of {list(gpc.DAGGER_KEEP)}, got {keep!r}")
    feat = ctrl.spec
    spm = sim_params(rp, feat)
    policy = gpc.gpc_policy(False)
    B = dataset.DatasetSpec.block  # blocks as in the data set: the same bits on any number of devices
    run = lambda c, robot, cost, e: sim.rollout(policy, c, e, robot, cost, spm, B)  # noqa: E731
    rec = devices.run_split(run, (ctrl, rp.robot, rp.cost), (envs,), envs.n_envs, B)  # every device, any batch
    T = spm.n_steps
    X = np.asarray(features.batch(feat, rec.x[:, :T], rec.obs_ref, rec.obstacle[:, :T]))
    Y = shadow_labels(rp, rec).reshape(-1, rp.robot.nu)
    ok = np.isfinite(X).all(1) & np.isfinite(Y).all(1)
    if keep == "until_collision":
        dist = np.linalg.norm(np.asarray(rec.x[:, :T, :2]) - np.asarray(rec.obstacle[:, :T, :2]), axis=-1)  # (E, T)
        ok &= keep_until_collision(dist, rp.scenario.collision_radius).ravel()
    summ = {k: np.asarray(v) for k, v in sim.summarize(rec, rp.scenario.collision_radius).items()}
    return X[ok], Y[ok], summ


def dagger_iterates(
    rp,
    model: gpfit.GPModel,
    X: np.ndarray,
    Y: np.ndarray,
    train_envs: scenarios.Envs,
    fit_cfg: gpfit.FitConfig,
    feat: features.FeatureSpec,
    gp_params: GPCParams,
    log=print,
) -> Iterator[tuple[gpfit.GPModel, dict[str, Any], gpfit.FitReport | None]]:
    """DAgger from the first fit ``model`` (fitted on ``X, Y``): yields ``(model, metrics, report)``
    for the first fit (``report`` None) and after each of the ``gp_params.dagger_rounds`` rounds:
    the GPC drives on ``train_envs`` with the MPC labelling in its shadow (:func:`aggregate`), the
    states join the data and the GP is refitted with ``gp_params.dagger_steps`` ML-II steps from
    the previous hyperparameters. ``metrics``: the rounds so far' ``dagger_<r>_train_collisions`` /
    ``_train_cost`` and ``seconds`` (rounds only)."""
    out: dict[str, Any] = {"seconds": 0.0}
    yield model, dict(out), None
    refit_cfg = replace(fit_cfg, steps=gp_params.dagger_steps)
    R = gp_params.dagger_rounds
    for r in range(1, R + 1):
        t0 = time.perf_counter()
        with stage("aggregate"):
            Xa, Ya, summ = aggregate(rp, make_controller(rp, model, feat), train_envs, gp_params.dagger_keep)
        X, Y = np.concatenate([X, Xa]), np.concatenate([Y, Ya])
        out[f"dagger_{r}_train_collisions"] = int(summ["collision"].sum())
        out[f"dagger_{r}_train_cost"] = float(summ["total_cost"].sum())
        log(
            f"DAgger round {r}/{R}: GPC on {train_envs.n_envs} training envs "
            f"({out[f'dagger_{r}_train_collisions']} collisions), {len(Xa)} states labelled by the MPC; refitting on "
            f"{len(X)} points"
        )
        with stage("refit"):
            model, rep = gpfit.fit(X, Y, refit_cfg, init=model.predictor.raw)
        out["seconds"] += time.perf_counter() - t0
        yield model, dict(out), rep


def dagger_choice(
    rp,
    steps: Iterator[tuple[gpfit.GPModel, dict[str, Any], gpfit.FitReport | None]],
    first_metrics: dict,
    fit_cfg: gpfit.FitConfig,
    feat: features.FeatureSpec,
    gp_params: GPCParams,
    validation,
    log=print,
) -> tuple[gpfit.GPModel, dict]:
    """The GPC of DAgger's ``steps`` (:func:`dagger_iterates`): the final refit, or with
    ``gpc.dagger_select=validation`` the model, of the first fit and the refits, whose GPC alone
    collides least (then: lowest median cost ratio) on ``validation()`` (metrics
    ``dagger_val_collisions``, ``dagger_val_cost_ratio_median`` per model, ``dagger_selected``: its
    index, 0 = the first fit). The fit metrics are the chosen model's; ``seconds`` all of DAgger's."""
    R = gp_params.dagger_rounds
    scored = gp_params.dagger_select == "validation"
    models, scores = [], []
    for i, (m, out, rep) in enumerate(steps):
        models.append((m, out, rep))
        if scored:
            with stage("validation"):
                scores.append(gpc_alone_score(rp, make_controller(rp, m, feat), validation()))
            log(
                f"DAgger model {i}/{R} on {validation().envs.n_envs} validation envs: "
                f"{scores[-1]['collisions']} collisions, median cost ratio "
                f"{scores[-1]['cost_ratio_median']:.3f}"
            )
    c = chosen_model(scores) if scored else R
    model_c, out, rep_c = models[c][0], dict(models[-1][1]), models[c][2]  # out: every round's metrics
    fit_c = (
        {k: v for k, v in first_metrics.items() if k != "reused"}
        if c == 0
        else fit_metrics(replace(fit_cfg, steps=gp_params.dagger_steps), rep_c)
    )
    metrics = {**fit_c, **out, "seconds": first_metrics["seconds"] + out["seconds"], "dagger_rounds": R}
    if scored:
        metrics["dagger_val_collisions"] = [v["collisions"] for v in scores]
        metrics["dagger_val_cost_ratio_median"] = [v["cost_ratio_median"] for v in scores]
        metrics["dagger_selected"] = c
        log(f"DAgger: model {c} of 0..{R} selected on the validation environments")
    return model_c, metrics


def train_gpc(
    rp,
    ds: dataset.Dataset,
    envs_all: scenarios.Envs,
    train: np.ndarray,
    fit_cfg: gpfit.FitConfig,
    feat: features.FeatureSpec,
    gp_params: GPCParams,
    dataset_key: str,
    log=print,
) -> tuple[gpfit.GPModel, dict]:
    """The GPC's GP: fitted on the MPC data of the ``train`` rows, then ``gp_params.dagger_rounds``
    rounds of DAgger on those environments (:func:`dagger_iterates`), the model chosen by
    :func:`dagger_choice`, then its output gain (:func:`choose_gain`, ``gpc.gains``). The first
    fit and DAgger's model are cached."""
    with stage("first_fit"):
        model, gp_metrics, (Xtr, Ytr) = first_fit(rp, ds, train, fit_cfg, feat, dataset_key, log)
    val: list[Validation] = []  # built once, by the first choice that needs it

    def validation() -> Validation:
        if not val:
            with stage("validation_set"):
                val.append(validation_set(rp, ds, train, gp_params.validation_seed, log))
        return val[0]

    if gp_params.dagger_rounds == 0:
        metrics = {**gp_metrics, "dagger_rounds": 0}
    else:

        def build():
            train_envs = scenarios.take(envs_all, train)
            steps = dagger_iterates(rp, model, Xtr, Ytr, train_envs, fit_cfg, feat, gp_params, log)  # lazy: run
            return dagger_choice(rp, steps, gp_metrics, fit_cfg, feat, gp_params, validation, log)  # as chosen

        material = dagger_material(rp, dataset_key, train, fit_cfg, feat, gp_params)
        with stage("dagger"):
            model, metrics = cached_model(rp.cache_dir, material, Xtr.shape[1], build, log, rp.refresh_cache)
    gains = gp_params.gains
    if tuple(gains) != (1.0,):
        with stage("gain"):
            model, gain_metrics = choose_gain(rp, model, feat, gains, validation() if len(gains) > 1 else None, log)
        metrics = {**metrics, **gain_metrics}
    if gp_params.refine_rounds == 0:
        return model, metrics
    deployed = model

    def build_refined():
        refined, ref_metrics = refine_gpc(rp, ds, envs_all, train, deployed, feat, gp_params, Xtr, validation(), log)
        return refined, {**metrics, **ref_metrics}

    material = {
        **dagger_material(rp, dataset_key, train, fit_cfg, feat, gp_params),
        "gains": [float(g) for g in gains],
        "refine": asdict(refine_params(gp_params)),
        "refine_code": fingerprint.code(("gpcjax.refine", "gpcjax.sim", "gpcjax.gpc", "gpcjax.controller")),
    }
    with stage("refine"):
        return cached_model(rp.cache_dir, material, Xtr.shape[1], build_refined, log, rp.refresh_cache)


def refine_params(gp_params: GPCParams) -> refine.RefineParams:
    """The closed-loop refinement's settings of the ``gpc`` group (``refine_*``; the windows' defaults)."""
    return refine.RefineParams(rounds=gp_params.refine_rounds, steps=gp_params.refine_steps, reg=gp_params.refine_reg)


def refine_gpc(
    rp,
    ds: dataset.Dataset,
    envs_all: scenarios.Envs,
    train: np.ndarray,
    model: gpfit.GPModel,
    feat: features.FeatureSpec,
    gp_params: GPCParams,
    X_anchor: np.ndarray,
    val: Validation,
    log=print,
) -> tuple[gpfit.GPModel, dict[str, Any]]:
    """``model`` (the deployed GP: DAgger's choice at its gain) with its mean weights refined on its own
    closed loops through the training environments' encounters (:func:`gpcjax.refine.refine`), anchored at
    ``refine.anchors`` of the MPC's training states ``X_anchor`` (drawn with the run's seed); of the weights
    before the first round and after each, the one whose GPC alone ranks best on ``val``
    (:func:`chosen_model`). Metrics: ``refine_round`` (0: the weights unrefined), ``refine_val_collisions``,
    ``refine_val_cost_ratio_median`` (one per round)."""
    params = refine_params(gp_params)
    rng = np.random.default_rng(rp.seed)
    n = min(params.anchors, len(X_anchor))
    anchors = np.asarray(X_anchor)[np.sort(rng.choice(len(X_anchor), n, replace=False))]
    xy = ds.x[train][..., list(rp.robot.planar[:2])]
    ws = refine.refine(
        make_controller(rp, model, feat),
        scenarios.take(envs_all, train),
        xy,
        ds.cost[train],
        anchors,
        rp.robot,
        rp.cost,
        sim_params(rp, feat),
        params,
        log,
    )
    models = [refine.with_weights(model, w) for w in ws]
    scores = [gpc_alone_score(rp, make_controller(rp, m, feat), val) for m in models]
    for r, v in enumerate(scores):
        log(f"refine round {r}: {v['collisions']} validation collisions, median ratio {v['cost_ratio_median']:.3f}")
    c = chosen_model(scores)
    log(f"refine: round {c} selected on the validation environments")
    return models[c], {
        "refine_round": c,
        "refine_val_collisions": [v["collisions"] for v in scores],
        "refine_val_cost_ratio_median": [v["cost_ratio_median"] for v in scores],
    }


def choose_gain(
    rp,
    model: gpfit.GPModel,
    feat: features.FeatureSpec,
    gains: Sequence[float],
    val: Validation | None,
    log=print,
) -> tuple[gpfit.GPModel, dict[str, Any]]:
    """``model`` with the output gain (:func:`gpcjax.gp.fit.with_output_gain`) of ``gains`` whose
    GPC alone ``clip(gain · μ)`` ranks best on ``val`` (:func:`chosen_model`: fewest collisions,
    then lowest median cost ratio; the earliest listed on a tie), or the one gain given (``val``
    then unused). Metrics: ``gain``, and with several ``gain_val_collisions`` /
    ``gain_val_cost_ratio_median`` (one per gain, in the order given)."""
    if len(gains) == 1:
        return gpfit.with_output_gain(model, float(gains[0])), {"gain": float(gains[0])}
    if val is None:
        raise ValueError("choose_gain: several gains need validation environments to choose on")
    scores = []
    for g in gains:
        scores.append(gpc_alone_score(rp, make_controller(rp, gpfit.with_output_gain(model, float(g)), feat), val))
        log(
            f"output gain {g:g} on {val.envs.n_envs} validation envs: {scores[-1]['collisions']} collisions, "
            f"median cost ratio {scores[-1]['cost_ratio_median']:.3f}"
        )
    c = chosen_model(scores)
    log(f"output gain {gains[c]:g} selected on the validation environments")
    return gpfit.with_output_gain(model, float(gains[c])), {
        "gain": float(gains[c]),
        "gain_val_collisions": [v["collisions"] for v in scores],
        "gain_val_cost_ratio_median": [v["cost_ratio_median"] for v in scores],
    }
