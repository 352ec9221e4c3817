"""The GP policy, the switching supervisor (eq:cg, eq:switch_condition) and the DAgger shadow
policy against the plain MPC / GPC closed loops they are built from."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gpcjax import controller, features, gpc, mpc, scenarios, sim
from gpcjax import robot as robots
from gpcjax.cost import CostParams
from gpcjax.experiments.insample import in_sample
from gpcjax.gp import fit as gpfit

FEAT = features.FeatureSpec(obstacle_scale=1.0, cpa=False, barrier=False)
MP = mpc.MPCParams(iters=4)
T = 12


@pytest.fixture(scope="module")
def setup():
    sp = scenarios.ScenarioParams(trajectories=("lemniscate_1", "ellipse_1", "sine_1"), pad=20)
    envs = scenarios.select(scenarios.make_envs(sp), [0, 3], sp)
    robot, cp = robots.ddmr(), CostParams()
    spm = sim.SimParams(dt=sp.dt, n_steps=T, preview=MP.horizon, tau_max=MP.tau_max)
    rec_m = sim.rollout(mpc.mpc_policy(MP), (robot, cp), envs, robot, cp, spm)
    # a small exact GP of the MPC's own first steps: any fitted model serves these tests
    X = np.asarray(features.batch(FEAT, rec_m.x[:, :T], rec_m.obs_ref, rec_m.obstacle[:, :T]))
    Y = np.asarray(rec_m.tau).reshape(-1, 2)
    model, _ = gpfit.fit(X, Y, gpfit.FitConfig(kind="exact", kernel="rbf", steps=10, hyper_subset=None), progress=False)
    return envs, robot, cp, spm, rec_m, model


def ctrl(model):
    return controller.from_model(model, FEAT, MP.tau_max)


def sup_params(model, robot, cp, alpha, gate=np.inf, mu=1.0, sigma=1.0, d_ahead=0.0):
    return gpc.SupervisorParams(
        gp=ctrl(model),
        mpc=(robot, cp),
        mu_m=jnp.asarray(mu),
        sigma_m=jnp.asarray(sigma),
        alpha=jnp.asarray(alpha),
        std_gate=jnp.asarray(gate),
        d_ahead=jnp.asarray(d_ahead),
    )


def test_gpc_torque_is_the_clipped_batched_gp_mean(setup):
    envs, robot, cp, spm, _, model = setup
    rec = sim.rollout(gpc.gpc_policy(), ctrl(model), envs, robot, cp, spm)
    X = features.batch(FEAT, rec.x[:, :T], rec.obs_ref, rec.obstacle[:, :T])
    mu, _, var = gpfit.predict(model, X)
    np.testing.assert_allclose(np.asarray(rec.tau).reshape(-1, 2), np.clip(mu, -MP.tau_max, MP.tau_max), atol=1e-12)
    np.testing.assert_allclose(np.asarray(rec.info["var"]).reshape(-1, 2), var, rtol=1e-9)
    # the mean-only policy drives the same closed loop and records no variance
    mean_only = sim.rollout(gpc.gpc_policy(with_variance=False), ctrl(model), envs, robot, cp, spm)
    np.testing.assert_allclose(mean_only.x, rec.x, rtol=0, atol=1e-12)
    assert "var" not in mean_only.info


def test_supervisor_reduces_to_mpc_or_gpc_and_follows_its_rule(setup):
    envs, robot, cp, spm, rec_m, model = setup
    pol = gpc.supervisor_policy(MP)
    never = sim.rollout(pol, sup_params(model, robot, cp, alpha=0.0, gate=1e-12), envs, robot, cp, spm)
    np.testing.assert_allclose(never.x, rec_m.x, atol=1e-12)
    assert not np.asarray(never.info["use_gpc"]).any()
    rec_g = sim.rollout(gpc.gpc_policy(), ctrl(model), envs, robot, cp, spm)
    always = sim.rollout(pol, sup_params(model, robot, cp, alpha=-1e9), envs, robot, cp, spm)
    np.testing.assert_allclose(always.x, rec_g.x, atol=1e-12)
    # an intermediate threshold: the recorded decisions are eq:switch_condition on the recorded C_g
    sigma, alpha = 0.5, 0.2
    mu = float(np.median(np.asarray(rec_m.cost)[:, :T])) + alpha * sigma  # threshold: the MPC's median cost
    mixed = sim.rollout(pol, sup_params(model, robot, cp, alpha, mu=mu, sigma=sigma), envs, robot, cp, spm)
    use = np.asarray(mixed.info["use_gpc"])
    np.testing.assert_array_equal(use, np.asarray(mixed.info["c_g"]) < mu - alpha * sigma)
    assert 0 < use.mean() < 1
    tau = np.asarray(mixed.tau)
    np.testing.assert_allclose(tau[~use], np.asarray(mixed.info["tau_mpc"])[~use], atol=1e-12)
    mu, _, _ = gpfit.predict(model, features.batch(FEAT, mixed.x[:, :T], mixed.obs_ref, mixed.obstacle[:, :T]))
    gp_tau = np.clip(np.asarray(mu).reshape(tau.shape), -MP.tau_max, MP.tau_max)
    np.testing.assert_allclose(tau[use], gp_tau[use], atol=1e-12)


def test_switch_quantile_hands_that_share_of_the_training_states_to_the_gpc():
    # heavy-tailed like the running costs (a few large collision terms): α is far from 0
    costs = np.random.default_rng(3).lognormal(0.0, 1.5, size=(40, 250))
    for q in (0.5, 0.9, 0.97):
        a = gpc.switch_alpha(gpc.GPCParams(alpha=7.0, switch_quantile=q), costs)
        threshold = costs.mean() - a * costs.std()  # eq:switch_condition with the derived α
        assert np.mean(costs < threshold) == pytest.approx(q, abs=1.5 / costs.size)
    assert gpc.switch_alpha(gpc.GPCParams(alpha=-0.5, switch_quantile=None), costs) == -0.5  # α as given
    # the median of a right-skewed sample lies below its mean: α > 0; the 0.97-quantile above: α < 0
    assert gpc.switch_alpha(gpc.GPCParams(switch_quantile=0.5), costs) > 0
    assert gpc.switch_alpha(gpc.GPCParams(switch_quantile=0.97), costs) < 0
    with pytest.raises(ValueError, match="switch_quantile"):
        gpc.switch_alpha(gpc.GPCParams(switch_quantile=1.0), costs)


def test_shadow_policy_drives_like_the_gpc_and_labels_with_the_mpc(setup):
    envs, robot, cp, spm, rec_m, model = setup
    rec_g = sim.rollout(gpc.gpc_policy(), ctrl(model), envs, robot, cp, spm)
    shadow = gpc.ShadowParams(gp=ctrl(model), mpc=(robot, cp))
    rec_s = sim.rollout(gpc.shadow_policy(MP), shadow, envs, robot, cp, spm)
    np.testing.assert_allclose(rec_s.x, rec_g.x, atol=1e-12)
    # the first label is the MPC's first decision (same state, same cold warm start)
    np.testing.assert_allclose(rec_s.info["tau_mpc"][:, 0], rec_m.tau[:, 0], atol=1e-12)
    # later labels differ from the applied (GPC) torques: the MPC really decides in the shadow
    assert np.abs(np.asarray(rec_s.info["tau_mpc"]) - np.asarray(rec_s.tau)).max() > 1e-6


@pytest.mark.parametrize("mp", [MP, mpc.MPCParams(iters=4, starts=3, encounter_dist=0.75)], ids=["one", "multistart"])
@pytest.mark.parametrize("block", [1, 5])
def test_batched_labels_equal_the_shadows_labels_along_the_same_loop(setup, mp, block):
    # DAgger's labels solved as one batch over every visited state (training.shadow_labels) against the
    # shadow's time scan: its MPC state follows the GPC's decisions only, so the instances are the same
    from types import SimpleNamespace

    from gpcjax.experiments.training import shadow_labels

    envs, robot, cp, spm, _, model = setup
    shadow = gpc.ShadowParams(gp=ctrl(model), mpc=(robot, cp))
    rec_s = sim.rollout(gpc.shadow_policy(mp), shadow, envs, robot, cp, spm)
    rec_g = sim.rollout(gpc.gpc_policy(False), ctrl(model), envs, robot, cp, spm)
    np.testing.assert_array_equal(rec_g.x, rec_s.x)
    rp = SimpleNamespace(mpc=mp, robot=robot, cost=cp)
    lab = shadow_labels(rp, rec_g, block)
    want = np.asarray(rec_s.info["tau_mpc"])
    assert lab.shape == want.shape
    np.testing.assert_allclose(lab, want, rtol=0, atol=1e-10)
    assert np.abs(lab - np.asarray(rec_g.tau)).max() > 1e-6  # labels, not the GPC's own torques


def test_dagger_keeps_each_rollout_up_to_its_first_collision():
    from gpcjax.experiments.training import keep_until_collision

    rng = np.random.default_rng(3)
    dist = rng.uniform(0.0, 3.0, (40, 25)) + 0.35
    for e in range(0, 40, 3):  # some rows touch the obstacle once or more, the others never
        dist[e, rng.choice(25, 1 + e % 4, replace=False)] = rng.uniform(0.0, 0.29, 1 + e % 4)
    mask = keep_until_collision(dist, 0.3)
    for e in range(40):  # plain reference: walk the row, stop after the first close step
        want = np.zeros(25, bool)
        for t in range(25):
            want[t] = True
            if dist[e, t] < 0.3:
                break
        np.testing.assert_array_equal(mask[e], want, err_msg=f"row {e}")
    assert mask[1].all() and not mask.all()


@pytest.mark.parametrize("kind", ["exact", "sgpr"])
def test_fit_starts_from_given_hyperparameters(setup, kind):
    *_, model = setup
    rng = np.random.default_rng(1)
    X, Y = rng.normal(size=(80, FEAT.dim)), rng.normal(size=(80, 2))
    cfg = gpfit.FitConfig(kind=kind, n_inducing=16, steps=1, lr=0.01, hyper_subset=None)
    m2, _ = gpfit.fit(X, Y, cfg, progress=False, init=model.predictor.raw)
    # one Adam step moves every unconstrained parameter by at most about lr
    for a, b in zip(model.predictor.raw, m2.predictor.raw):
        assert np.max(np.abs(np.asarray(a) - np.asarray(b))) <= 0.0101
    with pytest.raises(ValueError, match="init hyperparameters"):
        gpfit.fit(X[:, :5], Y, cfg, progress=False, init=model.predictor.raw)


def test_predicted_costs_equal_an_explicit_rollout(setup):
    """The look-ahead's prediction (either cost it checks) against a plain Python loop over the
    public pieces."""
    from gpcjax.cost import collision_cost, running_cost

    envs, robot, cp, spm, _, model = setup
    p = sup_params(model, robot, cp, alpha=0.0)
    env = jax.tree.map(lambda a: a[1], envs)
    obs = sim.observe(env, env.x0, jnp.asarray(3), spm.preview)
    steps = 6
    got = np.asarray(gpc.predicted_costs(p, MP, obs, steps))
    got_c = np.asarray(gpc.predicted_costs(p, MP, obs, steps, "collision"))
    got_d = np.asarray(gpc.predicted_costs(p, MP, obs, steps, "distance"))
    x, ref = obs.x, np.asarray(obs.ref)
    ref = np.concatenate([ref, np.repeat(ref[-1:], steps + 1, axis=0)])
    want, want_c, want_d = [], [], []
    for i in range(steps):
        pos = np.asarray(obs.obstacle[:2]) + i * MP.dt * np.asarray(obs.obstacle[2:])
        ob = jnp.asarray(np.concatenate([pos, np.asarray(obs.obstacle[2:])]))
        tau, _ = controller.decide(p.gp, x, jnp.asarray(ref[i : i + FEAT.max_preview + 1]), ob, False)
        x = robot.step(x, tau, MP.dt)
        nxt = np.asarray(obs.obstacle[:2]) + (i + 1) * MP.dt * np.asarray(obs.obstacle[2:])
        want.append(float(running_cost(cp, robot.planar_state(x), jnp.asarray(ref[i + 1]), jnp.asarray(nxt))))
        want_c.append(float(collision_cost(cp, x, jnp.asarray(nxt))))
        want_d.append(float(np.hypot(*(np.asarray(x[:2]) - nxt))))
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got_c, want_c, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got_d, want_d, rtol=1e-12, atol=1e-12)
    assert (got_c < got).all() and (got_c > 0).all()
    with pytest.raises(ValueError, match="gpc.lookahead_cost"):
        gpc.predicted_costs(p, MP, obs, steps, "tracking")


def first_mpc_step(use_gpc: np.ndarray) -> int:
    return int(np.argmin(use_gpc)) if not use_gpc.all() else len(use_gpc)


# the look-ahead's non-default checks (the default, distance, is tested below in the fast tier)
@pytest.mark.parametrize("cost", [pytest.param(c, marks=pytest.mark.slow) for c in ("running", "collision")])
def test_lookahead_supervisor_limits_and_hands_over_no_later_than_the_paper_rule(setup, cost):
    envs, robot, cp, spm, rec_m, model = setup
    pol = gpc.lookahead_supervisor_policy(MP, 5, cost)
    never = sim.rollout(pol, sup_params(model, robot, cp, alpha=1e9), envs, robot, cp, spm)
    np.testing.assert_allclose(never.x, rec_m.x, atol=1e-12)
    rec_g = sim.rollout(gpc.gpc_policy(), ctrl(model), envs, robot, cp, spm)
    always = sim.rollout(pol, sup_params(model, robot, cp, alpha=-1e9), envs, robot, cp, spm)
    np.testing.assert_allclose(always.x, rec_g.x, atol=1e-12)
    # one threshold for both rules: c_ahead >= C_g at the same state, so until the first hand-over
    # the closed loops coincide and the look-ahead's first MPC step comes no later
    mu = float(np.median(np.asarray(rec_m.cost)[:, :T]))
    p = sup_params(model, robot, cp, alpha=0.0, mu=mu)
    look = sim.rollout(pol, p, envs, robot, cp, spm)
    paper = sim.rollout(gpc.supervisor_policy(MP), p, envs, robot, cp, spm)
    c_ahead, c_g = np.asarray(look.info["c_ahead"]), np.asarray(look.info["c_g"])
    assert (c_ahead >= c_g).all()
    np.testing.assert_array_equal(np.asarray(look.info["use_gpc"]), c_ahead < mu)
    for e in range(envs.n_envs):
        assert first_mpc_step(np.asarray(look.info["use_gpc"][e])) <= first_mpc_step(
            np.asarray(paper.info["use_gpc"][e])
        )
    assert not np.asarray(look.info["use_gpc"]).all()  # the threshold bites somewhere
    if cost == "collision":  # J_c <= J_x + J_c ahead: no earlier a hand-over than the running-cost look-ahead
        running = sim.rollout(gpc.lookahead_supervisor_policy(MP, 5), p, envs, robot, cp, spm)
        for e in range(envs.n_envs):
            assert first_mpc_step(np.asarray(running.info["use_gpc"][e])) <= first_mpc_step(
                np.asarray(look.info["use_gpc"][e])
            )


def test_lookahead_on_distance_is_the_paper_rule_plus_a_clearance_ahead(setup):
    """At clearance 0 the paper's rule to the bit; beyond any distance the MPC alone; between, the
    recorded decisions are the paper's rule and the recorded clearance, and the first hand-over comes
    no later than the paper rule's."""
    envs, robot, cp, spm, rec_m, model = setup
    pol = gpc.lookahead_supervisor_policy(MP, 5, "distance")
    mu = float(np.median(np.asarray(rec_m.cost)[:, :T]))
    paper = sim.rollout(gpc.supervisor_policy(MP), sup_params(model, robot, cp, 0.0, mu=mu), envs, robot, cp, spm)
    zero = sim.rollout(pol, sup_params(model, robot, cp, 0.0, mu=mu), envs, robot, cp, spm)
    np.testing.assert_array_equal(zero.x, paper.x)
    np.testing.assert_array_equal(zero.info["use_gpc"], paper.info["use_gpc"])
    far = sim.rollout(pol, sup_params(model, robot, cp, -1e9, d_ahead=1e3), envs, robot, cp, spm)
    np.testing.assert_allclose(far.x, rec_m.x, atol=1e-12)
    d = float(np.median(np.asarray(zero.info["closest_ahead"])))
    mid = sim.rollout(pol, sup_params(model, robot, cp, 0.0, mu=mu, d_ahead=d), envs, robot, cp, spm)
    use, c_g = np.asarray(mid.info["use_gpc"]), np.asarray(mid.info["c_g"])
    np.testing.assert_array_equal(use, (c_g < mu) & (np.asarray(mid.info["closest_ahead"]) >= d))
    assert use.any() and not use.all()
    for e in range(envs.n_envs):
        assert first_mpc_step(use[e]) <= first_mpc_step(np.asarray(paper.info["use_gpc"][e]))


@pytest.mark.slow
def test_gpc_imitates_the_mpc_in_sample_through_the_encounter():
    """Regression guard for the imitation itself: an exact GP (the default Matérn-5/2 kernel) of the
    MPC's decisions in six smoke-sized environments (each through its obstacle encounter, 60 steps),
    driving those same environments alone, stays within a few per cent of the MPC's closed-loop cost
    in most of them and collides in none. A broken label alignment, feature or torque convention
    breaks it. (Measured 2026-12-20 with the 40-iteration expert: ratios 0.9965-1.0095 in five
    environments, 1.113 in the sixth, closest 0.62 m; the RBF kernel: median 1.053, three of six
    within 1.05; with the 8-iteration expert RBF gave 1.0007-1.02 in four: ``studies/imitation``.)"""
    r = in_sample("matern52")
    assert not r["mpc_collision"].any()
    ratio = r["ratio"]
    assert not r["gpc_collision"].any(), ratio
    assert np.median(ratio) <= 1.05 and (ratio <= 1.05).sum() >= 4, ratio
