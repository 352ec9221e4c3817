"""DDMR dynamics against independent references: the paper's λ form, invariants, convergence order."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gpcjax import dynamics as D

P = D.DDMRParams()


def random_manifold_states(key, n):
    k1, k2, k3, k4 = jax.random.split(key, 4)
    pose = jax.random.uniform(k1, (n, 3), minval=-3.0, maxval=3.0)
    v = jax.random.uniform(k2, (n,), minval=-1.0, maxval=1.0)
    om = jax.random.uniform(k3, (n,), minval=-2.0, maxval=2.0)
    wheels = jax.random.uniform(k4, (n, 2), minval=-10.0, maxval=10.0)
    return jax.vmap(lambda p, a, b, w: D.state_on_manifold(P, p, a, b, w))(pose, v, om, wheels)


def test_reduced_form_equals_manipulator_form():
    xs = random_manifold_states(jax.random.PRNGKey(0), 1000)
    taus = jax.random.uniform(jax.random.PRNGKey(1), (1000, 2), minval=-0.5, maxval=0.5)
    qdd_m = jax.vmap(lambda x, u: D.qdd_manipulator(P, x[:5], x[5:], u))(xs, taus)
    qdd_r = jax.vmap(lambda x, u: D.qdd_reduced(P, x[:5], x[5:], u))(xs, taus)
    err = jnp.max(jnp.abs(qdd_m - qdd_r) / (1.0 + jnp.abs(qdd_m)))
    assert err < 1e-10, err


def test_reduced_mass_matrix_is_constant_and_matches_projection():
    xs = random_manifold_states(jax.random.PRNGKey(2), 50)
    for x in xs:
        S = D.velocity_map(P, x[:5])
        np.testing.assert_allclose(S.T @ D.mass_matrix(P, x[:5]) @ S, D.reduced_mass_matrix(P), atol=1e-14)
        np.testing.assert_allclose(D.constraint_matrix(P, x[:5]) @ S, 0.0, atol=1e-15)


def test_mass_matrix_symmetric_positive_definite():
    for x in random_manifold_states(jax.random.PRNGKey(3), 20):
        M = D.mass_matrix(P, x[:5])
        np.testing.assert_allclose(M, M.T)
        assert jnp.linalg.eigvalsh(M).min() > 0


def test_constraint_holds_to_roundoff_over_10s():
    x0 = random_manifold_states(jax.random.PRNGKey(4), 1)[0]
    taus = 0.2 * jnp.sin(jnp.linspace(0, 20, 1000))[:, None] * jnp.array([1.0, -0.6])
    xs = D.rollout(P, x0, taus, 0.01)
    viol = jax.vmap(lambda x: D.constraint_matrix(P, x[:5]) @ x[5:])(xs)
    assert jnp.max(jnp.abs(viol)) < 1e-12


def test_zero_torque_energy_drift_below_1e9_over_10s():
    x0 = D.state_on_manifold(P, jnp.array([0.0, 0.0, 0.3]), 0.5, 1.0)
    xs = D.rollout(P, x0, jnp.zeros((1000, 2)), 0.01)
    ke = jax.vmap(lambda x: D.kinetic_energy(P, x))(xs)
    drift = jnp.max(jnp.abs(ke - ke[0])) / ke[0]
    assert drift < 1e-9, drift


def test_manipulator_form_conserves_energy_too():
    x0 = D.state_on_manifold(P, jnp.array([0.0, 0.0, 0.3]), 0.5, 1.0)
    xs = D.rollout(P, x0, jnp.zeros((1000, 2)), 0.01, form="manipulator")
    ke = jax.vmap(lambda x: D.kinetic_energy(P, x))(xs)
    assert jnp.max(jnp.abs(ke - ke[0])) / ke[0] < 1e-8


@pytest.mark.parametrize("integrator,order", [("rk4", 4.0), ("euler", 1.0)])
def test_observed_convergence_order(integrator, order):
    x0 = D.state_on_manifold(P, jnp.array([0.1, -0.2, 0.4]), 0.4, 0.8)
    T = 2.0
    tau = jnp.array([0.05, -0.12])

    def final(n, integ):
        return D.rollout(P, x0, jnp.tile(tau, (n, 1)), T / n, integrator=integ)[-1]

    ref = final(4096, "rk4")
    errs = [float(jnp.linalg.norm(final(n, integrator) - ref)) for n in (20, 40, 80)]
    observed = np.log2(errs[0] / errs[1]), np.log2(errs[1] / errs[2])
    assert abs(observed[1] - order) < 0.25, (errs, observed)


def test_rotating_start_pose_rotates_trajectory():
    alpha = 0.7
    x0 = D.state_on_manifold(P, jnp.array([0.5, 0.2, 0.1]), 0.3, 0.5)
    c, s = np.cos(alpha), np.sin(alpha)
    R = jnp.array([[c, -s], [s, c]])
    pose_rot = jnp.concatenate([R @ x0[:2], x0[2:3] + alpha])
    x0r = D.state_on_manifold(P, pose_rot, 0.3, 0.5)
    taus = 0.1 * jnp.cos(jnp.linspace(0, 6, 300))[:, None] * jnp.array([1.0, 0.3])
    xs, xr = D.rollout(P, x0, taus, 0.01), D.rollout(P, x0r, taus, 0.01)
    np.testing.assert_allclose(xr[:, :2], xs[:, :2] @ R.T, atol=1e-12)
    np.testing.assert_allclose(xr[:, 2], xs[:, 2] + alpha, atol=1e-12)


def test_opposite_torques_drive_straight_forward():
    x0 = D.state_on_manifold(P, jnp.array([0.0, 0.0, 0.5]), 0.0, 0.0)
    xs = D.rollout(P, x0, jnp.tile(jnp.array([-0.1, 0.1]), (200, 1)), 0.01)
    np.testing.assert_allclose(xs[:, 2], 0.5, atol=1e-13)  # heading unchanged
    disp = xs[-1, :2]
    assert disp @ jnp.array([np.cos(0.5), np.sin(0.5)]) > 0.1  # forward along the heading
    assert abs(disp @ jnp.array([-np.sin(0.5), np.cos(0.5)])) < 1e-12  # no sideways motion


def test_equal_torques_turn_on_the_spot():
    # exact spot turn needs the centre of mass on the axle (d = 0); with d > 0 the chassis'
    # centrifugal pull moves the axle along the heading, slightly
    p0 = P._replace(d=0.0)
    x0 = D.state_on_manifold(p0, jnp.array([0.3, 0.4, 0.0]), 0.0, 0.0)
    xs = D.rollout(p0, x0, jnp.tile(jnp.array([0.05, 0.05]), (200, 1)), 0.01)
    np.testing.assert_allclose(xs[:, :2], np.broadcast_to(x0[:2], (201, 2)), atol=1e-13)
    assert xs[-1, 2] < -0.5  # θ̇ = −ρ/(2W)(φ̇1 + φ̇2): positive equal torques turn clockwise


def test_vmap_equals_loop_and_jit_equals_eager():
    xs = random_manifold_states(jax.random.PRNGKey(5), 8)
    taus = jax.random.uniform(jax.random.PRNGKey(6), (8, 2), minval=-0.2, maxval=0.2)
    batched = jax.vmap(lambda x, u: D.step(P, x, u, 0.1))(xs, taus)
    looped = jnp.stack([D.step(P, x, u, 0.1) for x, u in zip(xs, taus)])
    jitted = jax.jit(D.step, static_argnames=("dt", "form", "integrator"))(P, xs[0], taus[0], dt=0.1)
    np.testing.assert_allclose(batched, looped, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(jitted, looped[0], rtol=1e-13, atol=1e-15)


def test_second_call_does_not_recompile():
    f = jax.jit(D.step, static_argnames=("dt", "form", "integrator"))
    xs = random_manifold_states(jax.random.PRNGKey(7), 2)
    f(P, xs[0], jnp.array([0.1, 0.0]), dt=0.1).block_until_ready()
    f(P, xs[1], jnp.array([0.0, 0.2]), dt=0.1).block_until_ready()
    f(P._replace(m_B=2.0), xs[1], jnp.array([0.0, 0.2]), dt=0.1).block_until_ready()
    assert f._cache_size() == 1
