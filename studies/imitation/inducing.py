"""Learnt or k-means inducing inputs: what the SGPR keeps of the MPC's evasive torques.

``python benchmarks/inducing.py RUN_DIR [--steps 50] [--final RUN_DIR ...] [--out FILE]``

1. On the MPC data of ``RUN_DIR``'s training environments (its env split, features and GP settings)
   two first fits of ``--steps`` ML-II steps from the same k-means inducing inputs: with the inputs
   frozen (``gp.learn_inducing=false``) and learnt with the hyperparameters (``true``). Reported:
   the learnt noise (standardised: 1 = the labels' variance), the encounter gain (least-squares
   slope of the GP's torque on the MPC's at states with the obstacle within 1.5 m; 1 = the MPC's
   size) and RMSE in sample and held out, the GPC alone in closed loop on the 72 training
   environments (in sample, where a choice may be made) and on the held-out ones.
2. For each ``--final`` run: its checkpointed final (DAgger) model driving its own 72 training
   environments, with its learnt noise and in-sample encounter gain on the MPC data.

Writes ``benchmarks/results/inducing.md``.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from imitation import RESULTS, gain, gpc_alone, load_run, near_rows

from gpcjax import dataset
from gpcjax.experiments import closed_loop, pipeline
from gpcjax.gp import fit as gpfit
from gpcjax.runio import write_text

NEAR = 1.5  # m: encounter states


def noise_of(model: gpfit.GPModel) -> str:
    return " / ".join(f"{v:.3f}" for v in gpfit.hyperparameters(model)["noise"])


def first_fits(run_dir: Path, steps: int) -> list[str]:
    rp, ctrl, model, ds, train, test = load_run(run_dir)
    X, Y = dataset.training_arrays(ds, ctrl.spec, train)
    Xt, Yt = dataset.training_arrays(ds, ctrl.spec, test)
    near, near_t = near_rows(ds, train, NEAR), near_rows(ds, test, NEAR)
    envs_all = pipeline.build_envs(rp)
    lines = [
        f"## First fits of {steps} steps on `{run_dir}`'s training MPC data ({len(X)} states)",
        "",
        "| inducing inputs | noise | encounter gain in sample | held out | encounter RMSE in sample / held out (N·m) "
        "| GPC alone, training envs | held out | fit s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for learn in (False, True):
        cfg = replace(model.config, steps=steps, learn_inducing=learn)
        t0 = time.perf_counter()
        mdl, _ = gpfit.fit(X, Y, cfg, progress=False)
        secs = time.perf_counter() - t0
        mu = np.asarray(gpfit.predict(mdl, X[near])[0])
        mut = np.asarray(gpfit.predict(mdl, Xt[near_t])[0])
        rmse = [np.sqrt(np.mean((a - b) ** 2)) for a, b in ((mu, Y[near]), (mut, Yt[near_t]))]
        c = closed_loop.make_controller(rp, mdl, ctrl.spec)
        g_in, g_out = (" / ".join(f"{v:.2f}" for v in gain(a, b)) for a, b in ((mu, Y[near]), (mut, Yt[near_t])))
        line = (
            f"| {'learnt' if learn else 'k-means, frozen'} | {noise_of(mdl)} | {g_in} | {g_out} | "
            f"{rmse[0]:.4f} / {rmse[1]:.4f} | {gpc_alone(rp, c, ds, envs_all, train)} | "
            f"{gpc_alone(rp, c, ds, envs_all, test)} | {secs:.0f} |"
        )
        print(line, flush=True)
        lines.append(line)
    return lines


def final_models(run_dirs: list[Path]) -> list[str]:
    lines = [
        "## Final (DAgger) models on their own training environments",
        "",
        "| run | learn_inducing | noise | encounter gain (MPC data, in sample) | GPC alone, training envs |",
        "|---|---|---|---|---|",
    ]
    for d in run_dirs:
        rp, ctrl, model, ds, train, _ = load_run(d)
        X, Y = dataset.training_arrays(ds, ctrl.spec, train)
        near = near_rows(ds, train, NEAR)
        g = " / ".join(f"{v:.2f}" for v in gain(np.asarray(gpfit.predict(model, X[near])[0]), Y[near]))
        loop = gpc_alone(rp, ctrl, ds, pipeline.build_envs(rp), train)
        line = f"| `{d}` | {model.config.learn_inducing} | {noise_of(model)} | {g} | {loop} |"
        print(line, flush=True)
        lines.append(line)
    return lines


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--final", type=Path, nargs="*", default=[])
    ap.add_argument("--out", type=Path, default=RESULTS / "inducing.md")
    args = ap.parse_args(argv)
    head = [
        "# Learnt or k-means inducing inputs (`benchmarks/inducing.py`)",
        "",
        f"`python benchmarks/inducing.py {args.run_dir} --steps {args.steps}"
        + (f" --final {' '.join(map(str, args.final))}" if args.final else "")
        + "` on this 2-core CPU. Noise: learnt noise variance per torque, standardised (1 = the labels' variance). "
        f"Encounter: obstacle within {NEAR} m; gain: least-squares slope of the GP's torque on the MPC's (left / "
        "right; 1 = the MPC's size). GPC alone: GPC/MPC total-cost median / p90 / collisions.",
        "",
    ]
    lines = head + first_fits(args.run_dir, args.steps)
    if args.final:
        lines += ["", *final_models(args.final)]
    write_text(args.out, "\n".join(lines) + "\n")
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
