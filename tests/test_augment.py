"""Sensitivity-augmented data: the first-order labels against OCPs re-solved at the perturbed states
(second-order error), the perturbation along the constraint manifold, and the plumbing."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gpcjax import augment as A
from gpcjax import dynamics as D
from gpcjax import mpc
from gpcjax.cost import CostParams
from gpcjax.features import FeatureSpec, features

ROBOT, COST = D.DDMRParams(), CostParams()
TIGHT = mpc.MPCParams()._replace(solver="newton", iters=100, tol=1e-11)  # the OCP solved to round-off
SPEC = FeatureSpec()


@pytest.fixture(scope="module")
def states(encounter_closed_loop):
    """The closed loop's states through the encounter as labelled states."""
    rec = encounter_closed_loop
    T = rec.tau.shape[1]
    return A.from_closed_loops(rec.x[:, :T], rec.obs_ref, rec.obstacle[:, :T], rec.tau, TIGHT.horizon, TIGHT.tau_max)


def test_from_closed_loops_by_hand():
    tau = np.arange(2 * 4 * 2, dtype=float).reshape(2, 4, 2) * 0.01
    lab = A.from_closed_loops(np.zeros((2, 4, 10)), np.zeros((2, 4, 3, 8)), np.zeros((2, 4, 4)), tau, 3, 0.2)
    assert lab.warm.shape == (8, 3, 2) and lab.ref.shape == (8, 3, 8)
    np.testing.assert_allclose(lab.warm[1], np.clip(tau[0, [1, 2, 3]] / 0.2, -1, 1))  # env 0, step 1
    np.testing.assert_allclose(lab.warm[3], np.clip(tau[0, [3, 3, 3]] / 0.2, -1, 1))  # past the end: the last
    np.testing.assert_allclose(lab.u_prev[4], 0.0)  # env 1, step 0
    np.testing.assert_allclose(lab.u_prev[6], tau[1, 1] / 0.2)


def test_lift_stays_on_the_manifold_and_moves_as_asked(states):
    x = jnp.asarray(states.x[:20])
    s = jnp.asarray(np.random.default_rng(0).normal(size=(20, 5)) * 0.1)
    xs = jax.vmap(lambda a, b: A.lift(ROBOT, a, b))(x, s)
    np.testing.assert_allclose(jax.vmap(lambda a: A.lift(ROBOT, a, jnp.zeros(5)))(x), x, atol=1e-12)
    # the velocities are the manifold's for the wheel rates (q̇ = S(q) η)
    want = jax.vmap(lambda a: D.velocity_map(ROBOT, a[:5]) @ a[8:10])(xs)
    np.testing.assert_allclose(xs[:, 5:10], want, atol=1e-12)
    v0, w0 = jax.vmap(lambda a: jnp.stack(D.body_rates(ROBOT, a[8:10])))(x).T
    v1, w1 = jax.vmap(lambda a: jnp.stack(D.body_rates(ROBOT, a[8:10])))(xs).T
    np.testing.assert_allclose(v1 - v0, s[:, 3], atol=1e-12)
    np.testing.assert_allclose(w1 - w0, s[:, 4], atol=1e-12)
    th = x[:, 2]
    lateral = -jnp.sin(th) * (xs[:, 0] - x[:, 0]) + jnp.cos(th) * (xs[:, 1] - x[:, 1])
    np.testing.assert_allclose(lateral, s[:, 1], atol=1e-12)
    np.testing.assert_allclose(xs[:, 2] - th, s[:, 2], atol=1e-12)


@pytest.mark.slow  # an option, off by default: in the full suite (~55 s: tight re-solves and their trace)
def test_first_order_labels_match_resolved_ocps_to_second_order(states):
    """At the perturbed states the OCP re-solved to round-off gives torques that the first-order
    labels match with an error that falls ~4x when the perturbation halves, and that is small
    against the change they predict (instances whose torques are free and stay inside the box)."""
    dist = np.linalg.norm(states.x[:, :2] - states.obstacle[:, :2], axis=1)
    rows = np.nonzero(dist < 1.5)[0][::7][:24]
    sub = A.Labelled(*(jnp.asarray(a[rows]) for a in states))
    v = np.random.default_rng(1).normal(size=(rows.size, 1, 5)) * np.array([1.0, 1.0, 1.0, 0.3, 1.0])
    # labels: the tight solution's own first torque (the fixture's came from the default solver)
    data = mpc.OCPData(sub.x, sub.ref[:, : TIGHT.horizon + 1], sub.obstacle, sub.u_prev)
    U, _, _ = mpc.solve_batch(TIGHT, ROBOT, COST, data, sub.warm)
    tau = TIGHT.tau_max * U[:, 0]
    sub = sub._replace(tau=tau, warm=U)
    fn = jax.jit(jax.vmap(lambda *a: A.copies(TIGHT, ROBOT, COST, SPEC, *a)))
    errs, moved = [], None
    for h in (4e-3, 2e-3):
        xs, feats, labels, ok = fn(*sub, jnp.asarray(h * v))
        assert bool(ok.all())
        direct = jax.vmap(lambda a, r, o: features(SPEC, a, r, o))(xs[:, 0], sub.ref, sub.obstacle)
        np.testing.assert_allclose(feats[:, 0], direct, atol=1e-12)
        moved_data = data._replace(x0=xs[:, 0])
        Uh, _, fb = mpc.solve_batch(TIGHT, ROBOT, COST, moved_data, U)
        assert not bool(fb.any())
        true = TIGHT.tau_max * Uh[:, 0]
        errs.append(np.abs(np.asarray(true - labels[:, 0])).max(axis=1))
        if moved is None:
            moved = np.abs(np.asarray(true - tau)).max(axis=1)
            inside = np.all(np.abs(np.asarray(true)) < 0.98 * TIGHT.tau_max, axis=1) & (moved > 1e-6)
            inside &= np.all(np.abs(np.asarray(tau)) < 0.98 * TIGHT.tau_max, axis=1)
    assert inside.sum() >= 10
    ratio = errs[1][inside] / errs[0][inside]
    assert np.median(ratio) < 0.35, np.sort(ratio)  # second order: 0.25
    assert np.median(errs[0][inside] / moved[inside]) < 0.05


@pytest.mark.slow  # an option, off by default: in the full suite
def test_augment_counts_copies_of_encounter_states_only(states):
    n_enc = int((np.linalg.norm(states.x[:, :2] - states.obstacle[:, :2], axis=1) < 1.5).sum())
    ap = A.AugmentParams(copies=2)
    X, Y, st = A.augment(ap, mpc.MPCParams(), ROBOT, COST, SPEC, states)
    assert st["augment_states"] == n_enc > 0
    assert st["augment_points"] == 2 * st["augment_used"] == X.shape[0] == Y.shape[0]
    assert st["augment_used"] >= 0.8 * n_enc  # the default solver's labels re-solve to the same torque
    assert X.shape[1] == SPEC.dim and np.abs(Y).max() <= mpc.MPCParams().tau_max
    X0, Y0, st0 = A.augment(ap._replace(copies=0), mpc.MPCParams(), ROBOT, COST, SPEC, states)
    assert X0.shape == (0, SPEC.dim) and st0["augment_points"] == 0


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("copies", -1, "gpc.augment_copies"),
        ("distance", 0.0, "gpc.augment_distance"),
        ("scales", (0.1,), "gpc.augment_scales"),
    ],
)
def test_bad_augment_params_are_rejected(field, value, match):
    with pytest.raises(ValueError, match=match):
        A.validate(A.AugmentParams()._replace(**{field: value}))
