"""Does a GP of the encounter states alone keep the size of the MPC's evasive torques?

The default GPC's SGPR reproduces only ~0.55 of the MPC's torque at encounter states (the *gain*
of ``benchmarks/imitation.py``): one set of hyperparameters and one learnt noise variance serve
the smooth tracking states (70 % of the data) and the sharp evasive pulses alike. This fits an
SGPR with the run's fit configuration on the training environments' MPC states with the obstacle
within ``--near`` m only (its own ML-II), for each ``--m``, and reports its learnt noise, the gain
and the torque RMSE at the encounter states in sample and held out, beside the run's own model.
Offline only: no closed loop (a controller that blends it with a tracking GP is not built yet).

``python benchmarks/encounter_expert.py RUN_DIR [--m 512,1024] [--near 1.5]`` writes
``benchmarks/results/encounter_expert.md``. A fit takes ~2 min (m = 512) to ~6 min (m = 1024) here.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from imitation import RESULTS, gain, load_run, states  # noqa: E402

from gpcjax.gp import fit as gpfit  # noqa: E402
from gpcjax.runio import write_text  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--m", default="512,1024", help="inducing inputs of the encounter GP (comma list)")
    ap.add_argument("--near", type=float, default=1.5, help="encounter: obstacle within this (m)")
    ap.add_argument("--out", type=Path, default=RESULTS / "encounter_expert.md")
    args = ap.parse_args(argv)
    rp, ctrl, model, ds, train, test = load_run(args.run_dir)
    Xtr, Ytr, dtr, _ = states(ds, ctrl.spec, train)
    Xte, Yte, dte, _ = states(ds, ctrl.spec, test)
    sets = (
        ("in sample", Xtr[dtr < args.near], Ytr[dtr < args.near]),
        ("held out", Xte[dte < args.near], Yte[dte < args.near]),
    )

    def row(label: str, mdl: gpfit.GPModel, secs: str) -> str:
        cells = [label, " / ".join(f"{v:.3f}" for v in gpfit.hyperparameters(mdl)["noise"])]
        for _, X, Y in sets:
            p = np.asarray(gpfit.predict(mdl, X)[0])
            cells += [" / ".join(f"{g:.2f}" for g in gain(p, Y)), f"{np.sqrt(np.mean((p - Y) ** 2)):.4f}"]
        line = "| " + " | ".join([*cells, secs]) + " |"
        print(line, flush=True)
        return line

    lines = [
        "# A GP of the encounter states alone (`benchmarks/encounter_expert.py`)",
        "",
        f"`python benchmarks/encounter_expert.py {args.run_dir} --m {args.m} --near {args.near}` on this 2-core CPU. "
        f"Encounter states: obstacle within {args.near} m; {len(sets[0][1])} of the {len(train)} training "
        f"environments' MPC states, {len(sets[1][1])} held out ({len(test)} environments). Gain: least-squares slope "
        "of the GP's torque on the MPC's (left / right wheel; 1 = the size of the MPC's actions). Noise: learnt "
        "noise variance in standardised units. The run's own model also carries its DAgger states.",
        "",
        "| model | noise | gain in sample | RMSE in sample (N·m) | gain held out | RMSE held out (N·m) | fit s |",
        "|---|---|---|---|---|---|---|",
        row(f"the run's model (m = {ctrl.n_support}, every state)", model, "—"),
    ]
    X_enc, Y_enc = sets[0][1], sets[0][2]
    for m in (int(v) for v in args.m.split(",")):
        t0 = time.perf_counter()
        em, _ = gpfit.fit(X_enc, Y_enc, replace(rp.gp, n_inducing=m), progress=False)
        lines.append(row(f"encounter states only, m = {m}", em, f"{time.perf_counter() - t0:.0f}"))
    write_text(args.out, "\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
