"""A neural-network reference for the GPC (`RULE.md`): an MLP on the GPC's features, trained by optax on the same
MPC data and the same DAgger rounds, scored on the gate's cells and compared with the default's scores.

``python studies/mlp_reference/mlp.py [--seeds 0,1,2] [--out studies/mlp_reference] [--base-scores FILE]
[--report NAME]`` writes ``scores.json`` (the gate's arm format, the network in the ``gpc`` rows; resumed cell by
cell), ``latency.json`` and the report (default ``report.md``) against ``--base-scores`` (default
``studies/training_cost/gradient_scores.json``, the default's). Needs the data sets and, for the latency, the
default's seed-0 env-split GPC in ``runs/cache`` (the gate's cells put them there; else they are built).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import time
from functools import cache
from pathlib import Path
from typing import NamedTuple

import numpy as np

import gpcjax

gpcjax.setup()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import optax  # noqa: E402

from gpcjax import dataset, features, gate, scenarios, sim  # noqa: E402
from gpcjax.cli import composed, enable_compilation_cache  # noqa: E402
from gpcjax.config import parse  # noqa: E402
from gpcjax.experiments import training  # noqa: E402
from gpcjax.experiments.loops import sim_params  # noqa: E402
from gpcjax.experiments.stages import build_envs, dataset_spec  # noqa: E402
from gpcjax.runio import write_text  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("gate_script", ROOT / "benchmarks" / "gate.py")
gate_script = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(gate_script)

HIDDEN, LAYERS = 128, 3
LR, LR_END, WEIGHT_DECAY, BATCH = 1e-3, 1e-5, 1e-4, 512
FIRST_STEPS, REFIT_STEPS, CHECK_EVERY, HOLD = 8000, 4000, 500, 0.1
JUDGE_SEED = 2000
SPLITS = ("env", "trajectory")


class Net(NamedTuple):
    """The network and its standardisation: ``u = gain · (net((f − x_mean)/x_std) · y_std + y_mean)``."""

    layers: list  # [(W (a, b), bias (b,)), ...]
    x_mean: jax.Array
    x_std: jax.Array
    y_mean: jax.Array
    y_std: jax.Array
    gain: jax.Array


def init_layers(key, sizes: list[int]) -> list:
    out = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        key, k = jax.random.split(key)
        lim = math.sqrt(6.0 / (a + b))
        out.append((jax.random.uniform(k, (a, b), minval=-lim, maxval=lim), jnp.zeros(b)))
    return out


def mlp(layers: list, h: jax.Array) -> jax.Array:
    for W, b in layers[:-1]:
        h = jnp.tanh(h @ W + b)
    W, b = layers[-1]
    return h @ W + b


def forward(net: Net, f: jax.Array) -> jax.Array:
    return net.gain * (mlp(net.layers, (f - net.x_mean) / net.x_std) * net.y_std + net.y_mean)


def _loss(layers, xb, yb):
    return jnp.mean((mlp(layers, xb) - yb) ** 2)


@cache
def _runner(steps: int):
    opt = optax.adamw(optax.cosine_decay_schedule(LR, steps, alpha=LR_END / LR), weight_decay=WEIGHT_DECAY)

    @jax.jit
    def run(layers, state, key, Xt, Yt):
        def step(carry, k):
            layers, state = carry
            idx = jax.random.randint(k, (BATCH,), 0, Xt.shape[0])
            g = jax.grad(_loss)(layers, Xt[idx], Yt[idx])
            u, state = opt.update(g, state, layers)
            return (optax.apply_updates(layers, u), state), None

        (layers, state), _ = jax.lax.scan(step, (layers, state), jax.random.split(key, CHECK_EVERY))
        return layers, state

    return opt, run


def fit(X: np.ndarray, Y: np.ndarray, seed: int, steps: int, init: Net | None = None) -> tuple[Net, dict]:
    """The network on (X, Y): from ``init``'s weights and standardisation (DAgger's refits) or afresh."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    hold = np.zeros(len(X), bool)
    hold[rng.choice(len(X), int(HOLD * len(X)), replace=False)] = True
    if init is None:
        xs, ys = X[~hold].std(0), Y[~hold].std(0)
        net = Net(
            init_layers(jax.random.PRNGKey(seed), [X.shape[1], *[HIDDEN] * LAYERS, Y.shape[1]]),
            jnp.asarray(X[~hold].mean(0)),
            jnp.asarray(np.where(xs > 1e-12, xs, 1.0)),
            jnp.asarray(Y[~hold].mean(0)),
            jnp.asarray(np.where(ys > 1e-12, ys, 1.0)),
            jnp.asarray(1.0),
        )
    else:
        net = init._replace(gain=jnp.asarray(1.0))
    Xs = jnp.asarray((X - np.asarray(net.x_mean)) / np.asarray(net.x_std))
    Ys = jnp.asarray((Y - np.asarray(net.y_mean)) / np.asarray(net.y_std))
    Xt, Yt, Xh, Yh = Xs[~hold], Ys[~hold], Xs[hold], Ys[hold]
    opt, run = _runner(steps)
    layers, state = net.layers, opt.init(net.layers)
    key = jax.random.PRNGKey(seed + 1)
    best, best_loss, losses = layers, float(_loss(layers, Xh, Yh)), []
    for _ in range(steps // CHECK_EVERY):
        key, k = jax.random.split(key)
        layers, state = run(layers, state, k, Xt, Yt)
        v = float(_loss(layers, Xh, Yh))
        losses.append(v)
        if v < best_loss:
            best, best_loss = layers, v
    return net._replace(layers=best), {"held_loss": losses, "best": best_loss, "seconds": time.perf_counter() - t0}


@cache
def policy(spec: features.FeatureSpec, tau_max: float) -> sim.Policy:
    def init(params, obs):
        return ()

    def apply(net: Net, state, obs):
        f = features.features(spec, obs.x, obs.ref, obs.obstacle)
        return jnp.clip(forward(net, f), -tau_max, tau_max), state, {}

    return sim.Policy(init=init, apply=apply)


def rollout(rp, net: Net, envs: scenarios.Envs) -> sim.Record:
    pol = policy(rp.features, float(rp.tau_max))
    return sim.rollout(pol, net, envs, rp.robot, rp.cost, sim_params(rp, rp.features))


def aggregate(rp, net: Net, envs: scenarios.Envs):
    """One DAgger round: the network drives, the MPC labels every visited state (``training.shadow_labels``),
    rows kept up to each loop's first collision (the default's ``gpc.dagger_keep``)."""
    spec, T = rp.features, rp.scenario.n_steps
    rec = rollout(rp, net, envs)
    X = np.asarray(features.batch(spec, rec.x[:, :T], rec.obs_ref, rec.obstacle[:, :T]))
    Y = training.shadow_labels(rp, rec).reshape(-1, rp.robot.nu)
    dist = np.linalg.norm(np.asarray(rec.x[:, :T, :2]) - np.asarray(rec.obstacle[:, :T, :2]), axis=-1)
    ok = np.isfinite(X).all(1) & np.isfinite(Y).all(1)
    ok &= training.keep_until_collision(dist, rp.scenario.collision_radius).ravel()
    summ = sim.summarize(rec, rp.scenario.collision_radius)
    return X[ok], Y[ok], int(np.asarray(summ["collision"]).sum())


def score(rp, net: Net, val: training.Validation) -> dict[str, float]:
    return training.gpc_alone_score(rp, net, val, policy=policy(rp.features, float(rp.tau_max)), spec=rp.features)


def score_cell(rp, split: str) -> dict:
    """One seed × split, as ``benchmarks/gate.py`` scores an arm, the network in the ``gpc`` rows."""
    t0 = time.perf_counter()
    quiet = lambda *_: None  # noqa: E731
    envs = build_envs(rp)
    ds = dataset.generate(dataset_spec(rp), rp.cache_dir / "datasets", progress=False)
    train, test = training.split_rows(ds, rp.scenario, split, rp.gpc.test_fraction, rp.seed)
    X, Y = dataset.training_arrays(ds, rp.features, train)
    net, rep = fit(X, Y, rp.seed, FIRST_STEPS)
    nets, fits, train_coll = [net], [rep], []
    train_envs = scenarios.take(envs, train)
    for r in range(rp.gpc.dagger_rounds):
        Xa, Ya, coll = aggregate(rp, nets[-1], train_envs)
        X, Y = np.concatenate([X, Xa]), np.concatenate([Y, Ya])
        net, rep = fit(X, Y, rp.seed + 100 * (r + 1), REFIT_STEPS, init=nets[-1])
        nets.append(net)
        fits.append(rep)
        train_coll.append(coll)
    val = training.validation_set(rp, ds, train, rp.gpc.validation_seed, log=quiet)
    dagger_scores = [score(rp, n, val) for n in nets]
    chosen = training.chosen_model(dagger_scores)
    net = nets[chosen]
    gains = list(rp.gpc.gains)
    gain_scores = [score(rp, net._replace(gain=jnp.asarray(g)), val) for g in gains]
    gain = gains[training.chosen_model(gain_scores)]
    net = net._replace(gain=jnp.asarray(gain))
    judge = training.validation_set(rp, ds, train, JUDGE_SEED, log=quiet)
    held = sim.summarize(rollout(rp, net, scenarios.take(envs, test)), rp.scenario.collision_radius)
    jud = sim.summarize(rollout(rp, net, judge.envs), rp.scenario.collision_radius)
    return {
        "gpc": {
            "held out": gate_script.rows_of(held, ds.total_cost[test], ds.env_id[test]),
            "judge": gate_script.rows_of(jud, judge.mpc_total_cost, np.arange(int(judge.envs.n_envs))),
        },
        "stages": {"total": round(time.perf_counter() - t0, 3), "fits": round(sum(f["seconds"] for f in fits), 3)},
        "dagger_selected": chosen,
        "dagger_train_collisions": train_coll,
        "dagger_val": dagger_scores,
        "gain": gain,
        "gain_val": gain_scores,
        "held_loss_best": [f["best"] for f in fits],
    }, net


def latency(rp, net: Net, n: int = 400) -> dict:
    """Per-decision time (µs, median and p90 over ``n`` calls on one held-out closed loop's observations) of the
    network and of the default GPC of the same cell, each compiled once with its weights as constants."""
    from gpcjax import controller
    from gpcjax.experiments.loops import make_controller

    envs = build_envs(rp)
    ds = dataset.generate(dataset_spec(rp), rp.cache_dir / "datasets", progress=False)
    train, test = training.split_rows(ds, rp.scenario, "env", rp.gpc.test_fraction, rp.seed)
    model, _ = training.train_gpc(
        rp, ds, envs, train, rp.gp, rp.features, rp.gpc, dataset_spec(rp).key, log=lambda *_: None
    )
    gpc_decide = controller.compile_decide(make_controller(rp, model, rp.features, rp.gpc), with_variance=False)
    R = rp.features.max_preview + 1
    shapes = [jax.ShapeDtypeStruct(s, jnp.float64) for s in ((rp.features.nx,), (R, 8), (4,))]
    tau_max = float(rp.tau_max)
    mlp_decide = (
        jax.jit(
            lambda x, ref, ob: jnp.clip(forward(net, features.features(rp.features, x, ref, ob)), -tau_max, tau_max)
        )
        .lower(*shapes)
        .compile()
    )
    rec = rollout(rp, net, scenarios.take(envs, test[:1]))
    obs = [(rec.x[0, t], rec.obs_ref[0, t, :R], rec.obstacle[0, t]) for t in range(min(n, rec.tau.shape[1]))]
    out = {}
    for name, f in (("mlp", mlp_decide), ("gpc", lambda *a: gpc_decide(*a)[0])):
        jax.block_until_ready(f(*obs[0]))
        ts = []
        for o in obs:
            t = time.perf_counter()
            jax.block_until_ready(f(*o))
            ts.append(time.perf_counter() - t)
        out[name] = {"median_us": float(np.median(ts) * 1e6), "p90_us": float(np.quantile(ts, 0.9) * 1e6)}
    return out


def report(arm: dict, base: dict, lat: dict | None, base_name: str) -> str:
    rule = gate.Rule()
    lines = ["# The MLP reference against the default GPC (`RULE.md`)", ""]
    lines += [f"Network scored at {arm['machine']['commit'][:10]} on {arm['machine']['cpu']}; the default's scores "
              f"`{base_name}` at {base['machine']['commit'][:10]}.", ""]  # fmt: skip
    lines += [
        "| set | GPC median | MLP median | diff [90 %] | GPC p90 | MLP p90 | diff [90 %] | GPC coll. | MLP coll. |"
    ]
    lines += ["|---|---|---|---|---|---|---|---|---|"]
    for label, cells in (("pooled", None), *((s, s) for s in SPLITS)):
        pick = lambda a: {**a, "cells": {c: v for c, v in a["cells"].items() if cells is None or c.endswith(cells)}}  # noqa: E731
        b, c = (
            gate.pooled(pick(base), "gpc", ("held out", "judge")),
            gate.pooled(pick(arm), "gpc", ("held out", "judge")),
        )
        if not np.array_equal(b["key"], c["key"]):
            raise SystemExit("the network and the default were not scored on the same environments")
        med, p90 = (gate.paired_bootstrap(b["ratio"], c["ratio"], q, rule) for q in (0.5, 0.9))
        ci = lambda d: f"{d['diff']:+.3f} [{d['diff_ci'][0]:+.3f}, {d['diff_ci'][1]:+.3f}]"  # noqa: E731
        lines.append(
            f"| {label} ({b['ratio'].size}) | {med['baseline']:.3f} | {med['candidate']:.3f} | {ci(med)} | "
            f"{p90['baseline']:.3f} | {p90['candidate']:.3f} | {ci(p90)} | {int(b['collision'].sum())} | "
            f"{int(c['collision'].sum())} |"
        )
    lines += [
        "",
        "Per cell (held out median / p90 / collisions; judge the same; the DAgger model and gain chosen):",
        "",
    ]
    for cell in sorted(arm["cells"]):
        v = arm["cells"][cell]
        h, j = v["gpc"]["held out"], v["gpc"]["judge"]
        f = lambda r: f"{np.median(r['ratio']):.3f} / {np.quantile(r['ratio'], 0.9):.3f} / {sum(r['collision'])}"  # noqa: E731
        lines.append(f"- {cell}: held out {f(h)}; judge {f(j)}; model {v['dagger_selected']}, gain {v['gain']}, "
                     f"fits {v['stages']['fits']:.0f} s, cell {v['stages']['total']:.0f} s")  # fmt: skip
    if lat:
        lines += ["", f"Decision latency, seed 0 env split, one environment at a time (µs, median / p90): "
                      f"MLP {lat['mlp']['median_us']:.1f} / {lat['mlp']['p90_us']:.1f}, "
                      f"GPC {lat['gpc']['median_us']:.1f} / {lat['gpc']['p90_us']:.1f}."]  # fmt: skip
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--cache-dir", type=Path, default=ROOT / "runs" / "cache")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    ap.add_argument("--base-scores", type=Path, default=ROOT / "studies" / "training_cost" / "gradient_scores.json")
    ap.add_argument("--report", default="report.md", help="the report's file name under --out")
    opts = ap.parse_args()
    enable_compilation_cache(opts.cache_dir / "jax")
    path = opts.out / "scores.json"
    arm = json.loads(path.read_text()) if path.exists() else None
    if arm is None:
        arm = {
            "overrides": [],
            "learner": "mlp",
            "judge_seed": JUDGE_SEED,
            "machine": gate_script.machine(),
            "cells": {},
        }
    seeds = [int(s) for s in opts.seeds.split(",")]
    lat = json.loads((opts.out / "latency.json").read_text()) if (opts.out / "latency.json").exists() else None
    for seed in seeds:
        for split in SPLITS:
            cell = f"{seed}/{split}"
            if cell in arm["cells"] and not (cell == "0/env" and lat is None):
                continue
            rp = parse(composed(f"seed={seed}", f"cache_dir={opts.cache_dir}", "figures=false"))
            print(f"[mlp] {cell} ...", flush=True)
            arm["cells"][cell], net = score_cell(rp, split)
            print(f"[mlp] {cell} done in {arm['cells'][cell]['stages']['total']:.0f} s", flush=True)
            write_text(path, json.dumps(arm, indent=1))
            if cell == "0/env" and lat is None:
                lat = latency(rp, net)
                write_text(opts.out / "latency.json", json.dumps(lat, indent=1))
    base = json.loads(opts.base_scores.read_text())
    base["cells"] = {c: base["cells"][c] for c in arm["cells"]}
    text = report(arm, base, lat, str(opts.base_scores.resolve().relative_to(ROOT)))
    print(text)
    write_text(opts.out / opts.report, text)


if __name__ == "__main__":
    main()
