"""In-sample diagnostic run before the rule: does the posterior take the slopes, and at what cost to the values?

    python studies/derivative_obs/insample.py

Seed 0, env split, the cached first fit (the MPC's training data only): the encounter states among the first
4,000 training states, their MPC slopes along the manifold directions (``study.slopes``), and the posterior
with them at the rule's noise (``study.with_slopes``, scale 1) and at 10× and 100× less noise. Printed: per
direction the least-squares ratio of the GP's directional derivative to the MPC's at those states, and the
torque RMSE (N·m) at the first 5,000 training states.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import study as S  # noqa: E402

from gpcjax import dataset  # noqa: E402
from gpcjax.cli import composed, enable_compilation_cache  # noqa: E402
from gpcjax.config import parse  # noqa: E402
from gpcjax.experiments import training  # noqa: E402
from gpcjax.experiments.stages import build_envs, dataset_spec  # noqa: E402
from gpcjax.gp import fit as gpfit  # noqa: E402


def ratios(model, F, V, G) -> np.ndarray:
    mean = lambda Xq: gpfit._predict_batch(model, Xq)[0]  # noqa: E731
    out = []
    for k in range(V.shape[1]):
        sl = np.asarray(jax.jvp(mean, (jnp.asarray(F),), (jnp.asarray(V[:, k]),))[1])
        out.append(np.sum(sl * G[:, k]) / np.sum(G[:, k] ** 2))
    return np.array(out)


def rmse(model, X, Y) -> np.ndarray:
    mu = np.asarray(gpfit._predict_batch(model, jnp.asarray(X))[0])
    return np.sqrt(np.mean((mu - Y) ** 2, axis=0))


def main() -> None:
    cache = Path("runs/cache").resolve()
    enable_compilation_cache(cache / "jax")
    rp = parse(composed("seed=0", f"cache_dir={cache}"))
    envs, spec = build_envs(rp), dataset_spec(rp)
    ds = dataset.generate(spec, rp.cache_dir / "datasets", progress=False)
    train, _ = training.split_rows(ds, rp.scenario, "env", rp.gpc.test_fraction, rp.seed)
    model, X, Y, states = S.replay(rp, ds, envs, train, spec, 0)
    F, V, G, stats = S.slopes(rp, {k: v[:4000] for k, v in states.items()})
    print(f"first fit: {stats['used']} of {stats['encounter_states']} encounter states among the first 4,000")
    print(f"  directions {S.SE.DIRECTIONS}")
    print(
        f"  first fit: slope ratios {np.round(ratios(model, F, V, G), 3)}, "
        f"torque RMSE {rmse(model, X[:5000], Y[:5000])}"
    )
    h0 = S.H.copy()
    for scale in (1.0, 0.1, 0.01):
        S.H = h0 / np.sqrt(scale)
        cand, check = S.with_slopes(model, X, Y, F, V, G)
        print(
            f"  with slopes, noise x{scale:g}: slope ratios {np.round(ratios(cand, F, V, G), 3)}, "
            f"torque RMSE {rmse(cand, X[:5000], Y[:5000])} (recomputation check {check:.1e})"
        )
    S.H = h0


if __name__ == "__main__":
    main()
