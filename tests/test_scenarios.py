"""Trajectories and environments: the paper's implicit curve equations, derivatives, the 90 pairs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gpcjax import scenarios as S


def unit_points(kind, us):
    return np.asarray(jax.vmap(lambda u: S.unit_curve(kind, u))(jnp.asarray(us)))


def test_curves_satisfy_the_papers_implicit_equations():
    u = np.linspace(0.01, np.pi - 0.01, 200)
    x, y = unit_points("lemniscate", u).T  # eq:c1
    np.testing.assert_allclose(x**4 - x**2 + y**2, 0.0, atol=1e-14)
    a, b = 6.25, 2.25  # eq:c2 with the scaling of ellipse_1
    x, y = (unit_points("ellipse", u) * [np.sqrt(a), np.sqrt(b)]).T
    np.testing.assert_allclose(x**2 / a + y**2 / b, 1.0, atol=1e-14)
    x, y = unit_points("sine", u).T  # eq:c3
    np.testing.assert_allclose(y, np.sin(x), atol=1e-15)
    r = 0.8  # eq:c4, rising half of the arch
    x, y = (unit_points("cycloid", u) * r).T
    np.testing.assert_allclose(x, r * np.arccos(1 - y / r) - np.sqrt(y * (2 * r - y)), atol=1e-10)


def test_reference_derivatives_match_finite_differences():
    sp = S.ScenarioParams()
    for tr in S.TRAJECTORIES:
        ref = np.asarray(S.reference(tr, sp.dt, sp.n_steps, 0, sp.duration))
        fd_vel = (ref[2:, :2] - ref[:-2, :2]) / (2 * sp.dt)
        np.testing.assert_allclose(fd_vel, ref[1:-1, 3:5], atol=2e-3, err_msg=tr.name)
        fd_th = (ref[2:, 2] - ref[:-2, 2]) / (2 * sp.dt)
        np.testing.assert_allclose(fd_th, ref[1:-1, 5], atol=5e-3, err_msg=tr.name)
        # heading along the tangent
        tangent = np.column_stack([np.cos(ref[:, 2]), np.sin(ref[:, 2])])
        cross = tangent[:, 0] * ref[:, 4] - tangent[:, 1] * ref[:, 3]
        np.testing.assert_allclose(cross, 0.0, atol=1e-12)
        assert np.all(tangent[:, 0] * ref[:, 3] + tangent[:, 1] * ref[:, 4] > 0)


def test_reference_speeds_are_trackable():
    speeds = S.max_reference_speed()
    assert len(speeds) == 10
    assert max(speeds.values()) < 0.7
    assert min(speeds.values()) > 0.1


def test_ninety_environments_all_ordered_pairs(paper_envs):
    sp, envs = paper_envs
    assert envs.n_envs == 90
    pairs = set(zip(np.asarray(envs.robot_traj).tolist(), np.asarray(envs.obstacle_traj).tolist()))
    assert len(pairs) == 90 and all(i != j for i, j in pairs)
    assert envs.ref.shape == (90, sp.n_steps + 1 + sp.pad, 8)
    assert envs.obstacle.shape == (90, sp.n_steps + 1 + sp.pad, 4)


def test_obstacle_gets_in_the_way_in_at_least_half(paper_envs):
    sp, envs = paper_envs
    d = np.asarray(S.obstacle_interaction(envs, sp))
    assert np.mean(d < sp.collision_radius) >= 0.5


def test_obstacle_velocity_matches_its_motion(paper_envs):
    sp, envs = paper_envs
    o = np.asarray(envs.obstacle[:, : sp.n_steps + 1])
    fd = (o[:, 2:, :2] - o[:, :-2, :2]) / (2 * sp.dt)
    np.testing.assert_allclose(fd, o[:, 1:-1, 2:], atol=2e-3)


def test_start_state_on_reference_and_moving_with_it(paper_envs):
    _, envs = paper_envs
    np.testing.assert_allclose(envs.x0[:, :3], envs.ref[:, 0, :3], atol=1e-12)
    np.testing.assert_allclose(envs.x0[:, 5:7], envs.ref[:, 0, 3:5], atol=1e-12)


def test_deterministic_and_modified_variant(paper_envs):
    sp, envs = paper_envs
    again = S.make_envs(sp)
    for a, b in zip(envs, again):
        np.testing.assert_array_equal(a, b)
    m1, m1b, m2 = (S.make_envs(S.modified(sp, s)) for s in (1, 1, 2))
    np.testing.assert_array_equal(m1.ref, m1b.ref)
    diff = np.abs(np.asarray(m1.ref[:, :, :2] - envs.ref[:, :, :2])).max()
    assert 0.01 < diff < 1.0  # slightly modified
    assert np.abs(np.asarray(m1.ref - m2.ref)).max() > 1e-3


def test_select_by_index_and_name(paper_envs):
    sp, envs = paper_envs
    names = S.env_names(sp)
    sub = S.select(envs, [5, names[17]], sp)
    np.testing.assert_array_equal(sub.env_id, [5, 17])
    np.testing.assert_array_equal(sub.ref[1], envs.ref[17])
    with pytest.raises(ValueError, match="out of range"):
        S.select(envs, 90, sp)
    with pytest.raises(ValueError, match="unknown"):
        S.select(envs, "nope|sine_1", sp)
