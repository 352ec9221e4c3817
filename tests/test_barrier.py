"""The control-barrier safety filter against independent references: the barrier condition
against automatic Lie derivatives through the manipulator form, the closed-form projection
against scipy's SLSQP, and the closed loop of a tracker that ignores the obstacle."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import minimize

import gpcjax  # noqa: F401  (x64, devices)
from gpcjax import barrier, dynamics, policies, scenarios, sim
from gpcjax import robot as robots
from gpcjax.cost import CostParams

ROBOT = robots.ddmr()
BP = barrier.BarrierParams()


def random_state(rng: np.random.Generator) -> jax.Array:
    return dynamics.state_on_manifold(ROBOT.params, jnp.array(rng.normal(size=3)), 0.7 * rng.normal(), rng.normal())


@partial(jax.jit, static_argnums=0)
def psi2_by_autodiff(bp: barrier.BarrierParams, x, obstacle, tau):
    """``ḧ + 2γ ḣ + γ² h`` by automatic differentiation of ``h(x, t)`` along the manipulator form
    ``eq:manipulator_form`` (constraint forces and all), the obstacle moving at constant velocity."""

    def H(z):
        o = obstacle[:2] + obstacle[2:] * z[10]
        return barrier.barrier(bp, ROBOT, z[:10], jnp.concatenate([o, obstacle[2:]]))

    def F(z):
        q, qd = z[:5], z[5:10]
        return jnp.concatenate([qd, dynamics.qdd_manipulator(ROBOT.params, q, qd, tau), jnp.ones(1)])

    def LH(z):
        return jax.grad(H)(z) @ F(z)

    z = jnp.concatenate([x, jnp.zeros(1)])
    return jax.grad(LH)(z) @ F(z) + 2 * bp.gamma * LH(z) + bp.gamma**2 * H(z)


@pytest.mark.parametrize("bp", [BP, barrier.BarrierParams(radius=0.8, offset=0.25, gamma=0.7)])
def test_constraint_is_the_barriers_second_order_condition(bp):
    rng = np.random.default_rng(0)
    for _ in range(8):
        x, ob = random_state(rng), jnp.array(rng.normal(size=4))
        a, b = jax.jit(barrier.constraint, static_argnums=(0, 1))(bp, ROBOT, x, ob)
        for _ in range(2):
            tau = jnp.array(0.3 * rng.normal(size=2))
            ref = psi2_by_autodiff(bp, x, ob, tau)
            np.testing.assert_allclose(float(a @ tau - b), float(ref), rtol=1e-10, atol=1e-10)


def qp_by_slsqp(u, a, b, tau_max):
    res = minimize(
        lambda t: np.sum((t - u) ** 2),
        np.clip(u, -tau_max, tau_max),
        jac=lambda t: 2 * (t - u),
        bounds=[(-tau_max, tau_max)] * 2,
        constraints=[{"type": "ineq", "fun": lambda t: a @ t - b, "jac": lambda t: a}],
        method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 200},
    )
    assert res.success, res.message
    return res.x


def test_projection_is_the_qp_optimum():
    rng = np.random.default_rng(1)
    tau_max = 0.2
    checked = {"inactive": 0, "on_line": 0, "corner": 0, "infeasible": 0}
    for _ in range(400):
        u = rng.uniform(-tau_max, tau_max, 2)
        a = rng.normal(size=2)
        b = rng.normal() * 0.3
        got = np.asarray(barrier.project(jnp.array(u), jnp.array(a), jnp.array(b), tau_max))
        best = tau_max * np.abs(a).sum()  # the largest a·τ in the box
        if best < b:  # no torque satisfies the barrier: the one that comes closest
            np.testing.assert_allclose(got, tau_max * np.sign(a))
            checked["infeasible"] += 1
            continue
        ref = qp_by_slsqp(u, a, b, tau_max)
        np.testing.assert_allclose(got, ref, atol=2e-7)
        assert a @ got >= b - 1e-12 and np.all(np.abs(got) <= tau_max + 1e-15)
        if a @ u >= b:
            checked["inactive"] += 1
            assert np.array_equal(got, u)  # a safe torque passes unchanged, to the bit
        elif np.all(np.abs(got) < tau_max - 1e-9):
            checked["on_line"] += 1
        else:
            checked["corner"] += 1
    assert min(checked.values()) >= 10, checked  # every case of the closed form was exercised


def test_filter_changes_nothing_far_from_the_obstacle_and_is_vmap_exact():
    rng = np.random.default_rng(2)
    xs = jnp.stack([random_state(rng) for _ in range(16)])
    far = jnp.array([50.0, 50.0, 0.0, 0.0])
    taus = jnp.array(rng.uniform(-0.2, 0.2, (16, 2)))
    out, active = jax.vmap(lambda x, t: barrier.filter_torque(BP, ROBOT, x, far, t, 0.2))(xs, taus)
    assert not bool(active.any()) and np.array_equal(np.asarray(out), np.asarray(taus))
    # near: some rows filtered; the vmapped call equals the row-by-row one (to fused-multiply-add rounding)
    obs = jnp.concatenate([xs[:, :2] + jnp.array(rng.normal(size=(16, 2))) * 0.6, jnp.zeros((16, 2))], axis=1)
    f = jax.jit(jax.vmap(lambda x, o, t: barrier.filter_torque(BP, ROBOT, x, o, t, 0.2)))
    out, active = f(xs, obs, taus)
    assert 0 < int(active.sum()) < 16
    one = jax.jit(lambda x, o, t: barrier.filter_torque(BP, ROBOT, x, o, t, 0.2))
    for i in range(16):
        o_i, a_i = one(xs[i], obs[i], taus[i])
        np.testing.assert_allclose(np.asarray(out[i]), np.asarray(o_i), rtol=1e-13, atol=1e-15)
        assert bool(a_i) == bool(active[i])


def test_filter_keeps_a_tracker_that_ignores_the_obstacle_clear_of_it():
    """Every one of the 90 environments puts the obstacle on the reference: the feedback tracker
    drives into it in each; through the filter with R = 0.5 it collides in none, and its axle stays
    near the barrier's ``R − l`` = 0.4 m (measured: 0.383 / 0.399 m closest at γ = 2 / 8, with
    τ_max = 0.2 and a 0.1 s hold)."""
    bp = barrier.BarrierParams(radius=0.5, gamma=8.0)
    sp = scenarios.ScenarioParams()
    envs = scenarios.make_envs(sp, ROBOT)
    spm = sim.SimParams(tau_max=0.2)
    tp = policies.TrackerParams(robot=ROBOT.params)
    plain = sim.summarize(sim.rollout(policies.TRACKER, tp, envs, ROBOT, CostParams(), spm), sp.collision_radius)
    pol = barrier.filtered_policy(policies.TRACKER, ROBOT, bp, spm.tau_max)
    rec = sim.rollout(pol, tp, envs, ROBOT, CostParams(), spm)
    safe = sim.summarize(rec, sp.collision_radius)
    assert int(plain["collision"].sum()) == envs.n_envs
    assert int(safe["collision"].sum()) == 0
    assert float(safe["min_obstacle_distance"].min()) > 0.35
    active = np.asarray(rec.info["barrier_active"]).mean()
    assert 0 < active < 0.5  # it acts around the encounters only
