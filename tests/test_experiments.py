"""The paper's experiments at smoke size, end to end: each writes its metrics, report and figures.

They share the test run's smoke cache, so the data set and the pipeline's GP fit are reused
(the fit cache is itself checked: ``table3``, ``timing`` and ``showcase`` must not refit).
"""

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import PAPER_EXPERIMENTS, composed

from gpcjax.experiments import paper

EXPECT = {
    "s1": ("s1", ["s1_torques", "s1_closed_loop"]),
    "s2": ("s2", ["s2_torques", "s2_closed_loop"]),
    "s5": ("s5", ["s5_torques"]),
    "table3": ("table3", []),
    "timing": ("timing", ["timing_hist", "timing_per_scenario"]),
    "showcase": ("showcase", ["showcase_ellipse_1_vs_lemniscate_1", "showcase_sine_1_vs_ellipse_1"]),
}


def test_the_experiment_runs_fixture_runs_every_experiment_checked_here():
    assert tuple(EXPECT) == PAPER_EXPERIMENTS  # conftest.py's experiment_runs


@pytest.mark.slow
@pytest.mark.parametrize("name", list(EXPECT))
def test_experiment_writes_metrics_report_and_figures(experiment_runs, name):
    run_dir: Path = experiment_runs[name]
    section, figs = EXPECT[name]
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert section in metrics and metrics["gp"]["n_train"] > 0
    for f in figs:
        assert (run_dir / "figures" / f"{f}.png").stat().st_size > 10_000, f
    assert (run_dir / "report.md").read_text().startswith("# ")


@pytest.mark.slow
def test_s1_trains_on_the_first_half_only(experiment_runs):
    m = json.loads((experiment_runs["s1"] / "metrics.json").read_text())
    s1 = m["s1"]
    assert s1["train_steps"] == s1["test_steps"] == 30 and m["gp"]["n_train"] == 30
    # the GP reproduces the torques it was trained on far better than the unseen half's
    assert s1["train_nrmse"] < s1["test_nrmse"]


@pytest.mark.slow
def test_table3_costs_are_consistent_with_the_data_set(experiment_runs):
    m = json.loads((experiment_runs["table3"] / "metrics.json").read_text())
    rows = m["table3"]["rows"]
    assert [r["seen_in_training"] for r in rows] == [True, False]
    for r in rows:
        assert r["cost_ratio"] == pytest.approx(r["gpc_total_cost"] / r["mpc_total_cost"], rel=1e-12)
        assert r["gpc_collision"] == (r["gpc_min_obstacle_distance"] < 0.3)
    assert m["gp"]["reused"] is True  # the pipeline's fit, from the GP cache
    ds_path = json.loads((experiment_runs["table3"] / "dataset.json").read_text())["path"]
    ds = np.load(Path(ds_path) / "dataset.npz")
    assert {round(r["mpc_total_cost"], 6) for r in rows} <= {round(float(c), 6) for c in ds["total_cost"]}


@pytest.mark.slow
def test_timing_reports_both_controllers_and_slsqp(experiment_runs):
    t = json.loads((experiment_runs["timing"] / "metrics.json").read_text())["timing"]
    assert t["steps_per_env"] == 20 and t["envs_timed"] == 1 and t["slsqp_envs_timed"] == 1
    for k in ("mpc_step_ms_mean", "gpc_step_ms_mean", "slsqp_step_ms_mean", "slsqp_tight_step_ms_mean"):
        assert t[k] > 0
    assert t["slsqp_ftol"] == 1e-6 and t["slsqp_tight_ftol"] == 1e-12  # scipy's default, and the reference's
    assert t["speedup_mean"] == pytest.approx(t["mpc_step_ms_mean"] / t["gpc_step_ms_mean"])
    # per-scenario totals are the per-step times summed over the 20 steps
    assert t["mpc_scenario_s_mean"] == pytest.approx(20 * t["mpc_step_ms_mean"] / 1000, rel=1e-9)
    # every way to decide, timed in the same run (keys present and positive)
    names = (
        "gpc_var_exact",
        "gpc_var_float32",
        "gpc_var_lowrank",
        "gpc_f32mean",
        "gpc_barrier",
        "numpy",
        "numpy_var_exact",
    )
    for name in (*names, "mpc_iters3"):
        assert t[f"{name}_step_ms_median"] > 0 and t[f"{name}_step_ms_std"] >= 0, name


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_splits_are_disjoint_and_the_trajectory_split_holds_out_whole_curves(seed):
    from types import SimpleNamespace

    from gpcjax import scenarios
    from gpcjax.experiments.training import split_rows

    sp = scenarios.ScenarioParams()
    ds = SimpleNamespace(n_envs=90, env_id=np.arange(90))
    robot = np.array([p[0] for p in scenarios.env_pairs(len(sp.trajectories))])
    for how in ("env", "trajectory"):
        train, test = split_rows(ds, sp, how, 0.2, seed)
        assert np.intersect1d(train, test).size == 0 and np.union1d(train, test).size == 90
        assert test.size == 18  # 20 % of the environments; 2 of 10 curves, 9 environments each
        if how == "trajectory":
            held = np.unique(robot[test])
            assert held.size == 2 and not np.isin(robot[train], held).any()
            assert np.isin(robot, held).sum() == test.size  # every environment of a held-out curve


@pytest.mark.slow
def test_dagger_select_and_output_gain_return_what_scores_best_on_the_validation_environments(smoke_cache, smoke_run):
    from dataclasses import replace

    from gpcjax import dataset, gpc, scenarios, sim
    from gpcjax.config import parse
    from gpcjax.experiments import loops as L
    from gpcjax.experiments import stages
    from gpcjax.experiments import training as T
    from gpcjax.gp import fit as gpfit

    over = ["experiment=smoke", f"cache_dir={smoke_cache}", "gpc.dagger_select=validation", "gpc.dagger_rounds=2"]
    gains = (0.8, 1.0, 1.25)
    rp = parse(composed(*over, f"gpc.gains=[{','.join(map(str, gains))}]"))
    envs = stages.build_envs(rp)
    ds = dataset.generate(stages.dataset_spec(rp), rp.cache_dir / "datasets", progress=False)
    train, test = T.split_rows(ds, rp.scenario, rp.gpc.split, rp.gpc.test_fraction, rp.seed)
    key = stages.dataset_spec(rp).key
    model, m = T.train_gpc(rp, ds, envs, train, rp.gp, rp.features, rp.gpc, key)
    # the validation environments: the training pairs only, in new geometry
    val = T.validation_set(rp, ds, train, rp.gpc.validation_seed)
    assert sorted(np.asarray(val.envs.env_id).tolist()) == sorted(ds.env_id[train].tolist())
    assert not set(np.asarray(val.envs.env_id).tolist()) & set(ds.env_id[test].tolist())
    same = scenarios.take(envs, train)
    assert np.abs(np.asarray(val.envs.ref[:, :60, :2]) - np.asarray(same.ref[:, :60, :2])).max() > 0.01
    # one score per model (first fit + 2 refits); the chosen one is their best
    keys = list(zip(m["dagger_val_collisions"], m["dagger_val_cost_ratio_median"], strict=True))
    assert len(keys) == 3 and keys[m["dagger_selected"]] == min(keys)
    # then one score per gain of that model (at gain 1 its own score again); the chosen gain is their best
    gkeys = list(zip(m["gain_val_collisions"], m["gain_val_cost_ratio_median"], strict=True))
    assert len(gkeys) == 3 and gkeys[1] == min(keys) and m["gain"] == gains[gkeys.index(min(gkeys))]
    # the returned GP is DAgger's choice (cached, so gains [1.0] returns it as it is) with its outputs times the
    # gain; rescored independently it scores the best of the gains
    rp1 = parse(composed(*over, "gpc.gains=[1.0]"))
    plain, m1 = T.train_gpc(rp1, ds, envs, train, rp1.gp, rp1.features, rp1.gpc, key)
    assert "gain" not in m1 and m1["dagger_selected"] == m["dagger_selected"]
    X = dataset.training_arrays(ds, rp.features, train[:1])[0][:50]
    mu1, v1, _ = (np.asarray(a) for a in gpfit.predict(plain, X))
    mu, v, _ = (np.asarray(a) for a in gpfit.predict(model, X))
    np.testing.assert_allclose(mu, m["gain"] * mu1, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(v, m["gain"] ** 2 * v1, rtol=1e-12, atol=1e-18)
    s = T.gpc_alone_score(rp, L.make_controller(rp, model, rp.features), val)
    assert (s["collisions"], s["cost_ratio_median"]) == min(gkeys)
    # the fit metrics are the chosen model's: the first fit saw the MPC data only, every refit more
    n_first = len(train) * rp.scenario.n_steps
    assert (m["n_train"] == n_first) == (m["dagger_selected"] == 0) and m["n_train"] >= n_first
    # DAgger's first round: the first fit drives on the training environments (its cost as the GPC alone's there)
    first, _, _ = T.first_fit(rp1, ds, train, rp1.gp, rp1.features, key)
    _, mm = T.train_gpc(rp1, ds, envs, train, rp1.gp, rp1.features, replace(rp1.gpc, dagger_rounds=1), key)
    ctrl = L.make_controller(rp1, first, rp1.features)
    rec = sim.rollout(gpc.gpc_policy(False), ctrl, same, rp1.robot, rp1.cost, L.sim_params(rp1, ctrl.spec))
    alone = float(np.sum(sim.summarize(rec, rp1.scenario.collision_radius)["total_cost"]))
    # two compiled programs (the blocked shadow rollout, the GPC alone): the same closed loop up to rounding that
    # the encounter amplifies by a CPU-dependent factor
    assert mm["dagger_1_train_cost"] == pytest.approx(alone, rel=1e-6)


def test_closed_loop_summary_counts_and_ranks_the_rows():
    rows = [
        {
            "mpc_total_cost": m,
            "gpc_total_cost": g,
            "gpc_collision": gc,
            "supervised_total_cost": s,
            "supervised_collision": False,
            "supervised_gpc_share": share,
        }
        for m, g, gc, s, share in ((2.0, 3.0, True, 2.0, 0.5), (4.0, 4.0, False, 5.0, 1.0), (1.0, 1.2, False, 1.1, 0.0))
    ]
    cl = paper.closed_loop_summary(rows)
    assert cl["test_envs"] == 3 and cl["mpc_total_cost"] == 7.0 and cl["gpc_total_cost"] == pytest.approx(8.2)
    assert cl["cost_ratio_median"] == pytest.approx(1.2)  # ratios 1.5, 1.0, 1.2
    assert cl["cost_ratio_p90"] == pytest.approx(1.2 + 0.8 * 0.3)  # linear between the two largest
    assert cl["gpc_collisions"] == 1 and cl["supervised_collisions"] == 0
    assert cl["supervised_cost_ratio_median"] == pytest.approx(1.1) and cl["supervised_gpc_share"] == 0.5
