"""The one closed-loop simulator, proven with a feedback-linearising tracker."""

import jax
import jax.numpy as jnp
import numpy as np

from gpcjax import cost as C
from gpcjax import dynamics as D
from gpcjax import robot as robots
from gpcjax import scenarios as S
from gpcjax import sim
from gpcjax.policies import TRACKER, TrackerParams

P = D.DDMRParams()
ROBOT = robots.ddmr(P)


def test_tracker_follows_every_reference_within_bounds(paper_envs):
    sp, envs = paper_envs
    spm = sim.SimParams(dt=sp.dt, n_steps=sp.n_steps, preview=5, tau_max=0.2)
    rec = sim.rollout(TRACKER, TrackerParams(), envs, ROBOT, C.CostParams(), spm)
    summ = sim.summarize(rec, sp.collision_radius)
    assert rec.x.shape == (90, sp.n_steps + 1, 10)
    assert rec.tau.shape == (90, sp.n_steps, 2)
    assert rec.obs_ref.shape == (90, sp.n_steps, 6, 8)
    assert float(summ["tracking_rmse"].max()) < 0.01
    assert float(jnp.abs(rec.tau).max()) < 0.2  # bound never needed
    assert bool(rec.tau_ok.all())
    # the tracker ignores the obstacle, which is placed on its path: it collides
    assert float(summ["collision"].mean()) > 0.5
    # the preview the policy saw is the reference window
    np.testing.assert_array_equal(rec.obs_ref[:, 3, 0], envs.ref[:, 3])


def test_vmap_over_envs_equals_loop(paper_envs):
    sp, envs = paper_envs
    sub = S.select(envs, [0, 41, 89], sp)
    spm = sim.SimParams(dt=sp.dt, n_steps=50, preview=2, tau_max=0.2)
    rec = sim.rollout(TRACKER, TrackerParams(), sub, ROBOT, C.CostParams(), spm)
    for i in range(3):
        one = sim.rollout_one(TRACKER, TrackerParams(), jax.tree.map(lambda a: a[i], sub), ROBOT, C.CostParams(), spm)
        np.testing.assert_allclose(rec.x[i], one.x, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(rec.cost[i], one.cost, rtol=1e-12, atol=1e-13)


def test_nan_from_policy_is_flagged_and_contained(paper_envs):
    sp, envs = paper_envs
    sub = S.select(envs, [0, 50], sp)  # different robot references

    def apply(params, state, obs):
        tau, state, info = TRACKER.apply(params, state, obs)
        bad = (obs.ref[0, 0] == sub.ref[0, 7, 0]) & (obs.t == 7)  # env 0 at step 7 only
        return jnp.where(bad, jnp.nan, tau), state, info

    spm = sim.SimParams(dt=sp.dt, n_steps=20, preview=0, tau_max=0.2)
    rec = sim.rollout(sim.Policy(TRACKER.init, apply), TrackerParams(), sub, ROBOT, C.CostParams(), spm)
    ok = np.asarray(rec.tau_ok)
    assert not ok[0, 7] and ok[0].sum() == 19 and ok[1].all()
    np.testing.assert_array_equal(rec.tau[0, 7], 0.0)
    assert np.isfinite(np.asarray(rec.x)).all()
    clean = sim.rollout(TRACKER, TrackerParams(), sub, ROBOT, C.CostParams(), spm)
    np.testing.assert_allclose(rec.x[1], clean.x[1], rtol=1e-13, atol=1e-12)  # components cross zero


def test_running_cost_terms():
    cp = C.CostParams()
    ref = jnp.array([1.0, 2.0, 0.3, 0.2, 0.1, 0.05, 0.0, 0.0])
    x = D.state_on_manifold(P, ref[:3], jnp.hypot(0.2, 0.1), 0.05)
    x = ROBOT.planar_state(x.at[5:8].set(ref[3:6]))  # the cost reads the planar state
    far = jnp.array([100.0, 100.0])
    assert abs(float(C.running_cost(cp, x, ref, far))) < 1e-12
    at_threshold = ref[:2] + jnp.array([cp.r_th, 0.0])
    np.testing.assert_allclose(C.collision_cost(cp, x, at_threshold), cp.q_c / 2, rtol=1e-9)
    # heading error is wrapped: 2π off is no error
    x2 = x.at[2].add(2 * np.pi)
    np.testing.assert_allclose(C.tracking_cost(cp, x2, ref), 0.0, atol=1e-20)
    x3 = x.at[0].add(0.1)
    np.testing.assert_allclose(C.tracking_cost(cp, x3, ref), cp.q_pos * 0.01, rtol=1e-12)
