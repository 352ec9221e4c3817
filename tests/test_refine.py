"""Closed-loop refinement of the GPC's mean weights (gpcjax.refine): its objective against an
independent closed loop, its gradient against central finite differences, the windows, the rounds."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gpcjax import controller, features, gpc, mpc, refine, scenarios, sim
from gpcjax import robot as robots
from gpcjax.cost import CostParams
from gpcjax.gp import fit as gpfit

FEAT = features.FeatureSpec(obstacle_scale=1.0, cpa=False, barrier=False)
T = 30  # steps of the test run's 45-step encounter closed loop used here


@pytest.fixture(scope="module")
def setup(encounter_envs, encounter_closed_loop):
    """The default MPC through 8 encounters (the test run's encounter closed loop, from 30 steps before each
    meeting) and a small exact GP of its decisions: the controller to refine."""
    _, envs = encounter_envs
    rec = encounter_closed_loop
    robot, cp, mp = robots.ddmr(), CostParams(), mpc.MPCParams()
    spm = sim.SimParams(dt=0.1, n_steps=T, preview=mp.horizon, tau_max=mp.tau_max)
    X = np.asarray(features.batch(FEAT, rec.x[:, :T], rec.obs_ref[:, :T], rec.obstacle[:, :T]))
    Y = np.asarray(rec.tau[:, :T]).reshape(-1, 2)
    model, _ = gpfit.fit(X, Y, gpfit.FitConfig(kind="exact", kernel="rbf", steps=10, hyper_subset=None), progress=False)
    ctrl = controller.from_model(model, FEAT, mp.tau_max)
    return envs, robot, cp, spm, rec, ctrl, X


def windows_of(setup, lead, window):
    envs, robot, cp, spm, rec, ctrl, _ = setup
    mpc_x, mpc_cost = np.asarray(rec.x[:, :T]), np.asarray(rec.cost[:, :T])
    rows, starts = refine.window_starts(mpc_x[..., :2], np.asarray(envs.obstacle)[:, :T], lead, window)
    env_w = scenarios.take(envs, rows)
    x_start = mpc_x[rows, starts]  # the MPC's states: any start state serves the objective's tests
    return rows, starts, refine.make_windows(env_w, x_start, starts, mpc_cost[rows], window, spm.dt, robot)


def test_window_starts_lead_the_closest_approach_and_stay_in_the_run():
    d_env = np.array([[3.0, 2.0, 1.0, 0.4, 0.9, 2.0], [3.0, 2.5, 2.0, 1.8, 1.6, 1.7], [0.2, 0.5, 1.0, 2.0, 3.0, 4.0]])
    mpc_x = np.zeros((3, 6, 2))
    mpc_x[..., 0] = d_env
    rows, starts = refine.window_starts(mpc_x, np.zeros((3, 6, 4)), lead=2, window=3)
    np.testing.assert_array_equal(rows, [0, 2])  # env 1 never comes within 1.5 m
    np.testing.assert_array_equal(starts, [1, 0])  # argmin 3 - 2; argmin 0 - 2 clipped at 0
    _, late = refine.window_starts(mpc_x, np.zeros((3, 6, 4)), lead=0, window=4)
    np.testing.assert_array_equal(late, [2, 0])  # argmin 3 would leave 3 < 4 steps: moved back to 6 - 4
    with pytest.raises(ValueError, match="refine.window"):
        refine.window_starts(mpc_x, np.zeros((3, 6, 4)), lead=0, window=7)


def test_loss_at_the_fit_is_the_cost_ratio_of_an_independent_closed_loop(setup):
    envs, robot, cp, spm, rec, ctrl, X = setup
    rows, starts, win = windows_of(setup, lead=3, window=6)  # the gradient test's windows: one compile for both
    spw = spm._replace(n_steps=6)
    K_a = refine.anchor_kernels(ctrl, X[:20])
    loss = float(refine.window_loss(ctrl.w, ctrl, win, K_a, robot, cp, spw, reg=5.0))  # w = w₀: no change to pay
    # the same windows by hand: each environment shifted to its start, the robot put at the MPC's state there
    ratios = []
    for r, s in zip(rows, starts):
        e = scenarios.time_shift(scenarios.take(envs, [r]), jnp.asarray([s]), spm.dt, robot)
        e = e._replace(x0=rec.x[r, s][None])
        g = sim.rollout(gpc.gpc_policy(False), ctrl, e, robot, cp, spw)
        ratios.append(float(np.asarray(g.cost)[0, :6].sum() / np.asarray(rec.cost)[r, s : s + 6].sum()))
    assert loss == pytest.approx(np.mean(ratios), rel=1e-12)
    dw = 0.01 * np.random.default_rng(0).normal(size=ctrl.w.shape)  # the regulariser: the mean's change
    mu0 = np.asarray(controller.predict_batch(ctrl, jnp.asarray(X[:20]))[0])
    mu1 = np.asarray(controller.predict_batch(dataclasses.replace(ctrl, w=ctrl.w + dw), jnp.asarray(X[:20]))[0])
    np.testing.assert_allclose(np.asarray(refine.mean_change(ctrl, K_a, jnp.asarray(dw))), mu1 - mu0, atol=1e-12)


def test_gradient_matches_central_finite_differences(setup):
    _, robot, cp, spm, _, ctrl, X = setup
    _, _, win = windows_of(setup, lead=3, window=6)  # a short horizon: finite differences stay accurate
    spw = spm._replace(n_steps=6)
    K_a = refine.anchor_kernels(ctrl, X[:20])
    f = lambda w: refine.window_loss(w, ctrl, win, K_a, robot, cp, spw, reg=2.0)  # noqa: E731
    g = np.asarray(jax.grad(f)(ctrl.w))
    rng = np.random.default_rng(1)
    unit = float(np.sqrt(np.mean(np.asarray(ctrl.w) ** 2)))
    for _ in range(3):
        v = rng.normal(size=ctrl.w.shape) * unit
        h = 1e-6
        fd = (float(f(ctrl.w + h * v)) - float(f(ctrl.w - h * v))) / (2 * h)
        assert float(np.sum(g * v)) == pytest.approx(fd, rel=1e-5, abs=1e-9)
    assert np.abs(g).max() > 0


@pytest.mark.slow
def test_rounds_start_at_the_fit_and_lower_the_objective(setup):
    envs, robot, cp, spm, rec, ctrl, X = setup
    p = refine.RefineParams(window=10, lead=5, rounds=2, steps=5, step=0.02, reg=1.0)
    ws = refine.refine(
        ctrl,
        envs,
        np.asarray(rec.x[:, :T, :2]),
        np.asarray(rec.cost[:, :T]),
        X[:40],
        robot,
        cp,
        spm,
        p,
        log=lambda *_: None,
    )
    assert len(ws) == 3
    np.testing.assert_array_equal(np.asarray(ws[0]), np.asarray(ctrl.w))
    # the objective on the first round's windows (the fit's own closed loop) falls
    rows, starts = refine.window_starts(np.asarray(rec.x[:, :T, :2]), np.asarray(envs.obstacle)[:, :T], 5, 10)
    g = sim.rollout(gpc.gpc_policy(False), ctrl, scenarios.take(envs, rows), robot, cp, spm)
    x_start = np.asarray(g.x)[np.arange(rows.size), starts]
    win = refine.make_windows(
        scenarios.take(envs, rows), x_start, starts, np.asarray(rec.cost)[rows], 10, spm.dt, robot
    )
    K_a = refine.anchor_kernels(ctrl, X)
    spw = spm._replace(n_steps=10)
    before, after = (float(refine.window_loss(w, ctrl, win, K_a, robot, cp, spw, 1.0)) for w in (ws[0], ws[1]))
    assert after < before


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"window": 0}, "refine.window"),
        ({"lead": -1}, "refine.lead"),
        ({"step": 0.0}, "refine.step"),
        ({"reg": -1}, "refine.reg"),
        ({"anchors": 0}, "refine.anchors"),
    ],
)
def test_bad_parameters_name_the_key(bad, match):
    with pytest.raises(ValueError, match=match):
        refine.RefineParams(**bad)


@pytest.mark.slow
def test_the_pipeline_refines_after_the_gain_chooses_a_round_on_validation_and_caches_it(smoke_cache, smoke_run):
    from conftest import composed

    from gpcjax import dataset
    from gpcjax.config import parse
    from gpcjax.experiments import loops as L
    from gpcjax.experiments import stages
    from gpcjax.experiments import training as TR

    over = ["experiment=smoke", f"cache_dir={smoke_cache}", "gpc.refine_steps=2"]
    rp0 = parse(composed(*over))  # the smoke run's GPC, unrefined (its fits from the cache)
    rp = parse(composed(*over, "gpc.refine_rounds=1"))
    envs = stages.build_envs(rp)
    ds = dataset.generate(stages.dataset_spec(rp), rp.cache_dir / "datasets", progress=False)
    train, _ = TR.split_rows(ds, rp.scenario, rp.gpc.split, rp.gpc.test_fraction, rp.seed)
    key = stages.dataset_spec(rp).key
    plain, m0 = TR.train_gpc(rp0, ds, envs, train, rp0.gp, rp0.features, rp0.gpc, key, log=lambda *_: None)
    model, m = TR.train_gpc(rp, ds, envs, train, rp.gp, rp.features, rp.gpc, key, log=lambda *_: None)
    assert "refine_round" not in m0 and m["reused"] is False
    # one validation score per round (round 0: the unrefined GPC, which scores as the pipeline's own GPC)
    keys = list(zip(m["refine_val_collisions"], m["refine_val_cost_ratio_median"], strict=True))
    assert len(keys) == 2 and keys[m["refine_round"]] == min(keys)
    val = TR.validation_set(rp, ds, train, rp.gpc.validation_seed)
    s0 = TR.gpc_alone_score(rp, L.make_controller(rp, plain, rp.features), val)
    assert keys[0] == (s0["collisions"], pytest.approx(s0["cost_ratio_median"], rel=1e-12))
    # only the mean weights move; the choice is cached
    assert (m["refine_round"] == 0) == bool(np.array_equal(model.predictor.w, plain.predictor.w))
    np.testing.assert_array_equal(model.predictor.W, plain.predictor.W)
    again, m2 = TR.train_gpc(rp, ds, envs, train, rp.gp, rp.features, rp.gpc, key, log=lambda *_: None)
    assert m2["reused"] is True and m2["refine_round"] == m["refine_round"]
    np.testing.assert_array_equal(again.predictor.w, model.predictor.w)
