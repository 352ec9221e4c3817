"""The first fit's bound, held-out NRMSE and seconds by optimiser and step budget (seed 0, env split, the
default's data set from the cache): ``python studies/training_cost/first_fit_budget.py > first_fit_budget.jsonl``.
``obj``: the bound per point on the ML-II subset after the last step, per torque; ``obj_at``: before step k."""

import json
import time
from pathlib import Path

import gpcjax

BUDGETS = (("adam", 100), ("lbfgs", 30), ("lbfgs", 60), ("adam", 200))


def main() -> None:
    gpcjax.setup()
    from gpcjax import dataset
    from gpcjax.cli import composed
    from gpcjax.config import parse
    from gpcjax.experiments import stages, training
    from gpcjax.gp import fit as F

    rp = parse(composed("cache_dir=runs/cache"))
    ds, _ = stages.dataset_stage(rp, Path("runs/first_fit_budget"), figures=False)
    train, test = training.split_rows(ds, rp.scenario, rp.gpc.split, rp.gpc.test_fraction, rp.seed)
    X, Y = dataset.training_arrays(ds, rp.features, train)
    Xt, Yt = dataset.training_arrays(ds, rp.features, test)
    for opt, steps in BUDGETS:
        t = time.perf_counter()
        model, rep = F.fit(X, Y, F.FitConfig(optimizer=opt, steps=steps), progress=False)
        sec = time.perf_counter() - t
        acc = training.gp_accuracy(model, Xt, Yt)
        ob = rep.objective
        row = {
            "opt": opt,
            "steps": steps,
            "s": round(sec, 1),
            "obj": ob[-1].round(4).tolist(),
            "obj_at": {k: ob[min(k, len(ob) - 1)].round(4).tolist() for k in (10, 25, 50, 100, 150)},
            "acc": {k: round(v, 4) for k, v in acc.items()},
        }
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
