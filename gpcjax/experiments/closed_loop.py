"""Train the GP on the MPC data of some environments, then run MPC, GPC and the supervisor in
closed loop on held-out ones; per-step compute timed as a user would run each controller."""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gpcjax import barrier, controller, dataset, devices, features, fingerprint, gpc, mpc, scenarios, sim
from gpcjax.experiments.timing import time_decider, time_policy
from gpcjax.gp import checkpoint
from gpcjax.gp import fit as gpfit
from gpcjax.runio import file_lock

GPCParams = gpc.GPCParams  # the config group lives beside the GPC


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


def cache_key(material: dict) -> str:
    """The GP cache key of ``material`` plus the code fingerprint (a code change misses)."""
    material = {**material, "code": fingerprint.code(fingerprint.GP_MODULES)}
    return hashlib.sha256(json.dumps(material, sort_keys=True, default=str).encode()).hexdigest()[:16]


def cached_model(
    cache_dir: Path,
    material: dict,
    input_dim: int,
    build: Callable[[], tuple[gpfit.GPModel, dict]],
    log=print,
    refresh: bool = False,
) -> tuple[gpfit.GPModel, dict]:
    """A GP cached as an orbax checkpoint under ``cache_dir/gp/<key>``, ``key`` hashing
    ``material`` (everything that determines the model) and the code (:func:`cache_key`);
    ``build()`` makes it on a miss, on a damaged entry, or always with ``refresh``.
    Returns the model and its ``gp`` metrics with ``reused`` set. A file lock makes parallel
    sweep jobs that need the same model build it once."""
    key = cache_key(material)
    material = {**material, "code": fingerprint.code(fingerprint.GP_MODULES)}
    path = Path(cache_dir) / "gp" / key
    with file_lock(Path(cache_dir) / "gp" / f".{key}.lock"):
        if refresh and path.exists():
            log(f"GP: refreshing the model cached at {path}")
        elif (path / checkpoint.CONFIG_NAME).exists():
            try:
                model, saved = checkpoint.restore(path, expect_input_dim=input_dim, expect={"cache_key": key})
                log(f"GP: reusing the model cached at {path}")
                return model, {**saved["metadata"]["gp_metrics"], "reused": True}
            except checkpoint.CheckpointError as e:
                log(f"GP: cached model unusable ({e}); rebuilding")
        model, metrics = build()
        checkpoint.save(model, path, metadata={"cache_key": key, "gp_metrics": metrics, "material": material})
    return model, {**metrics, "reused": False}


def fit_metrics(cfg: gpfit.FitConfig, rep: gpfit.FitReport) -> dict[str, Any]:
    m = {
        "kind": cfg.kind,
        "kernel": cfg.kernel,
        "n_train": int(rep.n_train),
        "n_hyper": int(rep.n_hyper),
        "seconds": float(rep.seconds),
        "final_objective_per_point": [float(v) for v in rep.objective[-1]],
    }
    if cfg.kind == "sgpr":
        m["n_inducing"] = int(cfg.n_inducing)
    return m


def fit_material(dataset_key: str, rows: Any, cfg: gpfit.FitConfig, feat: features.FeatureSpec) -> dict:
    """Everything that determines a first fit: data set, rows, fit config, features."""
    return {"dataset": dataset_key, "rows": np.asarray(rows).tolist(), "fit": asdict(cfg), "features": feat._asdict()}


def dagger_material(rp, dataset_key: str, rows: Any, cfg, feat, gp_params: GPCParams) -> dict:
    """Everything that determines a DAgger-trained model: the first fit's material, the rounds
    and refit steps, and the labelling MPC with its robot and cost."""
    return {
        **fit_material(dataset_key, rows, cfg, feat),
        "dagger": [gp_params.dagger_rounds, gp_params.dagger_steps, gp_params.dagger_keep, gp_params.dagger_inducing],
        "dagger_gain": gp_params.dagger_gain,
        "final_extra_inducing": gp_params.final_extra_inducing,
        "select": [gp_params.dagger_select, gp_params.validation_seed if gp_params.dagger_select != "last" else None],
        "mpc": rp.mpc._asdict(),
        "robot": rp.robot._asdict(),
        "cost": rp.cost._asdict(),
        **({"dagger_barrier": barrier_params(rp, gp_params)._asdict()} if gp_params.dagger_barrier else {}),
    }


def fit_gp(
    cache_dir: Path,
    dataset_key: str,
    X: np.ndarray,
    Y: np.ndarray,
    cfg: gpfit.FitConfig,
    feat: features.FeatureSpec,
    rows: Any,
    log=print,
    refresh: bool = False,
    focus: np.ndarray | None = None,
) -> tuple[gpfit.GPModel, dict]:
    """Fit (or reuse) the GP on ``X, Y`` = the data set's ``rows`` with features ``feat``; cached
    by (data set, rows, fit config, features) so experiments and sweep jobs that train the same
    GP fit it once. ``seconds`` in the metrics is the time of the fit that made it. ``focus``:
    the rows near the obstacle (:func:`gpcjax.dataset.focus_rows`, for ``cfg.focus_share``)."""

    def build():
        model, rep = gpfit.fit(X, Y, cfg, focus=focus)
        return model, fit_metrics(cfg, rep)

    material = fit_material(dataset_key, rows, cfg, feat)
    return cached_model(cache_dir, material, X.shape[1], build, log, refresh)


class Validation(NamedTuple):
    """Validation environments (:func:`validation_set`): ``envs`` (E rows) and the MPC's
    closed-loop total cost on each, ``mpc_total_cost`` (E,), the ratios' denominator."""

    envs: scenarios.Envs
    mpc_total_cost: np.ndarray


class Demonstrations(NamedTuple):
    """The MPC's closed loops on the training pairs in a modified scenario (:func:`modified_pairs`):
    its data set ``ds``, the rows of the training pairs there, their environments and the data set's key."""

    ds: dataset.Dataset
    rows: np.ndarray
    envs: scenarios.Envs
    key: str


def modified_pairs(rp, ds: dataset.Dataset, train: np.ndarray, seed: int, what: str, log=print) -> Demonstrations:
    """The training environments' (robot, obstacle) pairs in the slightly modified scenario
    :func:`gpcjax.scenarios.modified` ``(seed)``, with the MPC's closed loops on them (a cached data
    set of the same robot, cost and MPC): new geometry built from training pairs only."""
    from gpcjax.experiments.pipeline import dataset_spec

    spec = replace(dataset_spec(rp), modified_seed=int(seed))
    log(f"{what}: the {len(train)} training pairs, modified scenario seed {seed} ({spec.key})")
    mds = dataset.generate(spec, rp.cache_dir / "datasets", chunk_steps=rp.chunk_steps, watchdog=rp.watchdog)
    rows = np.nonzero(np.isin(mds.env_id, ds.env_id[train]))[0]
    return Demonstrations(mds, rows, scenarios.take(spec.make_envs(), rows), spec.key)


def validation_set(rp, ds: dataset.Dataset, train: np.ndarray, seed: int, log=print) -> Validation:
    """Validation environments: :func:`modified_pairs` ``(seed)`` and the MPC's total cost on each."""
    v = modified_pairs(rp, ds, train, seed, "validation environments", log)
    return Validation(v.envs, np.asarray(v.ds.total_cost[v.rows]))


def demonstrations(rp, ds: dataset.Dataset, train: np.ndarray, seeds, log=print) -> list[Demonstrations]:
    """More MPC demonstrations for training (``gpc.augment_seeds``): :func:`modified_pairs` per seed."""
    return [modified_pairs(rp, ds, train, s, "augmented demonstrations", log) for s in seeds]


def concat_envs(*envs: scenarios.Envs) -> scenarios.Envs:
    """Batches of environments as one (rows in the order given; one batch: itself)."""
    if len(envs) == 1:
        return envs[0]
    return jax.tree.map(lambda *a: np.concatenate([np.asarray(x) for x in a]), *envs)


def data_key(dataset_key: str, demos) -> str:
    """The key of the training data: the data set's, and each augmenting data set's after a ``+``."""
    return "+".join([dataset_key, *(d.key for d in demos)])


def gpc_alone_score(
    rp, ctrl: controller.Controller, val: Validation, policy: sim.Policy | None = None, spec=None
) -> dict[str, float]:
    """The GPC ``ctrl`` alone (mean; or ``policy`` with ``ctrl`` as its params and features ``spec``,
    default ``ctrl.spec``) on ``val``: ``collisions``, median and p90 of its total cost over the MPC's
    (``cost_ratio_median``, ``cost_ratio_p90``)."""
    spm = sim_params(rp, spec or ctrl.spec)
    rec = sim.rollout(policy or gpc.gpc_policy(False), ctrl, val.envs, rp.robot, rp.cost, spm)
    s = sim.summarize(rec, rp.scenario.collision_radius)
    ratio = np.asarray(s["total_cost"]) / val.mpc_total_cost
    return {
        "collisions": int(np.sum(s["collision"])),
        "cost_ratio_median": float(np.median(ratio)),
        "cost_ratio_p90": float(np.percentile(ratio, 90)),
    }


def selection_key(score: dict[str, float]) -> tuple[int, float]:
    """How ``gpc.dagger_select=validation`` ranks models: fewest collisions, then lowest median."""
    return score["collisions"], score["cost_ratio_median"]


def chosen_model(scores: list[dict[str, float]]) -> int:
    """Index of the model ``gpc.dagger_select=validation`` takes (:func:`selection_key`; the earliest on a tie)."""
    return min(range(len(scores)), key=lambda i: selection_key(scores[i]))


def first_fit(rp, ds: dataset.Dataset, train: np.ndarray, fit_cfg, feat, dataset_key: str, log=print, demos=()):
    """The GPC's first fit on the MPC data of the ``train`` rows, and of every :class:`Demonstrations`
    of ``demos`` (cached, :func:`fit_gp`): ``(model, gp metrics, (X, Y, F))`` with the data it saw
    and its focus rows ``F``."""
    parts = [(ds, train), *((d.ds, d.rows) for d in demos)]
    X, Y = (np.concatenate(a) for a in zip(*(dataset.training_arrays(d, feat, r) for d, r in parts), strict=True))
    F = np.concatenate([dataset.focus_rows(d, fit_cfg.focus_radius, r) for d, r in parts])
    key = data_key(dataset_key, demos)
    model, gp_metrics = fit_gp(rp.cache_dir, key, X, Y, fit_cfg, feat, train, log, rp.refresh_cache, F)
    return model, gp_metrics, (X, Y, F)


def dagger_iterates(
    rp,
    model: gpfit.GPModel,
    X: np.ndarray,
    Y: np.ndarray,
    F: np.ndarray,
    train_envs: scenarios.Envs,
    fit_cfg: gpfit.FitConfig,
    feat: features.FeatureSpec,
    gp_params: GPCParams,
    log=print,
) -> Iterator[tuple[gpfit.GPModel, dict[str, Any], gpfit.FitReport | None, tuple[np.ndarray, np.ndarray]]]:
    """DAgger from the first fit ``model`` (fitted on ``X, Y`` with focus rows ``F``): yields
    ``(model, metrics, report, (X, Y))`` (``X, Y``: the data it was fitted on) for the first fit
    (``report`` None) and after each of the ``gp_params.dagger_rounds`` rounds: the GPC (at the
    output gain ``gp_params.dagger_gain``) drives on ``train_envs`` with the MPC labelling in its
    shadow (:func:`aggregate`), the states join the data and the GP is refitted with
    ``gp_params.dagger_steps`` ML-II steps from the previous hyperparameters (and with
    ``gpc.dagger_inducing=previous`` its inducing inputs). ``metrics``: the rounds so far'
    ``dagger_<r>_train_collisions`` / ``_train_cost`` and ``seconds`` (rounds only)."""
    out: dict[str, Any] = {"seconds": 0.0}
    yield model, dict(out), None, (X, Y)
    refit_cfg = replace(fit_cfg, steps=gp_params.dagger_steps)
    warm_inducing = fit_cfg.kind == "sgpr" and gp_params.dagger_inducing == "previous"
    safety = barrier_params(rp, gp_params) if gp_params.dagger_barrier else None
    R = gp_params.dagger_rounds
    for r in range(1, R + 1):
        t0 = time.perf_counter()
        ctrl = make_controller(rp, gpfit.with_output_gain(model, gp_params.dagger_gain), feat)
        Xa, Ya, summ, da = aggregate(rp, ctrl, train_envs, gp_params.dagger_keep, safety)
        Fa = da < fit_cfg.focus_radius  # as dataset.focus_rows, from the same distances
        X, Y, F = np.concatenate([X, Xa]), np.concatenate([Y, Ya]), np.concatenate([F, Fa])
        out[f"dagger_{r}_train_collisions"] = int(summ["collision"].sum())
        out[f"dagger_{r}_train_cost"] = float(summ["total_cost"].sum())
        log(
            f"DAgger round {r}/{R}: GPC{' + barrier filter' if safety else ''} on {train_envs.n_envs} training envs "
            f"({out[f'dagger_{r}_train_collisions']} collisions), {len(Xa)} states labelled by the MPC; refitting on "
            f"{len(X)} points"
        )
        Z0 = gpfit.inducing_raw(model) if warm_inducing else None
        model, rep = gpfit.fit(X, Y, refit_cfg, init=model.predictor.raw, focus=F, init_inducing=Z0)
        out["seconds"] += time.perf_counter() - t0
        yield model, dict(out), rep, (X, Y)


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
    rounds of DAgger on those environments (:func:`dagger_iterates`). The GPC is the final refit,
    or with ``gpc.dagger_select=validation`` the model of the first fit and the refits whose GPC
    alone collides least (then: lowest median cost ratio) on the validation environments
    (:func:`validation_set`; metrics ``dagger_val_collisions``, ``dagger_val_cost_ratio_median``
    per model, ``dagger_selected``: its index, 0 = the first fit). With ``gpc.final_extra_inducing``
    each model is scored (and the chosen one returned) through its posterior with that many more
    inducing inputs (:func:`gpcjax.gp.fit.with_extra_inducing`). Then its output gain
    (:func:`choose_gain`, ``gpc.gains``). With ``gpc.augment_seeds`` the MPC's closed loops on the training
    pairs in those modified scenarios (:func:`demonstrations`) join the first fit's data and DAgger's
    environments. The first fit and DAgger's model are cached."""
    demos = demonstrations(rp, ds, train, gp_params.augment_seeds, log)
    model, gp_metrics, (Xtr, Ytr, Ftr) = first_fit(rp, ds, train, fit_cfg, feat, dataset_key, log, demos)
    dagger_envs = concat_envs(scenarios.take(envs_all, train), *(d.envs for d in demos))
    val: list[Validation] = []  # built once, by the first choice that needs it

    def validation() -> Validation:
        if not val:
            val.append(validation_set(rp, ds, train, gp_params.validation_seed, log))
        return val[0]

    R = gp_params.dagger_rounds
    extra = gp_params.final_extra_inducing

    def final_posterior(m: gpfit.GPModel, X: np.ndarray, Y: np.ndarray, metrics: dict) -> gpfit.GPModel:
        """``m`` through ``extra`` more inducing inputs on its data ``X, Y`` (metrics: the total m, seconds)."""
        t0 = time.perf_counter()
        m = gpfit.with_extra_inducing(m, X, Y, extra, fit_cfg.seed)
        metrics["n_inducing"] = m.config.n_inducing
        metrics["seconds"] = metrics.get("seconds", 0.0) + time.perf_counter() - t0
        log(f"final posterior: {extra} more k-means inducing inputs ({m.config.n_inducing} in all)")
        return m

    if R == 0:
        model, metrics = model, {**gp_metrics, "dagger_rounds": 0}
        if extra:
            model = final_posterior(model, Xtr, Ytr, metrics)
    else:

        def build():
            scored = gp_params.dagger_select == "validation"
            steps = dagger_iterates(rp, model, Xtr, Ytr, Ftr, dagger_envs, fit_cfg, feat, gp_params, log)
            models, scores, post = [], [], {"seconds": 0.0}
            for i, (m, out, rep, data) in enumerate(steps):
                if extra and (scored or i == R):  # the choice scores the model that would drive
                    m = final_posterior(m, *data, post)
                models.append((m, out, rep))
                if scored:
                    gained = gpfit.with_output_gain(m, gp_params.dagger_gain)
                    scores.append(gpc_alone_score(rp, make_controller(rp, gained, feat), validation()))
                    log(
                        f"DAgger model {i}/{R} on {validation().envs.n_envs} validation envs: "
                        f"{scores[-1]['collisions']} collisions, median cost ratio "
                        f"{scores[-1]['cost_ratio_median']:.3f}"
                    )
            c = chosen_model(scores) if scored else R
            model_c, out, rep_c = models[c][0], dict(models[-1][1]), models[c][2]  # out: every round's metrics
            out["seconds"] += post["seconds"]
            # the fit metrics (n_train, objective, ...) are the chosen model's; seconds: all of DAgger's
            fit_c = (
                {k: v for k, v in gp_metrics.items() if k != "reused"}
                if c == 0
                else fit_metrics(replace(fit_cfg, steps=gp_params.dagger_steps), rep_c)
            )
            metrics = {**fit_c, **out, "seconds": gp_metrics["seconds"] + out["seconds"], "dagger_rounds": R}
            if extra:
                metrics["n_inducing"] = post["n_inducing"]
            if scored:
                metrics["dagger_val_collisions"] = [v["collisions"] for v in scores]
                metrics["dagger_val_cost_ratio_median"] = [v["cost_ratio_median"] for v in scores]
                metrics["dagger_selected"] = c
                log(f"DAgger: model {c} of 0..{R} selected on the validation environments")
            return model_c, metrics

        material = dagger_material(rp, data_key(dataset_key, demos), train, fit_cfg, feat, gp_params)
        model, metrics = cached_model(rp.cache_dir, material, Xtr.shape[1], build, log, rp.refresh_cache)
    gains = gp_params.gains
    if tuple(gains) == (1.0,):
        return model, metrics
    model, gain_metrics = choose_gain(rp, model, feat, gains, validation() if len(gains) > 1 else None, log)
    return model, {**metrics, **gain_metrics}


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


def make_controller(rp, model: gpfit.GPModel, feat: features.FeatureSpec, gp_params=None) -> controller.Controller:
    """The deployable controller of ``model``: its features, the run's torque bound and the
    configured variance path (``gpc.variance``; exact without ``gp_params``)."""
    variance, rank = ("exact", 32) if gp_params is None else (gp_params.variance, gp_params.variance_rank)
    return controller.from_model(model, feat, rp.tau_max, variance, rank)


def sim_params(rp, feat: features.FeatureSpec, n_steps: int | None = None) -> sim.SimParams:
    """Closed-loop settings for the MPC, the GPC and the supervisor alike."""
    sp = rp.scenario
    return sim.SimParams(
        dt=sp.dt,
        n_steps=n_steps or sp.n_steps,
        preview=max(rp.mpc.horizon, feat.max_preview),
        tau_max=rp.mpc.tau_max,
    )


def supervisor_params(rp, ctrl: controller.Controller, train_costs, gp_params: GPCParams) -> gpc.SupervisorParams:
    """The supervisors' parameters for ``ctrl``: μ_m, σ_m of the MPC's training running costs
    ``train_costs`` (any shape), α of ``gp_params`` (:func:`gpcjax.gpc.switch_alpha`) and its
    variance gate (none: ``inf``)."""
    c = np.asarray(train_costs).ravel()
    return gpc.SupervisorParams(
        gp=ctrl,
        mpc=(rp.robot, rp.cost),
        mu_m=jnp.asarray(c.mean()),
        sigma_m=jnp.asarray(c.std()),
        alpha=jnp.asarray(gpc.switch_alpha(gp_params, c)),
        std_gate=jnp.asarray(np.inf if gp_params.std_gate is None else gp_params.std_gate),
    )


def barrier_params(rp, gp_params: GPCParams) -> barrier.BarrierParams:
    """The safety filter's settings: ``gpc.barrier_*``, the radius defaulting to the cost's ``r_th``."""
    R = rp.cost.r_th if gp_params.barrier_radius is None else gp_params.barrier_radius
    if gp_params.barrier_offset >= R:
        raise ValueError(f"gpc.barrier_offset: {gp_params.barrier_offset} must be below the barrier radius {R}")
    return barrier.BarrierParams(radius=R, offset=gp_params.barrier_offset, gamma=gp_params.barrier_gamma)


def filtered_decide(rp, ctrl: controller.Controller, gp_params: GPCParams, ref_rows: int, packed: bool = False):
    """The GPC's mean-only decision through the barrier filter, compiled as one call
    (:func:`gpcjax.controller.compile_decide` with :func:`gpcjax.barrier.torque_filter`)."""
    safety = barrier.torque_filter(barrier_params(rp, gp_params), rp.robot, ctrl.tau_max)
    return controller.compile_decide(ctrl, False, ref_rows, packed, safety)


def closed_loops(
    rp,
    model: gpfit.GPModel,
    train_costs: np.ndarray,
    envs: scenarios.Envs,
    feat: features.FeatureSpec,
    gp_params: GPCParams,
    n_steps: int | None = None,
    supervised: bool = True,
    lookahead: bool = True,
    filtered: bool = True,
) -> dict[str, Any]:
    """The GPC alone and the MPC→GPC supervisor in closed loop on every environment of ``envs``.

    ``train_costs``: the MPC's running costs in the training data (their mean and standard
    deviation are μ_m, σ_m of ``eq:switch_condition``). Returns the two batched records
    (``rec_gpc``, ``rec_sup``), their per-environment summaries (``gpc``, ``sup``: numpy dicts of
    :func:`gpcjax.sim.summarize`) and ``share`` (E,), the fraction of steps under GPC; with
    ``gp_params.lookahead > 0`` and ``lookahead`` also the look-ahead supervisor's (``look``,
    ``look_share``); with ``gp_params.barrier`` and ``filtered`` the GPC through the safety filter of
    :mod:`gpcjax.barrier` (``bar``, ``bar_active`` (E,): the fraction of steps it changed the
    torque, and ``bar_params``, its settings). ``supervised=False``: the GPC alone (``rec_gpc``,
    ``gpc``) and nothing else — an experiment that reports no supervisor compiles none.
    """
    spm = sim_params(rp, feat, n_steps)
    ctrl = make_controller(rp, model, feat, gp_params)
    rec_g = sim.rollout(gpc.gpc_policy(), ctrl, envs, rp.robot, rp.cost, spm)
    r = rp.scenario.collision_radius
    if not supervised:
        return {"rec_gpc": rec_g, "gpc": {k: np.asarray(v) for k, v in sim.summarize(rec_g, r).items()}}
    sup_p = supervisor_params(rp, ctrl, train_costs, gp_params)
    rec_s = sim.rollout(gpc.supervisor_policy(rp.mpc), sup_p, envs, rp.robot, rp.cost, spm)
    out = {
        "rec_gpc": rec_g,
        "rec_sup": rec_s,
        "gpc": {k: np.asarray(v) for k, v in sim.summarize(rec_g, r).items()},
        "sup": {k: np.asarray(v) for k, v in sim.summarize(rec_s, r).items()},
        "share": np.asarray(rec_s.info["use_gpc"]).mean(axis=1),
        "sup_params": sup_p,
    }
    if lookahead and gp_params.lookahead > 0:
        pol = gpc.lookahead_supervisor_policy(rp.mpc, gp_params.lookahead, gp_params.lookahead_cost)
        rec_l = sim.rollout(pol, sup_p, envs, rp.robot, rp.cost, spm)
        out["look"] = {k: np.asarray(v) for k, v in sim.summarize(rec_l, r).items()}
        out["look_share"] = np.asarray(rec_l.info["use_gpc"]).mean(axis=1)
    if filtered and gp_params.barrier:
        out["bar_params"] = bp = barrier_params(rp, gp_params)
        pol = barrier.filtered_policy(gpc.gpc_policy(False), rp.robot, bp, ctrl.tau_max)
        rec_b = sim.rollout(pol, ctrl, envs, rp.robot, rp.cost, spm)
        out["bar"] = {k: np.asarray(v) for k, v in sim.summarize(rec_b, r).items()}
        out["bar_active"] = np.asarray(rec_b.info["barrier_active"]).mean(axis=1)
    return out


def timing_runs(
    rp,
    model: gpfit.GPModel,
    feat: features.FeatureSpec,
    envs: list[scenarios.Envs],
    n: int,
    gp_params=None,
    sup_params: gpc.SupervisorParams | None = None,
) -> dict[str, np.ndarray]:
    """Per-step decision times (ms) over ``n`` steps of each environment in ``envs`` (unbatched
    rows), one environment at a time: ``{"mpc", "gpc", "gpc_var"}``, each (k n,). ``gpc`` is the GPC
    alone (mean only: it uses no variance); ``gpc_var`` adds the variance by the configured path
    (``gpc.variance``), as the supervisor's gate needs it. With ``sup_params`` and
    ``gp_params.lookahead > 0`` also ``lookahead``: a GPC step of the look-ahead supervisor (decision,
    variance and the predicted rollout); with ``gp_params.barrier`` ``barrier``: the mean-only
    decision through the barrier filter (:func:`filtered_decide`)."""
    spm = sim_params(rp, feat)
    ctrl = make_controller(rp, model, feat, gp_params)
    mpol = mpc.mpc_policy(rp.mpc)
    t_m = [time_policy(mpol, (rp.robot, rp.cost), e, rp.robot, spm, n)[0] for e in envs]
    # the GPC as deployed: one compiled decision per step, the controller's arrays baked in
    dec_g = controller.compile_decide(ctrl, False, spm.preview + 1)
    dec_v = controller.compile_decide(ctrl, True, spm.preview + 1)
    t_g = [time_decider(dec_g, e, rp.robot, spm, n)[0] for e in envs]
    t_v = [time_decider(dec_v, e, rp.robot, spm, n)[0] for e in envs]
    out = {"mpc": np.concatenate(t_m), "gpc": np.concatenate(t_g), "gpc_var": np.concatenate(t_v)}
    if sup_params is not None and gp_params is not None and gp_params.lookahead > 0:
        pol = gpc.lookahead_check_policy(rp.mpc, gp_params.lookahead, gp_params.lookahead_cost)
        out["lookahead"] = np.concatenate([time_policy(pol, sup_params, e, rp.robot, spm, n)[0] for e in envs])
    if gp_params is not None and gp_params.barrier:
        dec_b = filtered_decide(rp, ctrl, gp_params, spm.preview + 1)
        out["barrier"] = np.concatenate([time_decider(dec_b, e, rp.robot, spm, n)[0] for e in envs])
    return out


def keep_until_collision(dist: np.ndarray, radius: float) -> np.ndarray:
    """(E, T) mask of each row's steps up to and including its first with ``dist < radius``
    (all steps of a row that never comes that close); ``dist``: (E, T) robot–obstacle distances."""
    hit = np.asarray(dist) < radius
    first = np.where(hit.any(axis=1), hit.argmax(axis=1), hit.shape[1])
    return np.arange(hit.shape[1])[None, :] <= first[:, None]


def aggregate(
    rp,
    ctrl: controller.Controller | controller.Gated,
    envs: scenarios.Envs,
    keep: str = "all",
    safety: barrier.BarrierParams | None = None,
) -> tuple[np.ndarray, np.ndarray, dict, np.ndarray]:
    """One DAgger round's data: the GPC ``ctrl`` in closed loop on ``envs`` (with ``safety``, through
    the barrier filter, :func:`gpcjax.barrier.filtered_policy`) with the MPC deciding in its shadow;
    returns features of the visited states (n, d), the MPC's torques there (n, 2)
    (rows with a non-finite value dropped; with ``keep="until_collision"`` also every state after
    an environment's first collision, :func:`keep_until_collision`), the rollouts' summary
    (collisions, cost) and the robot–obstacle distance of each row (n,)."""
    feat = ctrl.spec
    params = gpc.ShadowParams(gp=ctrl, mpc=(rp.robot, rp.cost))
    spm = sim_params(rp, feat)
    policy = gpc.shadow_policy(rp.mpc)
    if safety is not None:
        policy = barrier.filtered_policy(policy, rp.robot, safety, ctrl.tau_max)
    B = dataset.DatasetSpec.block  # blocks as in the data set: the same bits on any number of devices
    run = lambda prm, robot, cost, e: sim.rollout(policy, prm, e, robot, cost, spm, B)  # noqa: E731
    rec = devices.run_split(run, (params, rp.robot, rp.cost), (envs,), envs.n_envs, B)  # every device, any batch
    T = spm.n_steps
    X = np.asarray(features.batch(feat, rec.x[:, :T], rec.obs_ref, rec.obstacle[:, :T]))
    Y = np.asarray(rec.info["tau_mpc"]).reshape(-1, 2)
    ok = np.isfinite(X).all(1) & np.isfinite(Y).all(1)
    dist = np.linalg.norm(np.asarray(rec.x[:, :T, :2]) - np.asarray(rec.obstacle[:, :T, :2]), axis=-1)  # (E, T)
    if keep == "until_collision":
        ok &= keep_until_collision(dist, rp.scenario.collision_radius).ravel()
    elif keep != "all":
        raise ValueError(f"gpc.dagger_keep: must be one of {list(gpc.DAGGER_KEEP)}, got {keep!r}")
    summ = {k: np.asarray(v) for k, v in sim.summarize(rec, rp.scenario.collision_radius).items()}
    return X[ok], Y[ok], summ, dist.ravel()[ok]


def row(envs: scenarios.Envs, i: int) -> scenarios.Envs:
    return jax.tree.map(lambda a: a[i], envs)


def evaluate(
    rp,
    ds: dataset.Dataset,
    envs_all: scenarios.Envs,
    fit_cfg: gpfit.FitConfig,
    feat: features.FeatureSpec,
    gp_params: GPCParams,
    dataset_key: str,
    split: str | None = None,
    with_timing: bool = True,
    log=print,
) -> dict[str, Any]:
    """The held-out experiment of the default pipeline (split ``split``, default
    ``gp_params.split``), with per-step timing unless ``with_timing`` is False. Returns the metrics
    sections ``gp``, ``closed_loop`` (and ``timing``) and arrays for figures."""
    sp = rp.scenario
    split = split or gp_params.split
    train, test = split_rows(ds, sp, split, gp_params.test_fraction, rp.seed)
    Xte, Yte = dataset.training_arrays(ds, feat, test)
    log(
        f"GP: {fit_cfg.kind}/{fit_cfg.kernel} on the MPC data of {len(train)} environments; "
        f"{len(test)} held out ({split} split)"
    )
    model, gp_metrics = train_gpc(rp, ds, envs_all, train, fit_cfg, feat, gp_params, dataset_key, log)
    acc = gp_accuracy(model, Xte, Yte)
    gp_metrics.update(acc)
    log(f"GP held-out: NRMSE {acc['test_nrmse']:.3f}, ±2σ coverage {acc['test_coverage_2sigma']:.3f}")

    # closed loops on the held-out environments
    test_envs = scenarios.take(envs_all, test)
    runs = closed_loops(rp, model, ds.cost[train], test_envs, feat, gp_params)
    s_g, s_s = runs["gpc"], runs["sup"]
    rec_g, rec_s = runs["rec_gpc"], runs["rec_sup"]
    mpc_cost = ds.total_cost[test]
    ratio = s_g["total_cost"] / mpc_cost
    share = float(np.mean(runs["share"]))
    cl = {
        "split": split,
        "test_envs": int(len(test)),
        "mpc_total_cost": float(mpc_cost.sum()),
        "gpc_total_cost": float(s_g["total_cost"].sum()),
        "cost_ratio_median": float(np.median(ratio)),
        "cost_ratio_p90": float(np.percentile(ratio, 90)),
        "gpc_collisions": int(s_g["collision"].sum()),
        "mpc_collisions": int(ds.collision[test].sum()),
        "supervisor_alpha": float(runs["sup_params"].alpha),
        "supervised_gpc_share": share,
        "supervised_total_cost": float(s_s["total_cost"].sum()),
        "supervised_cost_ratio_median": float(np.median(s_s["total_cost"] / mpc_cost)),
        "supervised_cost_ratio_p90": float(np.percentile(s_s["total_cost"] / mpc_cost, 90)),
        "supervised_collisions": int(s_s["collision"].sum()),
        "gpc_min_obstacle_distance": float(s_g["min_obstacle_distance"].min()),
    }
    if "look" in runs:
        r_l = runs["look"]["total_cost"] / mpc_cost
        cl.update(
            lookahead_steps=int(gp_params.lookahead),
            lookahead_checks=gp_params.lookahead_cost,
            lookahead_gpc_share=float(np.mean(runs["look_share"])),
            lookahead_total_cost=float(runs["look"]["total_cost"].sum()),
            lookahead_cost_ratio_median=float(np.median(r_l)),
            lookahead_cost_ratio_p90=float(np.percentile(r_l, 90)),
            lookahead_collisions=int(runs["look"]["collision"].sum()),
        )
        log(
            f"look-ahead supervisor ({gp_params.lookahead} steps, {gp_params.lookahead_cost} cost): "
            f"GPC share {cl['lookahead_gpc_share']:.2f}, "
            f"ratio median {cl['lookahead_cost_ratio_median']:.3f}, collisions {cl['lookahead_collisions']}"
        )
    if "bar" in runs:
        bp = runs["bar_params"]
        r_b = runs["bar"]["total_cost"] / mpc_cost
        cl.update(
            barrier_radius=float(bp.radius),
            barrier_offset=float(bp.offset),
            barrier_gamma=float(bp.gamma),
            barrier_active_share=float(np.mean(runs["bar_active"])),
            barrier_total_cost=float(runs["bar"]["total_cost"].sum()),
            barrier_cost_ratio_median=float(np.median(r_b)),
            barrier_cost_ratio_p90=float(np.percentile(r_b, 90)),
            barrier_collisions=int(runs["bar"]["collision"].sum()),
            barrier_min_obstacle_distance=float(runs["bar"]["min_obstacle_distance"].min()),
        )
        log(
            f"GPC + barrier filter (R {bp.radius:g} m, l {bp.offset:g} m, γ {bp.gamma:g}/s): active on "
            f"{cl['barrier_active_share']:.3f} of the steps, ratio median {cl['barrier_cost_ratio_median']:.3f}, "
            f"p90 {cl['barrier_cost_ratio_p90']:.3f}, collisions {cl['barrier_collisions']}, "
            f"closest {cl['barrier_min_obstacle_distance']:.3f} m"
        )
    log(
        f"closed loop on {len(test)} held-out envs: GPC/MPC cost ratio median {cl['cost_ratio_median']:.3f}, "
        f"p90 {cl['cost_ratio_p90']:.3f}, "
        f"GPC collisions {cl['gpc_collisions']}; supervisor (α = {cl['supervisor_alpha']:.3g}): GPC share {share:.2f}, "
        f"ratio median {cl['supervised_cost_ratio_median']:.3f}, collisions {cl['supervised_collisions']}"
    )

    out = {"gp": gp_metrics, "closed_loop": cl, "model": model, "test": test, "train": train}
    out.update(rec_gpc=rec_g, rec_sup=rec_s, ratio=ratio)
    if not with_timing or gp_params.timing_envs == 0:  # gpc.timing_envs=0: no timing section
        return out
    # per-step compute, one environment at a time, as a user would run each controller
    k = min(gp_params.timing_envs, len(test))
    n = min(gp_params.timing_steps, sp.n_steps)
    ts = timing_runs(rp, model, feat, [row(test_envs, i) for i in range(k)], n, gp_params, runs["sup_params"])
    t_m, t_g, t_v = ts["mpc"], ts["gpc"], ts["gpc_var"]
    timing = {
        "mpc_step_ms_mean": float(t_m.mean()),
        "mpc_step_ms_std": float(t_m.std()),
        "gpc_step_ms_mean": float(t_g.mean()),
        "gpc_step_ms_std": float(t_g.std()),
        "gpc_variance_step_ms_mean": float(t_v.mean()),
        "gpc_variance_step_ms_std": float(t_v.std()),
        "speedup_mean": float(t_m.mean() / t_g.mean()),
        "steps_timed_per_controller": int(t_m.size),
        "supervisor_saved_ms_per_step_est": float(share * (t_m.mean() - t_g.mean())),
    }
    if "lookahead" in ts and "lookahead_gpc_share" in cl:
        t_l = ts["lookahead"]
        s_l = cl["lookahead_gpc_share"]
        timing["lookahead_gpc_step_ms_mean"] = float(t_l.mean())
        timing["lookahead_gpc_step_ms_std"] = float(t_l.std())
        # every step pays the look-ahead; the MPC solves only on the (1 - share) steps it decides
        timing["lookahead_saved_ms_per_step_est"] = float(t_m.mean() - t_l.mean() - (1 - s_l) * t_m.mean())
    if "barrier" in ts:
        timing["barrier_gpc_step_ms_mean"] = float(ts["barrier"].mean())
        timing["barrier_gpc_step_ms_std"] = float(ts["barrier"].std())
    log(
        f"timing ({t_m.size} steps each, one env at a time): MPC {timing['mpc_step_ms_mean']:.2f} ± "
        f"{timing['mpc_step_ms_std']:.2f} ms, GPC {timing['gpc_step_ms_mean']:.3f} ± "
        f"{timing['gpc_step_ms_std']:.3f} ms (with {gp_params.variance} variance "
        f"{timing['gpc_variance_step_ms_mean']:.3f} ms), speedup {timing['speedup_mean']:.1f}x"
    )
    out.update(timing=timing, t_mpc=t_m, t_gpc=t_g)
    return out
