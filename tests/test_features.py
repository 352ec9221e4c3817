"""GP input features: invariances of the body frame, the obstacle proximity weighting, batching."""

import jax.numpy as jnp
import numpy as np

from gpcjax import features

rng = np.random.default_rng(0)


def scene(n_ref=11):
    x = rng.normal(size=10)
    ref = rng.normal(size=(n_ref, 8))
    obs = rng.normal(size=4)
    return x, ref, obs


def rigid(x, ref, obs, a, t):
    """The same scene rotated by ``a`` and shifted by ``t`` (positions, headings, velocities)."""
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    x2 = x.copy()
    x2[:2] = R @ x[:2] + t
    x2[2] += a
    x2[5:7] = R @ x[5:7]
    ref2 = ref.copy()
    ref2[:, :2] = ref[:, :2] @ R.T + t
    ref2[:, 2] += a
    ref2[:, 3:5] = ref[:, 3:5] @ R.T
    ref2[:, 6:8] = ref[:, 6:8] @ R.T
    obs2 = obs.copy()
    obs2[:2] = R @ obs[:2] + t
    obs2[2:] = R @ obs[2:]
    return x2, ref2, obs2


def test_body_features_are_invariant_to_rigid_motions_world_features_are_not():
    x, ref, obs = scene()
    x2, ref2, obs2 = rigid(x, ref, obs, 0.7, np.array([3.0, -2.0]))
    for scale, enc, cpa in ((None, False, False), (1.0, False, False), (1.0, True, False), (None, True, True)):
        body = features.FeatureSpec(obstacle_scale=scale, encounter=enc, cpa=cpa, barrier=cpa)
        np.testing.assert_allclose(
            features.features(body, x, ref, obs), features.features(body, x2, ref2, obs2), atol=1e-12
        )
    world = features.FeatureSpec(frame="world")
    assert not np.allclose(features.features(world, x, ref, obs), features.features(world, x2, ref2, obs2))
    assert features.features(world, x, ref, obs).shape == (world.dim,)


def test_proximity_weight_fades_far_obstacles_and_keeps_near_ones():
    x, ref, obs = scene()
    raw = features.FeatureSpec(obstacle_scale=None, encounter=False, cpa=False, barrier=False)
    w1 = features.FeatureSpec(obstacle_scale=1.0, encounter=False, cpa=False, barrier=False)
    near = obs.copy()
    near[:2] = x[:2]  # on the robot: weight exp(0) = 1
    np.testing.assert_allclose(features.features(w1, x, ref, near), features.features(raw, x, ref, near), atol=1e-15)
    far = obs.copy()
    far[:2] = x[:2] + np.array([6.0, 0.0])  # 6 m away: weight e^-36
    f_raw, f_w = features.features(raw, x, ref, far), features.features(w1, x, ref, far)
    np.testing.assert_allclose(f_w[-4:], np.exp(-36.0) * f_raw[-4:], rtol=1e-9)
    np.testing.assert_allclose(f_w[:-4], f_raw[:-4])  # robot and reference features untouched


def test_batch_equals_per_point_features():
    spec = features.FeatureSpec()
    xs, refs, obss = zip(*(scene() for _ in range(6)))
    X = features.batch(
        spec,
        jnp.asarray(np.stack(xs)).reshape(2, 3, 10),
        jnp.asarray(np.stack(refs)).reshape(2, 3, 11, 8),
        jnp.asarray(np.stack(obss)).reshape(2, 3, 4),
    )
    ref = np.stack([features.features(spec, a, b, c) for a, b, c in zip(xs, refs, obss)])
    np.testing.assert_allclose(X, ref, atol=1e-13)


def test_encounter_features_by_hand():
    """Robot at the origin heading +x at 1 m/s; obstacle at (2, 1) moving at (-1, 0) m/s; the
    reference point 10 steps (1 s) ahead at (1, 0). In 1 s the obstacle is at (1, 1): 1 m to
    the left of the reference point and of the coasting robot, weight e^-1 at scale 1 m."""
    x = np.zeros(10)
    x[5] = 1.0
    ref = np.zeros((11, 8))
    ref[:, 0] = np.linspace(0.0, 1.0, 11)
    obs = np.array([2.0, 1.0, -1.0, 0.0])
    spec = features.FeatureSpec(preview=(0, 10), obstacle_scale=1.0, encounter=True, dt=0.1, cpa=False, barrier=False)
    f = np.asarray(features.features(spec, jnp.asarray(x), jnp.asarray(ref), jnp.asarray(obs)))
    assert f.shape == (spec.dim,) == (spec._replace(encounter=False).dim + 8,)
    vs_ref, vs_robot = f[-8:-4].reshape(2, 2), f[-4:].reshape(2, 2)
    w0 = np.exp(-5.0)  # now: the obstacle 5 m^2 away from both the reference point and the robot
    np.testing.assert_allclose(vs_ref, [[2 * w0, w0], [0.0, np.exp(-1.0)]], atol=1e-14)
    np.testing.assert_allclose(vs_robot, [[2 * w0, w0], [0.0, np.exp(-1.0)]], atol=1e-14)
    x[5] = 0.5  # a slower robot coasts to (0.5, 0): the obstacle is 0.5 m ahead and 1 m left of it
    f = np.asarray(features.features(spec, jnp.asarray(x), jnp.asarray(ref), jnp.asarray(obs)))
    np.testing.assert_allclose(f[-2:], np.array([0.5, 1.0]) * np.exp(-1.25), atol=1e-14)
    np.testing.assert_allclose(f[-6:-4], [0.0, np.exp(-1.0)], atol=1e-14)  # the reference point did not move


def test_a_spec_saved_before_the_encounter_features_restores_without_them():
    old = {"preview": [0, 5, 10], "frame": "body", "obstacle_scale": 1.0}  # a checkpoint's JSON of then
    spec = features.FeatureSpec.from_dict(old)
    assert spec == features.FeatureSpec(encounter=False, cpa=False, barrier=False) and spec.dim == 24
    assert features.FeatureSpec.from_dict(features.FeatureSpec()._asdict()) == features.FeatureSpec()


def test_closest_approach_features_match_a_fine_time_grid():
    """t* and the gap of both closest approaches (the robot coasting; the reference point moving)
    against the minimum over 200,001 times in [0, T], unweighted, in the body frame."""
    spec = features.FeatureSpec(preview=(0, 5, 10), obstacle_scale=None, encounter=False, cpa=True, barrier=False)
    T = 1.0
    t = np.linspace(0.0, T, 200_001)
    for _ in range(5):
        x, ref, obs = scene()
        f = np.asarray(features.features(spec, jnp.asarray(x), jnp.asarray(ref), jnp.asarray(obs)))
        assert f.shape == (spec.dim,) == (spec._replace(cpa=False).dim + 6,)
        c, s = np.cos(x[2]), np.sin(x[2])
        for got, (q, v) in zip(f[-6:].reshape(2, 3), ((x[:2], x[5:7]), (ref[0, :2], ref[0, 3:5]))):
            gaps = (obs[:2] - q)[None, :] + t[:, None] * (obs[2:] - v)[None, :]
            k = np.argmin(np.sum(gaps**2, axis=1))
            g = gaps[k]
            np.testing.assert_allclose(got[0], t[k] / T, atol=2e-5)
            np.testing.assert_allclose(got[1:], [c * g[0] + s * g[1], c * g[1] - s * g[0]], atol=1e-4)


def test_closest_approach_features_are_weighted_and_numpy_equals_jax():
    from gpcjax import featuremath

    x, ref, obs = scene()
    obs[:2] = x[:2] + np.array([0.3, -0.2])
    w = features.FeatureSpec(cpa=True, barrier=False)
    raw = w._replace(obstacle_scale=None)
    fw, fr = (np.asarray(features.features(s, x, ref, obs)) for s in (w, raw))
    for a in (-6, -3):  # each block of 3 scaled by exp(-|gap|^2 / scale^2) of its own gap
        gap2 = np.sum(fr[a + 1 : a + 3] ** 2)
        np.testing.assert_allclose(fw[a : a + 3], np.exp(-gap2) * fr[a : a + 3], rtol=1e-12)
    np.testing.assert_allclose(featuremath.features(np, *w[:-1], x, ref, obs), fw, rtol=1e-13, atol=1e-15)
    assert features.FeatureSpec.from_dict({**w._asdict(), "cpa": True}) == w


def test_barrier_features_are_the_look_ahead_points_polar_rates_by_finite_differences():
    """The barrier block (proximity weight, weighted radial and transverse rates of the obstacle
    about the point l ahead of the axle) against central differences in time of the obstacle's
    distance and bearing from that point, the robot moving on at (ṗ, ω), the obstacle at v_o."""
    from gpcjax import featuremath

    scale, dt = 1.5, 1e-6
    for l in (features.FeatureSpec().barrier_offset, 0.25):  # the default and another point
        spec = features.FeatureSpec(obstacle_scale=scale, encounter=False, cpa=False, barrier=True, barrier_offset=l)
        for _ in range(3):
            x, ref, obs = scene()
            obs[:2] = x[:2] + rng.uniform(-1.0, 1.0, 2)

            def polar(t):
                th = x[2] + t * x[7]
                r = obs[:2] + t * obs[2:] - (x[:2] + t * x[5:7] + l * np.array([np.cos(th), np.sin(th)]))
                return np.hypot(*r), np.arctan2(r[1], r[0])

            (rho, _), (rp, ap), (rm, am) = polar(0.0), polar(dt), polar(-dt)
            rate, turn = (rp - rm) / (2 * dt), (ap - am) / (2 * dt)
            f = np.asarray(features.features(spec, jnp.asarray(x), jnp.asarray(ref), jnp.asarray(obs)))
            assert f.shape == (spec.dim,) == (spec._replace(barrier=False).dim + 3,)
            w = np.exp(-(rho**2) / scale**2)
            np.testing.assert_allclose(f[-3:], [w, w * rate, w * rho * turn], rtol=1e-7, atol=1e-9)
            np.testing.assert_allclose(featuremath.features(np, *spec[:-1], x, ref, obs), f, rtol=1e-13, atol=1e-15)
    before = {k: v for k, v in features.FeatureSpec()._asdict().items() if k != "barrier"}  # saved before the block
    assert features.FeatureSpec.from_dict(before).barrier is False
    from conftest import composed

    from gpcjax import barrier, config

    assert features.FeatureSpec().barrier_offset == barrier.BarrierParams().offset  # the defaults agree
    run = config.parse(composed("gpc.barrier_offset=0.2"))
    assert run.features.barrier_offset == 0.2  # the features look from the filter's point
