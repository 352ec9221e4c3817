"""The deterministic pieces of the package against arrays stored when they were checked bit for bit
(``benchmarks/golden.py``): the scenarios, both robots' steps, the MPC's objective and its Gauss-Newton model
at fixed instances and the GP's features. Bits depend on the CPU (another one rounds differently), so this
compares to rtol 1e-10; a change of arithmetic moves them far more.

Regenerate (after a change that is meant to change them, with the reason in the commit):
``python tests/test_reference_arrays.py --write``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

STORED = Path(__file__).resolve().parent / "data" / "reference_arrays.npz"


def compute() -> dict[str, np.ndarray]:
    import jax
    import jax.numpy as jnp

    from gpcjax import features, mpc, scenarios
    from gpcjax import robot as robots
    from gpcjax.cost import CostParams

    out = {}
    ddmr, holo = robots.ddmr(), robots.make("holonomic")
    sp = scenarios.ScenarioParams()
    envs = scenarios.make_envs(sp, ddmr)
    rows = np.arange(0, 90, 9)
    out["scenario_ref"] = np.asarray(envs.ref[rows, ::20])
    out["scenario_obstacle"] = np.asarray(envs.obstacle[rows, ::20])
    out["scenario_x0"] = np.asarray(envs.x0)
    out["scenario_t_meet"] = np.asarray(envs.t_meet)
    rng = np.random.default_rng(2026)
    for name, r in (("ddmr", ddmr), ("holonomic", holo)):
        x0 = jax.vmap(r.start)(envs.ref[rows, 40])
        u = jnp.asarray(rng.uniform(-0.2, 0.2, (len(rows), r.nu)))
        out[f"step_{name}"] = np.asarray(jax.jit(jax.vmap(lambda x, uu: r.step(x, uu, 0.1)))(x0, u))
    mp, cp = mpc.MPCParams(), CostParams()
    for name, r in (("ddmr", ddmr), ("holonomic", holo)):
        renv = scenarios.make_envs(sp, r)
        t = np.clip(np.round(np.asarray(renv.t_meet)[rows] / sp.dt).astype(int) - 6, 0, None)
        ref = jnp.stack([renv.ref[e, k : k + mp.horizon + 1] for e, k in zip(rows, t)])
        data = mpc.OCPData(
            x0=jax.vmap(r.start)(ref[:, 0]),
            ref=ref,
            obstacle=renv.obstacle[rows, t],
            u_prev=jnp.zeros((len(rows), r.nu)),
        )
        z = jnp.asarray(rng.uniform(-0.7, 0.7, (len(rows), mp.horizon * r.nu)))
        cost = jax.jit(jax.vmap(lambda d, zz: mpc.ocp_cost(mp, r, cp, d, zz.reshape(mp.horizon, r.nu))))
        model = jax.jit(jax.vmap(lambda d, zz: mpc.gauss_newton_model(mp, r, cp, d, zz)))
        g, H = model(data, z)
        out[f"ocp_cost_{name}"] = np.asarray(cost(data, z))
        out[f"gn_grad_{name}"], out[f"gn_curvature_{name}"] = np.asarray(g), np.asarray(H)
    x = envs.x0[rows] + jnp.asarray(rng.normal(0, 0.1, (len(rows), 10)))
    ref = envs.ref[rows, 100:111]
    ob = envs.obstacle[rows, 100].at[:, :2].set(x[:, :2] + jnp.asarray(rng.normal(0, 0.5, (len(rows), 2))))
    out["features_default"] = np.asarray(features.batch(features.FeatureSpec(), x, ref, ob))
    return out


def test_deterministic_pieces_equal_the_stored_arrays():
    stored = np.load(STORED)
    got = compute()
    assert sorted(stored.files) == sorted(got)
    for k in stored.files:
        np.testing.assert_allclose(got[k], stored[k], rtol=1e-10, atol=1e-12, err_msg=k)


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        raise SystemExit(__doc__)
    STORED.parent.mkdir(exist_ok=True)
    np.savez_compressed(STORED, **compute())
    print(f"wrote {STORED}")
