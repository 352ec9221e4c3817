"""A gated GPC: the run's first-fit GP far from the obstacle, a GP of the encounter states near it.

The default SGPR reproduces only ~0.55 of the MPC's evasive torque at encounter states
(``benchmarks/encounter_expert.py``: a GP of those states alone keeps 0.77). This builds the
:class:`gpcjax.controller.Gated` controller of the two — the first fit of a finished run (its
cached model, MPC data of the training environments) as ``far`` and an SGPR with the run's fit
config on the training states with the obstacle within ``radius + width`` as ``near``, blended by
the robot–obstacle distance — drives the GPC alone on the run's training environments (in
sample) and held-out environments, then runs ``--rounds`` DAgger rounds in which both GPs are
refitted on the aggregated data (the near one on its near rows), as the pipeline does for one GP.
Printed per stage: median and p90 of GPC/MPC total cost, collisions, closest approach; the encounter
gain of both GPs (``benchmarks/imitation.py``'s slope). The run's own DAgger model is the
reference row. Judge on the training environments; the held-out columns are for information.

``python benchmarks/gated.py RUN_DIR [--radius 1.5] [--width 0.25] [--rounds 3]`` (the run's
first fit is reused from its cache, or refitted where the code has changed since). ~20 min on the 2-core CPU.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from imitation import gain, load_run, states  # noqa: E402

from gpcjax import controller, gpc, scenarios, sim  # noqa: E402
from gpcjax.experiments import closed_loop, pipeline  # noqa: E402
from gpcjax.gp import fit as gpfit  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--radius", type=float, default=1.5, help="gate centre (m)")
    ap.add_argument("--width", type=float, default=0.25, help="gate half-width (m)")
    ap.add_argument("--rounds", type=int, default=3, help="DAgger rounds of the gated controller")
    args = ap.parse_args(argv)
    rp, ctrl_d, model_d, ds, train, test = load_run(args.run_dir)
    feat, cfg = ctrl_d.spec, rp.gp
    X, Y, D, _ = states(ds, feat, train)
    Xte, Yte, Dte, _ = states(ds, feat, test)
    # the run's first fit, as the pipeline makes it (reused from the cache when the code is the run's)
    ds_key = Path(json.loads((args.run_dir / "dataset.json").read_text())["path"]).name
    far_m, _ = closed_loop.fit_gp(rp.cache_dir, ds_key, X, Y, cfg, feat, train, focus=D < cfg.focus_radius)
    envs_all = pipeline.build_envs(rp)
    sets = (("train", scenarios.take(envs_all, train), train), ("held out", scenarios.take(envs_all, test), test))
    spm = closed_loop.sim_params(rp, feat)

    def evaluate(c, label: str) -> None:
        out = []
        for name, envs, rows in sets:
            rec = sim.rollout(gpc.gpc_policy(False), c, envs, rp.robot, rp.cost, spm)
            s = {k: np.asarray(v) for k, v in sim.summarize(rec, rp.scenario.collision_radius).items()}
            ratio = s["total_cost"] / ds.total_cost[rows]
            out.append(
                f"{name}: median {np.median(ratio):.3f} p90 {np.percentile(ratio, 90):.3f} collisions "
                f"{int(s['collision'].sum())} closest {s['min_obstacle_distance'].min():.3f}"
            )
        print(f"{label}: " + " | ".join(out), flush=True)

    def make(far, near):
        ctrls = [controller.from_model(m, feat, rp.tau_max) for m in (far, near)]
        return controller.gated(*ctrls, args.radius, args.width)

    evaluate(controller.from_model(far_m, feat, rp.tau_max), "far GP alone (the run's first fit)")
    sel = D < args.radius + args.width
    t0 = time.perf_counter()
    near_m, _ = gpfit.fit(X[sel], Y[sel], cfg)
    noise = gpfit.hyperparameters(near_m)["noise"]
    print(f"near GP on {sel.sum()} states: {time.perf_counter() - t0:.0f} s, noise {noise}", flush=True)
    for name, XX, YY, DD in (("in sample", X, Y, D), ("held out", Xte, Yte, Dte)):
        e = DD < 1.5
        g = [gain(np.asarray(gpfit.predict(m, XX[e])[0]), YY[e]) for m in (far_m, near_m)]
        print(f"encounter gain {name}: far {g[0].round(2)}, near {g[1].round(2)}", flush=True)
    c = make(far_m, near_m)
    evaluate(c, "gated, first fits")
    far, near = far_m, near_m
    refit = replace(cfg, steps=rp.gpc.dagger_steps)
    for k in range(1, args.rounds + 1):
        Xa, Ya, summ, da = closed_loop.aggregate(rp, c, sets[0][1], rp.gpc.dagger_keep)
        print(f"DAgger round {k}: {int(summ['collision'].sum())} training collisions", flush=True)
        X, Y, D = np.concatenate([X, Xa]), np.concatenate([Y, Ya]), np.concatenate([D, da])
        far, _ = gpfit.fit(X, Y, refit, init=far.predictor.raw, focus=D < cfg.focus_radius)
        sel = D < args.radius + args.width
        near, _ = gpfit.fit(X[sel], Y[sel], refit, init=near.predictor.raw)
        c = make(far, near)
        evaluate(c, f"gated after round {k}")
    evaluate(controller.from_model(model_d, feat, rp.tau_max), "the run's own DAgger model")


if __name__ == "__main__":
    main()
