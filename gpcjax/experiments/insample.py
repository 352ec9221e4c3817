"""In-sample imitation: can a GP reproduce the MPC's closed loop where it has all the data?

The MPC drives a few short environments through their obstacle encounters; an *exact* GP (no
sparse approximation, no held-out generalisation in play) is fitted to every one of its
decisions; then the GPC alone drives the same environments from the same initial states. What
is left of the GPC/MPC cost gap is the learner's own limit: its kernel, its features, and the
closed loop's amplification of small torque errors through the encounter.

Used by the regression guard in ``tests/test_gpc.py`` and by ``studies/imitation/insample.py`` (the
kernels compared).
"""

from __future__ import annotations

import numpy as np

from gpcjax import controller, features, gpc, mpc, scenarios, sim
from gpcjax import robot as robots
from gpcjax.cost import CostParams
from gpcjax.gp import fit as gpfit

# three trajectories -> six environments, 6 s each, the obstacle met between 3 and 5.4 s (the smoke
# configuration's environments)
SCENARIO = scenarios.ScenarioParams(
    trajectories=("lemniscate_1", "ellipse_1", "sine_1"),
    pad=20,
    run_steps=60,
    clear_start=1.5,
    meet_window=(0.5, 0.9),
)


def in_sample(kernel: str = "rbf", steps: int = 50, sp: scenarios.ScenarioParams = SCENARIO) -> dict[str, np.ndarray]:
    """The MPC's closed loops in the environments of ``sp``, an exact GP (``kernel``, ``steps``
    Adam steps of ML-II) of all its decisions, and the GPC's closed loops from the same states.

    Returns per environment (E,): ``ratio`` (GPC / MPC total cost), ``gpc_collision``,
    ``mpc_collision``, ``gpc_min_distance`` (m).
    """
    envs = scenarios.make_envs(sp)
    robot, cp, mp = robots.ddmr(), CostParams(), mpc.MPCParams()
    feat = features.FeatureSpec(dt=sp.dt, cpa=False, barrier=False)  # d = 36, as the study measured it
    T = sp.n_steps
    spm = sim.SimParams(dt=sp.dt, n_steps=T, preview=mp.horizon, tau_max=mp.tau_max)
    rec_m = sim.rollout(mpc.mpc_policy(mp), (robot, cp), envs, robot, cp, spm)
    X = np.asarray(features.batch(feat, rec_m.x[:, :T], rec_m.obs_ref, rec_m.obstacle[:, :T]))
    Y = np.asarray(rec_m.tau).reshape(-1, 2)
    cfg = gpfit.FitConfig(kind="exact", kernel=kernel, steps=steps, hyper_subset=None)
    model, _ = gpfit.fit(X, Y, cfg, progress=False)
    ctrl = controller.from_model(model, feat, mp.tau_max)
    rec_g = sim.rollout(gpc.gpc_policy(False), ctrl, envs, robot, cp, spm)
    sm, sg = sim.summarize(rec_m, sp.collision_radius), sim.summarize(rec_g, sp.collision_radius)
    return {
        "ratio": np.asarray(sg["total_cost"]) / np.asarray(sm["total_cost"]),
        "gpc_collision": np.asarray(sg["collision"]),
        "mpc_collision": np.asarray(sm["collision"]),
        "gpc_min_distance": np.asarray(sg["min_obstacle_distance"]),
    }
