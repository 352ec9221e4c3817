"""The CasADi/IPOPT reference OCP (written from the paper) against the JAX OCP, and IPOPT against
our solver on the same instances; the multi-start MPC against its single-start solves."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gpcjax import dynamics as D
from gpcjax import mpc, solvers
from gpcjax import robot as robots
from gpcjax.cost import CostParams

ca = pytest.importorskip("casadi")
from gpcjax import ipopt  # noqa: E402

ROBOT, COST = robots.ddmr(), CostParams()
MP = mpc.MPCParams(starts=1, encounter_dist=None)  # one start; ``MP._replace(starts=3)``: all three at every step


def random_instance(rng, envs, mp=MP):
    """An OCP near a reference row with the obstacle placed on the reference a few steps ahead."""
    e, t = int(rng.integers(envs.n_envs)), int(rng.integers(50, 350))
    ref = envs.ref[e, t : t + mp.horizon + 1]
    pose = ref[0, :3] + 0.1 * rng.standard_normal(3)
    x0 = D.state_on_manifold(ROBOT.params, pose, 0.3 + 0.1 * rng.standard_normal(), 0.2 * rng.standard_normal())
    obstacle = jnp.concatenate([ref[4, :2] + 0.3 * rng.standard_normal(2), 0.2 * rng.standard_normal(2)])
    return mpc.OCPData(x0=x0, ref=ref, obstacle=obstacle, u_prev=jnp.asarray(rng.uniform(-1, 1, 2)))


def casadi_cost_and_grad(mp, data, U):
    J = ipopt.ocp_function(mp, ROBOT, COST)
    z = ca.SX.sym("z", 2 * mp.horizon)
    p = ipopt._params(data, mp.horizon)
    cut = np.cumsum([10, 8 * (mp.horizon + 1), 4])
    args = np.split(p, cut)
    fg = ca.Function("fg", [z], [J(z, *args), ca.gradient(J(z, *args), z)])
    f, g = fg(np.asarray(U).ravel())
    return float(f), np.asarray(g).ravel()


def test_casadi_step_equals_the_manipulator_form_rk4():
    """One CasADi RK4 step of the paper's λ-form equals the JAX manipulator form's, on and off
    the constraint manifold (two codes of the same equations)."""
    rng = np.random.default_rng(0)
    x, tau = ca.SX.sym("x", 10), ca.SX.sym("tau", 2)
    step = ca.Function("step", [x, tau], [ipopt.rk4_step(ROBOT.params, x, tau, 0.1)])
    for _ in range(5):
        x0 = rng.standard_normal(10) * np.array([1, 1, 2, 3, 3, 0.3, 0.3, 0.5, 5, 5])
        t0 = rng.uniform(-0.2, 0.2, 2)
        ref = np.asarray(D.step(ROBOT.params, jnp.asarray(x0), jnp.asarray(t0), 0.1, form="manipulator"))
        np.testing.assert_allclose(np.asarray(step(x0, t0)).ravel(), ref, rtol=1e-12, atol=1e-12)


def jax_cost_and_grad(mp):
    return jax.jit(jax.value_and_grad(lambda d, u: mpc.ocp_cost(mp, ROBOT, COST, d, u), argnums=1))


def test_casadi_ocp_matches_jax_ocp_cost_and_gradient(paper_envs):
    """At random points the two OCPs agree in cost and gradient up to the integrators' difference
    (the JAX plant integrates the reduced form on the manifold, CasADi the full λ-form), and that
    difference falls at RK4's order when the step is halved."""
    _, envs = paper_envs
    rng = np.random.default_rng(1)
    worst = {}
    for dt in (0.1, 0.05):
        mp = MP._replace(dt=dt)
        fg = jax_cost_and_grad(mp)
        errs = []
        for _ in range(4):
            data = random_instance(rng, envs, mp)
            U = rng.uniform(-1, 1, (mp.horizon, 2))
            fj, gj = fg(data, jnp.asarray(U))
            fj, gj = float(fj), np.asarray(gj).ravel()
            fc, gc = casadi_cost_and_grad(mp, data, U)
            errs.append((abs(fc - fj) / abs(fj), np.abs(gc - gj).max() / np.abs(gj).max()))
        worst[dt] = np.max(errs, axis=0)
    assert worst[0.1][0] < 1e-4 and worst[0.1][1] < 1e-3, worst
    # RK4 (local error dt^5 per step) over a horizon of fixed steps: halving dt cuts it >= 8x
    assert np.all(worst[0.05] < worst[0.1] / 8), worst


def batch(instances):
    return jax.tree.map(lambda *a: jnp.stack(a), *instances)


def test_ipopt_and_our_solver_reach_the_same_optimum(paper_envs):
    """Away from the obstacle (one optimum) IPOPT (tight) and our Gauss–Newton solver run to
    convergence from the same start reach the same solution; near it, IPOPT's solution is a
    stationary point of the JAX OCP (projected gradient ~0) even where the two pick different
    local optima."""
    _, envs = paper_envs
    rng = np.random.default_rng(2)
    solver = ipopt.IpoptMPC(MP, ROBOT, COST, tol=1e-10)
    mp = MP._replace(iters=200, tol=1e-9)
    far = [random_instance(rng, envs) for _ in range(3)]
    far = [d._replace(obstacle=d.obstacle.at[:2].add(20.0)) for d in far]
    near = [random_instance(rng, envs) for _ in range(3)]
    U0 = jnp.zeros((6, MP.horizon, 2))
    U, info, _ = mpc.solve_batch(mp, ROBOT, COST, batch(far + near), U0)
    fg = jax.jit(jax.vmap(jax_cost_and_grad(MP)))
    res = [solver.solve(d, U0[0]) for d in far + near]
    assert all(r.success for r in res)
    U_ip = jnp.asarray(np.stack([r.U for r in res]))
    f_ip, g_ip = fg(batch(far + near), U_ip)
    _, g_0 = fg(batch(far + near), U0)
    # the models differ by ~1e-5 in cost, so the solutions agree only where the optimum is sharp
    np.testing.assert_allclose(np.asarray(U[:3]), np.asarray(U_ip[:3]), atol=1e-2)
    np.testing.assert_allclose(np.asarray(f_ip[:3]), np.asarray(info.cost[:3]), rtol=1e-5)
    z, g, g0 = U_ip.reshape(6, -1), g_ip.reshape(6, -1), g_0.reshape(6, -1)
    pg = jax.vmap(solvers.proj_grad_norm)(z, g)
    pg0 = jax.vmap(solvers.proj_grad_norm)(jnp.zeros_like(z), g0)
    assert np.all(np.asarray(pg) < 1e-3 * np.asarray(pg0)), (pg, pg0)


def multistart_case(envs):
    """Three random instances and warm starts, the jitted multi-start solve and the single-start
    solves from each of the three starts of ``starts=3`` (9 solves)."""
    rng = np.random.default_rng(3)
    mp3 = MP._replace(starts=3)
    data = batch([random_instance(rng, envs) for _ in range(3)])
    U0 = jnp.asarray(rng.uniform(-0.5, 0.5, (3, MP.horizon, 2)))
    multi = jax.jit(
        jax.vmap(lambda d, u, mp: mpc.solve_multistart(mp, ROBOT, COST, d, u), in_axes=(0, 0, None)), static_argnums=2
    )
    starts = jax.vmap(lambda u: mpc.warm_starts(mp3, ROBOT, u))(U0)  # (3 instances, 3 starts, N, 2)
    rep = jax.tree.map(lambda a: jnp.repeat(a, 3, axis=0), data)
    U_s, info_s, _ = mpc.solve_batch(MP, ROBOT, COST, rep, starts.reshape(9, MP.horizon, 2))
    return data, U0, multi, U_s.reshape(3, 3, MP.horizon, 2), info_s.cost.reshape(3, 3)


def test_multistart_keeps_the_cheapest_start(paper_envs):
    """``starts=3`` returns the cheapest of the three single-start solves, never worse than the
    shifted start alone."""
    data, U0, multi, _, single = multistart_case(paper_envs[1])
    _, info3, _ = multi(data, U0, MP._replace(starts=3))
    # two programs (a nested vmap, a flat batch): the solver's accept tests may round apart by an ulp, which moves
    # U within the solver's tolerance (1e-5) and the cost by ~1e-11
    np.testing.assert_allclose(np.asarray(info3.cost), np.asarray(single.min(axis=1)), rtol=1e-8)
    assert np.all(np.asarray(info3.cost) <= np.asarray(single[:, 0]) + 1e-12)
    s = mpc.warm_starts(MP._replace(starts=3), ROBOT, jnp.full((MP.horizon, 2), 0.8))
    assert s.shape == (3, MP.horizon, 2) and float(s.max()) == 1.0 and float(s.min()) >= -1.0


@pytest.mark.slow  # a third trace of the solver for the degenerate case
def test_one_start_is_the_single_solve(paper_envs):
    data, U0, multi, U_s, _ = multistart_case(paper_envs[1])
    U1, _, _ = multi(data, U0, MP)  # the first start is U0 itself (inside the box)
    np.testing.assert_allclose(np.asarray(U1), np.asarray(U_s[:, 0]), atol=1e-4)  # the solver's tolerance


def encounter_case(envs):
    """Six instances, three with the obstacle moved 20 m away (no encounter), and their warm starts."""
    rng = np.random.default_rng(5)
    inst = [random_instance(rng, envs) for _ in range(6)]
    far = [d._replace(obstacle=d.obstacle.at[:2].add(20.0)) for d in inst[:3]]
    return batch(far + inst[3:]), jnp.asarray(rng.uniform(-0.5, 0.5, (6, MP.horizon, 2)))


def test_encounter_starts_batched_equal_each_environment_alone(paper_envs):
    """With ``encounter_dist`` set the batched rule (the lanes near the obstacle gathered and
    solved in rounds of ``encounter_share`` of the batch) gives every lane what the one-environment
    ``cond`` gives it, whichever lanes share its round: near lanes the cheapest of the three starts,
    the others the shifted start's solve."""
    data, U0 = encounter_case(paper_envs[1])
    gated = MP._replace(starts=3, encounter_dist=1.0, encounter_share=0.2, encounter_iters=MP.iters)  # 2 slots a round
    batched = lambda mp: jax.jit(jax.vmap(lambda d, u: mpc.solve_starts(mp, ROBOT, COST, d, u)))  # noqa: E731
    U, info, _, extra = batched(gated)(data, U0)
    extra = np.asarray(extra)
    assert not extra[:3].any() and extra[3:].sum() >= 3, extra  # at least two rounds
    _, all3, _, _ = batched(MP._replace(starts=3))(data, U0)
    _, one, _, _ = batched(MP)(data, U0)
    want = np.where(extra, np.asarray(all3.cost), np.asarray(one.cost))
    np.testing.assert_allclose(np.asarray(info.cost), want, rtol=1e-8)  # two programs: see the test above
    alone = jax.jit(lambda d, u: mpc.solve_starts(gated, ROBOT, COST, d, u))
    for i in range(6):
        Ui, info_i, _, extra_i = alone(jax.tree.map(lambda a: a[i], data), U0[i])  # noqa: B023
        assert bool(extra_i) == extra[i]
        np.testing.assert_allclose(float(info_i.cost), float(info.cost[i]), rtol=1e-8)
        np.testing.assert_allclose(np.asarray(Ui), np.asarray(U[i]), atol=1e-4)
    perm = np.array([5, 0, 4, 1, 3, 2])  # other lanes share each near lane's round
    Up, info_p, _, _ = batched(gated)(jax.tree.map(lambda a: a[perm], data), U0[perm])
    np.testing.assert_allclose(np.asarray(info_p.cost), np.asarray(info.cost)[perm], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(Up), np.asarray(U)[perm], atol=1e-12)


def test_one_environment_skips_the_turned_starts_outright(paper_envs):
    """Unbatched, the turned starts sit in one branch of a ``cond`` (not computed at a step with no
    encounter); at ``encounter_dist=0`` no step solves them and the decision is the single start's."""
    data, U0 = encounter_case(paper_envs[1])
    d0 = jax.tree.map(lambda a: a[3], data)
    gated = MP._replace(starts=3, encounter_dist=1.0)
    assert "cond[" in str(jax.make_jaxpr(lambda d, u: mpc.solve_starts(gated, ROBOT, COST, d, u))(d0, U0[3]))
    never = jax.jit(jax.vmap(lambda d, u: mpc.solve_starts(gated._replace(encounter_dist=0.0), ROBOT, COST, d, u)))
    U, info, _, extra = never(data, U0)
    _, one, _, _ = jax.jit(jax.vmap(lambda d, u: mpc.solve_starts(MP, ROBOT, COST, d, u)))(data, U0)
    assert not np.asarray(extra).any()
    np.testing.assert_allclose(np.asarray(info.cost), np.asarray(one.cost), rtol=1e-8)


def test_plan_clearance_of_a_robot_at_rest():
    """A robot at rest under zero torque stays put: its plan's clearance is the closest distance
    from its position to the constant-velocity obstacle at ``k dt + δ``, k = 1..N."""
    x0 = D.state_on_manifold(ROBOT.params, jnp.array([1.0, -2.0, 0.3]), 0.0, 0.0)
    obstacle = jnp.array([4.0, 1.0, -5.0, -5.0])
    mp = MP._replace(delta=0.05)
    data = mpc.OCPData(x0=x0, ref=jnp.zeros((mp.horizon + 1, 8)), obstacle=obstacle, u_prev=jnp.zeros(2))
    got = float(mpc.plan_clearance(mp, ROBOT, data, jnp.zeros((mp.horizon, 2))))
    t = np.arange(1, mp.horizon + 1) * mp.dt + mp.delta
    pos = np.array([4.0, 1.0]) + t[:, None] * np.array([-5.0, -5.0])
    want = np.linalg.norm(pos - np.array([1.0, -2.0]), axis=1).min()
    assert 0 < np.argmin(np.linalg.norm(pos - np.array([1.0, -2.0]), axis=1)) < mp.horizon - 1  # closest mid-horizon
    np.testing.assert_allclose(got, want, rtol=1e-12)
