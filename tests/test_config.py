"""Config composition, validation errors, and the smoke pipeline end to end."""

import json
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from gpcjax import dynamics
from gpcjax.cli import CONF_DIR, run_from_config
from gpcjax.config import ConfigError, parse


def composed(*overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=list(overrides))
    return OmegaConf.to_container(cfg, resolve=True)


def test_defaults_match_dataclass_defaults():
    rp = parse(composed())
    for name in dynamics.DDMRParams._fields:
        assert getattr(rp.robot, name) == pytest.approx(getattr(dynamics.DDMRParams(), name), rel=1e-12), name
    assert rp.scenario.n_steps == 400 and len(rp.scenario.trajectories) == 10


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
        ("tau_max=0", "tau_max: must be > 0"),
    ],
)
def test_bad_values_give_one_clear_error(override, match):
    with pytest.raises(ConfigError, match=match):
        parse(composed(override))


@pytest.mark.slow
def test_smoke_pipeline_writes_metrics_and_figures(tmp_path: Path):
    run_from_config(composed("experiment=smoke"), tmp_path)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["scenario"]["n_envs"] == 6
    assert (tmp_path / "figures" / "trajectories.png").stat().st_size > 10_000
    assert (tmp_path / "report.md").exists()
