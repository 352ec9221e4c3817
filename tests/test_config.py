"""Config composition, validation errors, and the smoke pipeline end to end."""

import json
from pathlib import Path

import pytest
from conftest import composed

from gpcjax import dynamics
from gpcjax.config import ConfigError, parse


def test_defaults_match_dataclass_defaults():
    rp = parse(composed())
    assert rp.robot.name == "ddmr"
    for name in dynamics.DDMRParams._fields:
        assert getattr(rp.robot.params, name) == pytest.approx(getattr(dynamics.DDMRParams(), name), rel=1e-12), name
    assert rp.scenario.n_steps == 400 and len(rp.scenario.trajectories) == 10


def test_the_yaml_defaults_are_the_parameter_classes_defaults():
    """One source of defaults: ``conf/`` mirrors the parameter classes exactly, so the composed
    default config parses to what an empty mapping parses to (every field from its class's default),
    group by group and for the top-level keys."""
    import dataclasses

    from gpcjax import cost, features, mpc
    from gpcjax.gp.fit import FitConfig
    from gpcjax.gpc import GPCParams

    def fields(p):
        return p._asdict() if hasattr(p, "_asdict") else dataclasses.asdict(p)

    yaml, classes = parse(composed()), parse({})
    for f in dataclasses.fields(yaml):
        assert getattr(yaml, f.name) == getattr(classes, f.name), f.name
    assert yaml == classes
    for name, default in (
        ("gpc", GPCParams()),
        ("mpc", mpc.MPCParams()),
        ("cost", cost.CostParams()),
        ("gp", FitConfig()),
        ("features", features.FeatureSpec()),
    ):  # the groups' classes as a user constructs them (the run sets mpc's dt, tau_max from the scenario)
        got, want = fields(getattr(yaml, name)), fields(default)
        assert set(got) == set(want), name
        assert {k: v for k, v in got.items() if k not in ("dt", "tau_max")} == {
            k: v for k, v in want.items() if k not in ("dt", "tau_max")
        }, name


def test_soft_cost_changes_only_the_collision_steepness():
    paper, soft = parse(composed()).cost, parse(composed("cost=soft")).cost
    assert paper.k == 20.0 and soft.k == 6.0
    assert soft._replace(k=paper.k) == paper


@pytest.mark.parametrize(
    "override,match",
    [
        ("scenario.dt=-0.1", "scenario.dt: must be > 0"),
        ("scenario.trajectories=[sine_1,spiral]", "unknown trajectory 'spiral'"),
        ("scenario.dt=fast", "scenario.dt: expected a number"),
        ("scenario.envs=[3,90]", r"scenario.envs\[1\]: index 90 out of range"),
        ("robot.m_B=0", "robot.m_B: must be > 0"),
        ("+robot.mass=3", "robot.mass: unknown key"),
        ("cost.k=-1", "cost.k: must be > 0"),
        ("mpc.encounter_share=1.5", r"mpc.encounter_share: must be in \(0, 1\]"),
        ("mpc.encounter_dist=-0.5", "mpc.encounter_dist: must be >= 0 or null"),
        ("tau_max=0", "tau_max: must be > 0"),
        ("experiment.name=s9", "experiment.name: must be one of"),
        ("+experiment.env=sine_1|nothing", "experiment.env: unknown environment"),
        ("gpc.second_split=random", "gpc.second_split: must be env, trajectory or null"),
        ("gp.features.obstacle_scale=-1", "gp.features.obstacle_scale: must be > 0 or null"),
        ("gp.refine_steps=-2", "gp.refine_steps: must be >= 0"),
        ("gpc.switch_quantile=1.5", r"gpc.switch_quantile: must be in \(0, 1\) or null"),
        ("gpc.dagger_keep=some", "gpc.dagger_keep: must be one of"),
        ("gpc.dagger_select=best", "gpc.dagger_select: must be one of"),
        ("gpc.dagger_steps=-1", "gpc.dagger_steps: must be >= 0"),
        ("gpc.gains=[]", "gpc.gains: needs one or more gains > 0"),
        ("gpc.gains=[1.0,0]", "gpc.gains: needs one or more gains > 0"),
        ("gpc.gains=[1.0,fast]", r"gpc.gains\[1\]: expected a number"),
        ("gpc.lookahead_cost=tracking", "gpc.lookahead_cost: must be one of"),
        ("gpc.alpha=0.5", "gpc.alpha: 0.5 has no effect while gpc.switch_quantile=0.91"),
    ],
)
def test_bad_values_give_one_clear_error(override, match):
    with pytest.raises(ConfigError, match=match):
        parse(composed(override))


@pytest.mark.slow
def test_smoke_pipeline_writes_metrics_and_figures(smoke_run: Path):
    metrics = json.loads((smoke_run / "metrics.json").read_text())
    assert metrics["scenario"]["n_envs"] == 6
    d = metrics["dataset"]
    assert d["n_samples"] == d["n_envs"] * d["n_steps"] == 360
    assert 0 <= d["mpc_collisions"] <= 6
    gp = metrics["gp"]
    # 240 MPC samples of the 4 training envs, plus the states of one DAgger round labelled by the MPC: all 240
    # where its rollouts collide nowhere, those up to the first collision where one does (gpc.dagger_keep)
    assert gp["kind"] == "sgpr" and gp["dagger_rounds"] == 1
    assert 0 <= gp["dagger_1_train_collisions"] <= 4
    assert 240 < gp["n_train"] <= 480 and (gp["n_train"] == 480) == (gp["dagger_1_train_collisions"] == 0)
    assert 0.0 <= gp["test_coverage_1sigma"] <= gp["test_coverage_2sigma"] <= 1.0
    assert gp["test_coverage_1sigma_tracking"] <= gp["test_coverage_2sigma_tracking"]
    assert abs(gp["test_nll_tracking"]) < 1e3  # the held-out Gaussian NLL per class is reported
    cl = metrics["closed_loop"]
    assert cl["test_envs"] == 2 and cl["cost_ratio_median"] > 0 and cl["split"] == "env"
    assert metrics["closed_loop_trajectory"]["split"] == "trajectory"  # the second split, reported too
    # regression guards on two held-out closed loops through an encounter: chaotic, so another CPU's last bits
    # move every figure; the bounds leave that room and still catch a broken controller. The look-ahead
    # supervisor hands over before the encounter (measured at this size, α = 0: ratio medians 0.99 and 1.23,
    # where this poor GPC alone costs 2-4x the MPC), so it stays far below the GPC alone's bound
    for sec in ("closed_loop", "closed_loop_trajectory"):
        c = metrics[sec]
        assert c["lookahead_collisions"] <= 1 and c["lookahead_cost_ratio_median"] <= 2.0, (sec, c)
        assert 0 < c["lookahead_gpc_share"] < 1 and c["cost_ratio_p90"] >= c["cost_ratio_median"]
        # regression guard for the imitation: with learnt inducing inputs (gp.learn_inducing) the GPC alone passes
        # the held-out encounters (ratio medians 1.86 and 2.15 measured, no collision); with the inducing inputs
        # left at k-means it cost 4.38 (one collision) and 3.27. A collision of one of two is left to chance
        assert c["gpc_collisions"] <= 1 and c["cost_ratio_median"] <= 5.0, (sec, c)
        assert c["supervised_collisions"] <= 1, (sec, c)
        # the GPC through the barrier filter: no collision; at the defaults (γ = 8, R = 0.4) it never acts on
        # these two encounters (measured: active on 0.000 of the steps, closest 0.481 / 0.819 m; at γ = 2,
        # R = 0.5 it acted on 0.142 / 0.050 and cost 1.218 / 2.129), and where it never acts it is the GPC
        assert c["barrier_collisions"] == 0 and c["barrier_min_obstacle_distance"] > 0.3, (sec, c)
        assert 0 <= c["barrier_active_share"] < 0.5, (sec, c)
        if c["barrier_active_share"] == 0:  # the same closed loop up to XLA's fusion rounding (6e-13 relative
            # measured), which the encounter amplifies by a factor that depends on the CPU's last bits
            assert c["barrier_total_cost"] == pytest.approx(c["gpc_total_cost"], rel=1e-6), (sec, c)
    gt = metrics["gp_trajectory"]
    assert 240 < gt["n_train"] <= 480 and (gt["n_train"] == 480) == (gt["dagger_1_train_collisions"] == 0)
    assert 0.0 <= cl["supervised_gpc_share"] <= 1.0
    t = metrics["timing"]
    assert t["mpc_step_ms_mean"] > 0 and t["gpc_step_ms_mean"] > 0 and t["barrier_gpc_step_ms_mean"] > 0
    # wall seconds per stage: every stage of the run, the nested ones inside their parent's time
    st = metrics["stages"]
    top = [k for k in st if "/" not in k and k != "total"]
    assert sorted(top) == ["dataset", "env", "report", "scenario", "trajectory"], st
    assert sum(st[k] for k in top) <= st["total"] + 1e-3
    for split in ("env", "trajectory"):
        parts = [k for k in st if k.startswith(f"{split}/") and k.count("/") == 1]
        assert {f"{split}/first_fit", f"{split}/dagger", f"{split}/closed_loops"} <= set(parts), st
        assert sum(st[k] for k in parts) <= st[split] + 1e-3, (split, st)
    assert "env/timing" in st and "env/figures" in st and "trajectory/timing" not in st
    for f in ("trajectories", "mpc_all_envs", "gpc_vs_mpc_heldout", "gpc_torques_heldout", "timing_hist"):
        assert (smoke_run / "figures" / f"{f}.png").stat().st_size > 10_000, f
    # report.md opens with the headline: one row per split from the metrics, then the held-out encounter
    head, details = (smoke_run / "report.md").read_text().split("# Details")
    assert "## Headline" in head and "figures/gpc_vs_mpc_heldout.png" in head and "## closed_loop" in details
    for sec in ("closed_loop", "closed_loop_trajectory"):
        c = metrics[sec]
        row = f"| {c['split']} | {c['test_envs']} | {c['cost_ratio_median']:.4g} | {c['cost_ratio_p90']:.4g} |"
        assert row in head, (row, head)
    # the run names its data set by absolute path and content key: readable from any directory
    ds_ref = json.loads((smoke_run / "dataset.json").read_text())
    assert Path(ds_ref["path"]).is_absolute() and Path(ds_ref["path"]).name == ds_ref["key"]
    assert (Path(ds_ref["path"]) / "dataset.npz").exists()
    assert (smoke_run / "gp_checkpoint" / "gp_config.json").exists()


@pytest.mark.slow
def test_variance_notebook_executes_on_the_smoke_run(smoke_run: Path, monkeypatch):
    import nbformat
    from nbclient import NotebookClient

    root = Path(__file__).resolve().parent.parent
    nb = nbformat.read(root / "notebooks" / "gp_variance.ipynb", as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code")  # stored clean
    monkeypatch.setenv("GPCJAX_RUN", str(smoke_run))
    monkeypatch.setenv("GPCJAX_CPU_DEVICES", "1")
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(root)}}).execute()
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "variance near the obstacle" in text


def test_gpc_paper_is_the_papers_gpc():
    """``gpc=paper`` is the paper's GPC as the ablation defines it: no DAgger, gain 1, no refinement, RBF, the
    state and reference inputs (d = 24), every other key the default's."""
    spelled = composed(
        "gpc.dagger_rounds=0",
        "gpc.gains=[1.0]",
        "gpc.refine_rounds=0",
        "gp.kernel=rbf",
        "gp.features.encounter=false",
        "gp.features.cpa=false",
        "gp.features.barrier=false",
    )
    assert composed("gpc=paper") == spelled
    rp = parse(composed("gpc=paper"))
    assert rp.features.dim == 24 and rp.gpc.dagger_rounds == 0 and rp.gp.kernel == "rbf"


def test_ablation_collect_refuses_with_runs_missing(tmp_path, monkeypatch, capsys):
    """On a clone (no runs) ``--collect`` names the missing runs and writes nothing."""
    import importlib.util

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("_ablation_under_test", root / "benchmarks" / "ablation.py")
    ab = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ab)
    assert ab.ROWS["paper"] == ["gpc=paper"]
    monkeypatch.setattr(ab, "RUNS", tmp_path / "runs" / "ablation")
    monkeypatch.setattr(ab, "ROOT", tmp_path)
    monkeypatch.setattr(ab, "OUT", tmp_path / "results")
    monkeypatch.setattr(ab, "README", tmp_path / "README.md")
    (tmp_path / "README.md").write_text("x")
    with pytest.raises(SystemExit, match=r"7 runs missing.*default/seed0.*paper/seed2.*timing/seed0"):
        ab.main(["--collect", "--readme"])
    assert not (tmp_path / "results").exists() and (tmp_path / "README.md").read_text() == "x"


def test_ablation_names_a_run_made_with_another_configuration(tmp_path):
    """A finished run whose saved configuration is not what its row composes today (a default changed since) is
    stale: the keys that differ are named (paths ignored), and today's configuration is not stale."""
    import importlib.util

    from omegaconf import OmegaConf

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("_ablation_stale", root / "benchmarks" / "ablation.py")
    ab = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ab)
    cfg = composed("seed=1", "gpc=paper")
    (tmp_path / ".hydra").mkdir()
    OmegaConf.save(OmegaConf.create({**cfg, "cache_dir": "/elsewhere"}), tmp_path / ".hydra" / "config.yaml")
    assert ab.stale_keys(tmp_path, ["gpc=paper"], 1) == []
    old = {**cfg, "gpc": {k: v for k, v in cfg["gpc"].items() if k != "refine_rounds"}, "seed": 1}
    old["gp"] = {**cfg["gp"], "steps": 150}
    OmegaConf.save(OmegaConf.create(old), tmp_path / ".hydra" / "config.yaml")
    assert ab.stale_keys(tmp_path, ["gpc=paper"], 1) == ["gp.steps", "gpc.refine_rounds"]


def test_experiment_full_is_the_default_before_its_time_bound():
    """``experiment=full``: the default run as it was before the 600 s bound (4 DAgger rounds of 50 steps,
    a first fit of 150 steps, timing over 10 environments, one start, no refinement); the default itself is the
    adopted faster training with the multi-start expert near the obstacle and the closed-loop refinement."""
    old = ("gpc.dagger_rounds=4", "gpc.dagger_steps=50", "gp.steps=150", "gpc.timing_envs=10", "mpc.starts=1")
    assert parse(composed("experiment=full")) == parse(composed(*old, "gpc.refine_rounds=0"))
    rp = parse(composed())
    assert (rp.gpc.dagger_rounds, rp.gpc.dagger_steps, rp.gp.steps, rp.gpc.timing_envs) == (2, 25, 100, 4)
    assert rp.gpc.refine_rounds == 3
    assert (rp.mpc.starts, rp.mpc.encounter_dist, rp.mpc.encounter_iters) == (3, 0.75, 10)
