"""The MPC's OCP and solvers against finite differences and scipy's SLSQP (the paper's solver)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gpcjax import mpc, slsqp
from gpcjax import robot as robots
from gpcjax import scenarios as S
from gpcjax.cost import CostParams

ROBOT, COST = robots.ddmr(), CostParams()
MP = mpc.MPCParams()


def encounter_instances(envs, n, lead_steps=8, horizon=MP.horizon):
    """OCPs on the reference ``lead_steps`` before the obstacle meets it (the hard cases)."""
    rows = np.linspace(0, envs.n_envs - 1, n).astype(int)
    k = np.round(np.asarray(envs.t_meet)[rows] / 0.1).astype(int) - lead_steps
    shifted = S.time_shift(S.select(envs, rows.tolist()), k, 0.1, ROBOT)
    return mpc.OCPData(
        x0=shifted.x0, ref=shifted.ref[:, : horizon + 1], obstacle=shifted.obstacle[:, 0], u_prev=jnp.zeros((n, 2))
    )


def test_cost_gradient_matches_finite_differences(paper_envs):
    _, envs = paper_envs
    data = jax.tree.map(lambda a: a[0], encounter_instances(envs, 1))
    U = jax.random.uniform(jax.random.PRNGKey(0), (MP.horizon, 2), minval=-0.8, maxval=0.8)
    f = jax.jit(lambda z: mpc.ocp_cost(MP, ROBOT, COST, data, z.reshape(-1, 2)))
    z = U.ravel()
    g = jax.grad(f)(z)
    h = 1e-6
    fd = np.array([(f(z.at[i].add(h)) - f(z.at[i].add(-h))) / (2 * h) for i in range(z.size)])
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-7)


def test_gauss_newton_model_gradient_exact_and_curvature_psd(paper_envs):
    _, envs = paper_envs
    data = encounter_instances(envs, 5)
    mp = MP._replace(r_du=0.3)
    model = jax.jit(jax.vmap(lambda d, z: mpc.gauss_newton_model(mp, ROBOT, COST, d, z)))
    grad = jax.jit(jax.vmap(jax.grad(lambda d, z: mpc.ocp_cost(mp, ROBOT, COST, d, z.reshape(-1, 2)), argnums=1)))
    zs = jax.random.uniform(jax.random.PRNGKey(0), (5, 2 * mp.horizon), minval=-1, maxval=1)
    gs, Hs = model(data, zs)
    np.testing.assert_allclose(gs, grad(data, zs), rtol=1e-9, atol=1e-10)
    for H in Hs:
        np.testing.assert_allclose(H, H.T, atol=1e-12)
        assert jnp.linalg.eigvalsh(H).min() > 0


def test_default_solver_matches_slsqp_on_closed_loop_instances(encounter_closed_loop):
    """Instances the closed-loop MPC met while passing an obstacle, each from the warm start it
    had; SLSQP (exact gradients, ftol 1e-12) from the same warm start is the reference."""
    rec = encounter_closed_loop
    e, t = np.meshgrid(np.arange(8), [20, 25, 28, 31, 34, 38], indexing="ij")
    data, U0 = mpc.instances_from_record(rec, MP, e.ravel(), t.ravel())
    U, info, fb = mpc.solve_batch(MP, ROBOT, COST, data, U0)
    ratios = []
    for k in range(e.size):
        d = jax.tree.map(lambda a: a[k], data)
        _, c_ref, _ = slsqp.solve_slsqp(MP, ROBOT, COST, d, U0[k])
        ratios.append(float(info.cost[k]) / c_ref)
    ratios = np.array(ratios)
    assert np.mean(ratios <= 1.01) >= 0.95, np.sort(ratios)[-5:]
    assert not bool(fb.any())
    assert bool((jnp.abs(U) <= 1).all())


def test_closed_loop_passes_obstacles_without_collision(encounter_closed_loop):
    rec = encounter_closed_loop
    d = jnp.linalg.norm(rec.x[..., :2] - rec.obstacle[..., :2], axis=-1)
    assert float(d.min()) > S.ScenarioParams().collision_radius
    assert float(jnp.abs(rec.tau).max()) <= MP.tau_max + 1e-12


# newton re-solves OCPs to round-off in the sensitivity tests (fast tier); the first-order solvers,
# used by benchmarks/mpc.py only, are in the full suite (jaxopt's L-BFGS-B alone traces for ~15 s)
@pytest.mark.parametrize(
    "solver", ["newton", *(pytest.param(s, marks=pytest.mark.slow) for s in ("pgd", "lbfgsb", "adam"))]
)
def test_other_solvers_decrease_cost_and_respect_bounds(paper_envs, solver):
    _, envs = paper_envs
    data = encounter_instances(envs, 3)
    mp = MP._replace(solver=solver, iters={"newton": 8, "pgd": 100, "lbfgsb": 50, "adam": 200}[solver])
    U0 = jnp.zeros((3, mp.horizon, 2))
    U, info, fb = mpc.solve_batch(mp, ROBOT, COST, data, U0)
    c0 = jax.vmap(lambda d, u: mpc.ocp_cost(mp, ROBOT, COST, d, u))(data, U0)
    assert bool((info.cost < c0).all())
    assert bool((jnp.abs(U) <= 1 + 1e-12).all())


def test_nan_instance_falls_back_and_others_unaffected(paper_envs):
    _, envs = paper_envs
    data = encounter_instances(envs, 3)
    poisoned = data._replace(obstacle=data.obstacle.at[1, 2].set(jnp.nan))
    U0 = 0.1 * jnp.ones((3, MP.horizon, 2))
    U, info, fb = mpc.solve_batch(MP, ROBOT, COST, poisoned, U0)
    assert np.asarray(fb).tolist() == [False, True, False]
    np.testing.assert_array_equal(U[1], U0[1])  # fell back to the clipped warm start
    clean, _, _ = mpc.solve_batch(MP, ROBOT, COST, data, U0)
    np.testing.assert_allclose(U[np.array([0, 2])], clean[np.array([0, 2])], atol=1e-12)


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("horizon", 0, "mpc.horizon: must be >= 1"),
        ("tau_max", -0.1, "bounds"),
        ("solver", "ipopt", "mpc.solver"),
        ("encounter_dist", -1.0, "mpc.encounter_dist"),
        ("encounter_share", 0.0, "mpc.encounter_share"),
        ("encounter_iters", 0, "mpc.encounter_iters"),
    ],
)
def test_bad_settings_rejected_before_compute(field, value, match):
    with pytest.raises(ValueError, match=match):
        mpc.mpc_policy(MP._replace(**{field: value}))


def test_nan_in_state_or_reference_rejected(paper_envs):
    sp, envs = paper_envs
    bad = envs._replace(ref=envs.ref.at[7, 3, 1].set(jnp.nan))
    with pytest.raises(ValueError, match=r"environment 7 \(batch row 7\): ref"):
        S.check_finite(bad)
    d = jax.tree.map(lambda a: a[0], encounter_instances(envs, 1))
    with pytest.raises(ValueError, match="x0 contains NaN"):
        mpc.check_data(d._replace(x0=d.x0.at[2].set(jnp.nan)), MP.horizon)


def test_settings_from_text_cast_to_each_fields_type():
    """A benchmark's ``key=value`` arguments: each value cast to its field's type, ``null`` → None; an
    unknown key or a bad value is named."""
    mp = mpc.replace_from_text(MP, {"iters": "8", "encounter_dist": "null", "turn": "0.3", "solver": "newton"})
    assert (mp.iters, mp.encounter_dist, mp.turn, mp.solver) == (8, None, 0.3, "newton")
    assert mpc.replace_from_text(mp, {"encounter_dist": "1.5"}).encounter_dist == 1.5
    with pytest.raises(ValueError, match="'foo' is not an MPCParams field"):
        mpc.replace_from_text(MP, {"foo": "1"})
    with pytest.raises(ValueError, match="mpc.starts"):
        mpc.replace_from_text(MP, {"starts": "2"})
