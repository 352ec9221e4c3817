"""Sensitivities of the MPC's decision against finite differences of re-solved OCPs (our tight
Newton solve and scipy's SLSQP) and the features' chain rule against finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gpcjax import dynamics as D
from gpcjax import mpc, slsqp
from gpcjax import robot as robots
from gpcjax import sensitivity as SE
from gpcjax.cost import CostParams
from gpcjax.features import FeatureSpec, features

ROBOT, COST = robots.ddmr(), CostParams()
MP = mpc.MPCParams()
TIGHT = MP._replace(solver="newton", iters=100, tol=1e-11)  # the same OCP, solved to round-off
FIELDS = ("x0", "obstacle", "ref")


def directions(data: mpc.OCPData, seed: int) -> dict[str, np.ndarray]:
    """A random perturbation direction per parameter field and instance (not the wheel angles of
    x0, which nothing depends on)."""
    rng = np.random.default_rng(seed)
    out = {f: rng.normal(size=np.shape(getattr(data, f))) for f in FIELDS}
    out["x0"][..., 3:5] = 0.0
    return out


def along(J: jax.Array, v: np.ndarray) -> np.ndarray:
    """The Jacobians ``J`` (K, N, 2, *p) applied to directions ``v`` (K, *p): (K, N, 2)."""
    K = v.shape[0]
    return np.einsum("knap,kp->kna", np.asarray(J).reshape(K, *J.shape[1:3], -1), v.reshape(K, -1))


@pytest.fixture(scope="module")
def solved(encounter_closed_loop):
    """40 instances the closed-loop MPC met through an encounter, re-solved to round-off from the
    MPC's own solution, with their sensitivities."""
    e, t = np.meshgrid(np.arange(8), [10, 22, 26, 30, 34], indexing="ij")
    data, _ = mpc.instances_from_record(encounter_closed_loop, MP, e.ravel(), t.ravel() + 1)
    U0 = encounter_closed_loop.info["U"][e.ravel(), t.ravel() + 1]
    U, _, fb = mpc.solve_batch(TIGHT, ROBOT, COST, data, U0)
    assert not bool(fb.any())
    sens = jax.jit(jax.vmap(lambda d, u: SE.solution_sensitivity(MP, ROBOT, COST, d, u)))(data, U)
    return data, U, sens


def test_sensitivity_matches_finite_differences_of_resolved_ocps(solved):
    """Directional derivatives of the re-solved solution (central differences, h = 1e-5) in x0,
    the obstacle and the reference agree with the implicit-function theorem's to 1e-3 on every
    instance where the active set is strict (the bound-held variables have a clear multiplier),
    including instances with bounds active."""
    data, U, sens = solved
    K = U.shape[0]
    strict = np.asarray((sens.min_multiplier > 1e-3) & (sens.min_curvature > 0))
    assert strict.sum() >= 30 and np.asarray(sens.active.any(axis=(1, 2)) & strict).sum() >= 3
    assert float(jnp.max(sens.stationarity)) < 1e-6
    h, v = 1e-5, directions(data, 0)
    for f in FIELDS:  # batches of the fixture's shape: the tight solve traced once
        Up, _, _ = mpc.solve_batch(TIGHT, ROBOT, COST, data._replace(**{f: getattr(data, f) + h * v[f]}), U)
        Um, _, _ = mpc.solve_batch(TIGHT, ROBOT, COST, data._replace(**{f: getattr(data, f) - h * v[f]}), U)
        fd = np.asarray(Up - Um) / (2 * h)
        pred = along(getattr(sens.dz, f), v[f])
        # relative to the derivative, with a floor for one that is ~0 (an obstacle far ahead): the re-solves'
        # round-off (~1e-12 in the scaled torques) over the step
        err = np.linalg.norm((pred - fd).reshape(K, -1), axis=1)
        bound = 1e-3 * np.linalg.norm(fd.reshape(K, -1), axis=1) + 1e-12 / h
        assert np.all(err[strict] <= bound[strict]), (f, np.sort((err - bound)[strict])[-3:])
    # at the default r_du = 0 the last applied input enters no term: its sensitivity is zero
    assert float(jnp.abs(sens.dz.u_prev).max()) == 0.0


def test_bound_held_variables_do_not_move(solved):
    _, _, sens = solved
    for leaf in jax.tree.leaves(sens.dz):
        moved = jnp.abs(leaf.reshape(*leaf.shape[:3], -1)).max(axis=-1)
        assert float(jnp.where(sens.active, moved, 0.0).max()) == 0.0


# SLSQP at ftol 1e-14 places the scaled solution to ~1e-7 (√ftol); a central difference with step h
# turns that into an absolute error of ~τ_max · 1e-7 / h in the applied torque's derivative
SLSQP_Z_ERROR = 1e-7


def decision_picks(sens: SE.Sensitivity) -> tuple[list[int], list[int]]:
    """Instances for the SLSQP check: those whose applied torque has one component held at its
    bound and one free (a derivative of exactly zero beside a non-zero one), on a clear active set,
    and those with no active bound at all."""
    applied = np.asarray(sens.active[:, 0, :]).sum(axis=1)
    clear = np.asarray(sens.min_multiplier > 1e-3)
    none = np.flatnonzero(~np.asarray(sens.active.any(axis=(1, 2))))
    return np.flatnonzero((applied == 1) & clear)[:2].tolist(), none[:2].tolist()


def test_decision_sensitivity_agrees_with_slsqp_resolves(solved):
    """The applied torque's derivative in x0 against SLSQP (exact gradients, ftol 1e-14)
    re-solved at x0 ± h v from the same warm start: on instances with one applied torque held at
    its bound (derivative exactly 0) and the other free, and on instances with no active bound.
    The tolerance is the central difference's own error (SLSQP's solution accuracy over h), not a
    fraction of the derivative, which can be zero."""
    data, U, sens = solved
    dtau = SE.decision_sensitivity(sens, MP.tau_max)
    held, free = decision_picks(sens)
    assert len(held) >= 1 and len(free) == 2, (held, free)
    h, v = 1e-4, directions(data, 1)["x0"]
    atol = MP.tau_max * SLSQP_Z_ERROR / h
    nonzero = 0
    for k in [*held, *free]:
        d = jax.tree.map(lambda a: a[k], data)
        up, _, rp = slsqp.solve_slsqp(MP, ROBOT, COST, d._replace(x0=d.x0 + h * v[k]), U[k], ftol=1e-14)
        um, _, rm = slsqp.solve_slsqp(MP, ROBOT, COST, d._replace(x0=d.x0 - h * v[k]), U[k], ftol=1e-14)
        assert rp["success"] and rm["success"]
        fd = MP.tau_max * (up[0] - um[0]) / (2 * h)
        pred = np.asarray(dtau.x0[k]) @ v[k]
        np.testing.assert_allclose(pred, fd, rtol=5e-3, atol=atol, err_msg=f"instance {k}")
        held_k = np.asarray(sens.active[k, 0])
        assert np.all(pred[held_k] == 0.0)
        nonzero += int(np.sum(np.abs(pred[~held_k]) > 100 * atol))
    # the check compares derivatives well above its tolerance, not only zeros against noise
    assert nonzero >= len(held) + 3, nonzero


def test_vmap_changes_nothing(solved):
    data, U, sens = solved
    one = jax.jit(lambda d, u: SE.solution_sensitivity(MP, ROBOT, COST, d, u))(jax.tree.map(lambda a: a[3], data), U[3])
    for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(jax.tree.map(lambda a: a[3], sens)), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
    # the batched decision sensitivity row by row: the same arithmetic on the same input
    row = jax.tree.map(lambda a: a[3], sens)
    batched, single = SE.decision_sensitivity(sens, MP.tau_max), SE.decision_sensitivity(row, MP.tau_max)
    for a, b in zip(jax.tree.leaves(single), jax.tree.leaves(batched), strict=True):
        np.testing.assert_array_equal(a, b[3])


def test_feature_slope_chain_rule(solved):
    """``∂f/∂p`` against central differences of the features; a decision sensitivity that is an
    exact linear function of the features' (``J_τ = A J_f``) is recovered with zero residual."""
    spec = FeatureSpec()
    data, _, sens = solved
    d = jax.tree.map(lambda a: a[5], data)
    jf = jax.jacfwd(lambda x: features(spec, x, d.ref, d.obstacle))(d.x0)
    h = 1e-6
    f = jax.jit(lambda x: features(spec, x, d.ref, d.obstacle))
    fd = np.stack([(f(d.x0.at[i].add(h)) - f(d.x0.at[i].add(-h))) / (2 * h) for i in range(10)], axis=1)
    np.testing.assert_allclose(jf, fd, rtol=1e-6, atol=1e-8)
    A = jax.random.normal(jax.random.PRNGKey(0), (2, spec.dim))
    jo = jax.jacfwd(lambda o: features(spec, d.x0, d.ref, o))(d.obstacle)
    dtau = SE.decision_sensitivity(jax.tree.map(lambda a: a[5], sens), MP.tau_max)
    G, res = SE.feature_slope(spec, d, dtau._replace(x0=A @ jf, obstacle=A @ jo))
    assert float(res) < 1e-10
    Jf = jnp.concatenate([jf, jo], axis=1)
    np.testing.assert_allclose(G @ Jf, A @ Jf, atol=1e-9)
    # the real decision: the features see its dependence on the state and the obstacle
    _, res = SE.feature_slope(spec, d, dtau)
    assert 0.0 <= float(res) < 0.1


def test_feature_slope_rejects_bad_input(solved):
    data, _, sens = solved
    d = jax.tree.map(lambda a: a[0], data)
    dtau = SE.decision_sensitivity(jax.tree.map(lambda a: a[0], sens), MP.tau_max)
    with pytest.raises(ValueError, match="wrt"):
        SE.feature_slope(FeatureSpec(), d, dtau, wrt=("u_prev",))
    with pytest.raises(ValueError, match="preview"):
        SE.feature_slope(FeatureSpec(preview=(0, 20)), d, dtau)


def test_lift_stays_on_the_manifold_and_moves_as_asked(solved):
    x = solved[0].x0[:20]
    s = jnp.asarray(np.random.default_rng(0).normal(size=(20, 5)) * 0.1)
    xs = jax.vmap(lambda a, b: SE.lift(ROBOT, a, b))(x, s)
    np.testing.assert_allclose(jax.vmap(lambda a: SE.lift(ROBOT, a, jnp.zeros(5)))(x), x, atol=1e-12)
    want = jax.vmap(lambda a: D.velocity_map(ROBOT.params, a[:5]) @ a[8:10])(xs)  # q̇ = S(q) η
    np.testing.assert_allclose(xs[:, 5:10], want, atol=1e-12)
    rates = lambda a: jnp.stack(D.body_rates(ROBOT.params, a[8:10]))  # noqa: E731
    np.testing.assert_allclose(jax.vmap(rates)(xs) - jax.vmap(rates)(x), s[:, 3:5], atol=1e-12)
    th = x[:, 2]
    lateral = -jnp.sin(th) * (xs[:, 0] - x[:, 0]) + jnp.cos(th) * (xs[:, 1] - x[:, 1])
    np.testing.assert_allclose(lateral, s[:, 1], atol=1e-12)
    np.testing.assert_allclose(xs[:, 2] - th, s[:, 2], atol=1e-12)
