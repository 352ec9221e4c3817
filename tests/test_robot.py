"""The robot protocol and the second robot (a holonomic base, nx = 6, nu = 3) against independent
references: the closed-form solution of its dynamics, finite differences of the MPC's objective, scipy's
SLSQP on the same OCP, the JAX decision against the numpy runtime, and the protocol's checks."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import composed

from gpcjax import barrier, config, controller, features, holonomic, mpc, scenarios, sim, slsqp
from gpcjax import robot as robots
from gpcjax.cost import CostParams
from gpcjax.gp import fit as gpfit

HOLO = robots.make("holonomic")
MP = mpc.MPCParams(horizon=8)


def test_registered_robots_validate_and_pass_through_jit_as_pytrees():
    assert {"ddmr", "holonomic"} <= set(robots.names())
    ddmr = robots.ddmr()
    assert (ddmr.nx, ddmr.nu, HOLO.nx, HOLO.nu) == (10, 2, 6, 3)
    assert jax.tree.leaves(HOLO) == list(holonomic.HolonomicParams())  # the parameters are the only leaves
    x, u = jnp.array([0.1, -0.2, 0.3, 0.4, -0.1, 0.2]), jnp.array([0.1, -0.05, 0.2])
    stepped = jax.jit(lambda r, x, u: r.step(x, u, 0.1))
    np.testing.assert_array_equal(stepped(HOLO, x, u), HOLO.step(x, u, 0.1))
    faster = HOLO.replace(params=HOLO.params._replace(accel_gain=20.0))  # same program, another leaf
    assert not np.allclose(stepped(faster, x, u), stepped(HOLO, x, u))


@pytest.mark.parametrize(
    "change, field",
    [
        ({"planar": (1, 0, 2, 3, 4, 5)}, "planar"),
        ({"planar": (0, 1, 2, 3, 4)}, "planar"),
        ({"turn": (0.0, 1.0)}, "turn"),
        ({"nx": 7}, "start returns shape"),
        ({"unicycle_rates": holonomic.start_state}, "unicycle_rates and unicycle_accel"),
    ],
)
def test_a_robot_that_does_not_fit_is_refused_naming_the_field(change, field):
    with pytest.raises(ValueError, match=field):
        robots.validate(dataclasses.replace(HOLO, **change))


def test_holonomic_step_converges_to_the_closed_form_solution_at_fourth_order():
    """Constant heading (no yaw command or rate): ``ṗ(t) = a/c + (ṗ0 − a/c) e^{−ct}`` with ``a = g R(θ) u``."""
    p = HOLO.params
    x0 = np.array([0.5, -1.0, 0.7, 0.3, -0.2, 0.0])
    u = np.array([0.15, -0.1, 0.0])
    c, s = np.cos(x0[2]), np.sin(x0[2])
    a = p.accel_gain * np.array([c * u[0] - s * u[1], s * u[0] + c * u[1]])
    T = 1.0

    def exact(t):
        v = a / p.drag + (x0[3:5] - a / p.drag) * np.exp(-p.drag * t)
        pos = x0[:2] + a / p.drag * t + (x0[3:5] - a / p.drag) * (1 - np.exp(-p.drag * t)) / p.drag
        return np.concatenate([pos, [x0[2]], v, [0.0]])

    errs = []
    for n in (10, 20):
        x = jnp.asarray(x0)
        for _ in range(n):
            x = HOLO.step(x, jnp.asarray(u), T / n)
        errs.append(np.max(np.abs(np.asarray(x) - exact(T))))
    assert errs[0] < 1e-6
    assert 12 < errs[0] / errs[1] < 20  # 2^4 = 16


def _instance(seed: int) -> mpc.OCPData:
    """A holonomic OCP near the obstacle: the robot on a reference, the obstacle ahead of it."""
    envs = scenarios.make_envs(scenarios.ScenarioParams(), HOLO)
    e, t = seed % envs.n_envs, int(np.asarray(envs.t_meet)[seed % envs.n_envs] / 0.1) - 8
    x0 = envs.x0[e] if t <= 0 else HOLO.start(envs.ref[e, t])
    return mpc.OCPData(
        x0=x0, ref=envs.ref[e, t : t + MP.horizon + 1], obstacle=envs.obstacle[e, t], u_prev=jnp.zeros(3)
    )


def test_gauss_newton_gradient_matches_finite_differences_for_three_inputs():
    data = _instance(3)
    z = jnp.asarray(np.random.default_rng(0).uniform(-0.8, 0.8, MP.horizon * 3))
    g, H = mpc.gauss_newton_model(MP, HOLO, CostParams(), data, z)
    f = lambda zz: float(mpc.ocp_cost(MP, HOLO, CostParams(), data, jnp.asarray(zz).reshape(MP.horizon, 3)))  # noqa: E731
    h = 1e-6
    fd = np.array([(f(z + h * e) - f(z - h * e)) / (2 * h) for e in np.eye(z.size)])
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-6)
    assert H.shape == (24, 24) and np.linalg.eigvalsh(np.asarray(H)).min() > -1e-9  # positive semi-definite


def test_default_solver_reaches_slsqp_on_holonomic_instances():
    for seed in (0, 3, 5):
        data = _instance(seed)
        U0 = jnp.zeros((MP.horizon, 3))
        U, info, fallback = mpc.solve(MP._replace(iters=100, tol=1e-8), HOLO, CostParams(), data, U0)
        _, c_ref, res = slsqp.solve_slsqp(MP, HOLO, CostParams(), data, U0)
        assert res["success"] and not bool(fallback)
        assert float(info.cost) <= c_ref * (1 + 1e-6) + 1e-9, (seed, float(info.cost), c_ref)


def test_holonomic_closed_loop_tracks_and_its_multistart_turns_sideways():
    sp = scenarios.ScenarioParams()
    envs = scenarios.select(scenarios.make_envs(sp, HOLO), [0, 1], sp)
    envs = envs._replace(obstacle=envs.obstacle.at[..., :2].add(100.0))  # no obstacle in reach
    spm = sim.SimParams(dt=sp.dt, n_steps=40, preview=MP.horizon, tau_max=MP.tau_max)
    rec = sim.rollout(mpc.mpc_policy(MP), (HOLO, CostParams()), envs, HOLO, CostParams(), spm)
    assert rec.x.shape == (2, 41, 6) and rec.tau.shape == (2, 40, 3)
    assert float(np.max(sim.summarize(rec, 0.3)["tracking_rmse"])) < 0.01  # it starts on the reference
    starts = mpc.warm_starts(MP, HOLO, jnp.zeros((MP.horizon, 3)))
    np.testing.assert_array_equal(starts[1, 0], [0.0, MP.turn, 0.0])  # the lateral command, both ways


def test_numpy_runtime_equals_the_jax_decision_for_six_states_and_three_inputs(tmp_path):
    from gpcjax.runtime import NumpyController

    spec = features.for_robot(features.FeatureSpec(preview=(0, 3)), HOLO)
    rng = np.random.default_rng(1)
    x = rng.normal(size=(80, 6))
    ref = x[:, None, [0, 1, 2, 3, 4, 5, 0, 1]] + 0.3 * rng.normal(size=(80, 4, 8))
    ob = np.concatenate([x[:, :2] + rng.normal(size=(80, 2)), rng.normal(size=(80, 2))], axis=1)
    X = np.asarray(features.batch(spec, jnp.asarray(x), jnp.asarray(ref), jnp.asarray(ob)))
    assert spec.lateral and spec.dim == features.FeatureSpec(preview=(0, 3)).dim + 1 == X.shape[1]
    c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
    np.testing.assert_allclose(X[:, :3], np.stack([c * x[:, 3] + s * x[:, 4], c * x[:, 4] - s * x[:, 3], x[:, 5]], 1))
    Y = 0.2 * np.tanh(X[:, :3])
    model, _ = gpfit.fit(X, Y, gpfit.FitConfig(kind="exact", kernel="rbf", steps=5, hyper_subset=None), progress=False)
    c = controller.from_model(model, spec, 0.2)
    controller.export_npz(c, tmp_path / "gpc.npz")
    ctrl = NumpyController.load(tmp_path / "gpc.npz")
    dec = jax.jit(jax.vmap(lambda a, b, o: controller.decide(c, a, b, o)))
    tau, var = (np.asarray(a) for a in dec(jnp.asarray(x), jnp.asarray(ref), jnp.asarray(ob)))
    assert tau.shape == (80, 3)
    for i in range(0, 80, 7):
        t_np, v_np = ctrl.decide(x[i], ref[i], ob[i])
        np.testing.assert_allclose(t_np, tau[i], rtol=0, atol=1e-9)
        np.testing.assert_allclose(v_np, var[i], rtol=1e-9, atol=1e-12)


def test_the_safety_filter_refuses_a_robot_without_its_hooks():
    with pytest.raises(ValueError, match="unicycle hooks"):
        barrier.torque_filter(barrier.BarrierParams(), HOLO, 0.2)


def test_robot_group_picks_the_model_and_its_layout():
    rp = config.parse(composed("robot=holonomic", "robot.drag=0.7"))
    assert rp.robot.name == "holonomic" and rp.robot.params.drag == 0.7
    assert (rp.features.nx, rp.features.planar) == (6, (0, 1, 2, 3, 4, 5))
    assert rp.gpc.barrier is False  # no unicycle hooks: the filter's arm is off, its keys absent
    assert config.parse(composed("robot=holonomic", "robot.drag=0.0")).robot.params.drag == 0.0  # frictionless
    for bad, key in (
        ("robot.name=tricycle", "robot.name"),
        ("+robot.mass=1.0", "robot.mass"),
        ("robot.yaw_gain=0", "robot.yaw_gain"),
    ):
        with pytest.raises(config.ConfigError, match=key):
            config.parse(composed("robot=holonomic", bad))
    ddmr = config.parse(composed())
    assert ddmr.robot.name == "ddmr" and ddmr.gpc.barrier


@pytest.mark.slow
def test_smoke_pipeline_runs_end_to_end_on_the_holonomic_robot(smoke_cache, tmp_path):
    """``experiment=smoke robot=holonomic``: the scenarios, the MPC's data set, the GP, DAgger, the closed-loop
    refinement, the GPC, both supervisors and the timing on a robot with six states and three inputs; the filter's
    keys are absent."""
    import json

    from gpcjax import dataset
    from gpcjax.cli import run_from_config
    from gpcjax.experiments.stages import dataset_spec

    over = ("gpc.refine_rounds=1", "gpc.refine_steps=2")  # the default's refinement, small
    cfg = composed("experiment=smoke", "robot=holonomic", *over, f"cache_dir={smoke_cache}")
    run_from_config(cfg, tmp_path)
    m = json.loads((tmp_path / "metrics.json").read_text())
    ds = dataset.load(smoke_cache / "datasets" / dataset_spec(config.parse(cfg)).key)
    E, T = m["dataset"]["n_envs"], m["dataset"]["n_steps"]
    assert ds.x.shape == (E, T, 6) and ds.tau.shape == (E, T, 3)
    assert np.all(np.abs(ds.tau) <= config.parse(cfg).tau_max + 1e-12)
    for split in ("closed_loop", "closed_loop_trajectory"):
        assert np.isfinite([m[split]["cost_ratio_median"], m[split]["supervised_cost_ratio_median"]]).all()
        assert not any(k.startswith("barrier") for k in m[split])
    assert m["gp"]["n_train"] > 0 and np.isfinite(m["gp"]["test_nrmse"])
    assert m["gp"]["refine_round"] in (0, 1) and len(m["gp"]["refine_val_collisions"]) == 2
    assert m["timing"]["mpc_step_ms_mean"] > 0 and "barrier_gpc_step_ms_mean" not in m["timing"]
