"""The run's held-out record (``heldout.npz``) and the README's figure drawn from it: the per-environment
ratios agree with the run's own ``metrics.json`` summary, the encounter is the held-out environment the
MPC passes closest, and ``benchmarks/readme_figure.py`` draws it."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow  # the smoke run


def test_heldout_record_matches_the_metrics_and_the_data_set(smoke_run):
    m = json.loads((smoke_run / "metrics.json").read_text())
    with np.load(smoke_run / "heldout.npz") as z:
        rec = dict(z)
    splits = [str(s) for s in rec["splits"]]
    assert splits == [m["closed_loop"]["split"], m["closed_loop_trajectory"]["split"]]
    for s, key in zip(splits, ("closed_loop", "closed_loop_trajectory")):
        cl = m[key]
        assert rec[f"ratio_gpc_{s}"].shape == rec[f"ratio_sup_{s}"].shape == (cl["test_envs"],)
        assert np.median(rec[f"ratio_gpc_{s}"]) == pytest.approx(cl["cost_ratio_median"], rel=1e-12)
        assert np.percentile(rec[f"ratio_gpc_{s}"], 90) == pytest.approx(cl["cost_ratio_p90"], rel=1e-12)
        assert np.median(rec[f"ratio_sup_{s}"]) == pytest.approx(cl["supervised_cost_ratio_median"], rel=1e-12)
    ds_dir = Path(json.loads((smoke_run / "dataset.json").read_text())["path"])
    with np.load(ds_dir / "dataset.npz") as z:
        dmin, x, x_final = z["min_obstacle_distance"], z["x"], z["x_final"]
    rows = rec[f"rows_{splits[0]}"]
    r = rows[np.argmin(dmin[rows])]
    np.testing.assert_array_equal(rec["x_mpc"], np.concatenate([x[r], x_final[r][None]]))
    assert rec["x_gpc"].shape == rec["x_sup"].shape == rec["x_mpc"].shape
    assert rec["obstacle"].shape[0] == rec["ref"].shape[0] == x.shape[1]


def test_readme_figure_is_drawn_from_a_run(smoke_run, tmp_path):
    spec = importlib.util.spec_from_file_location("readme_figure", ROOT / "benchmarks" / "readme_figure.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.main([str(smoke_run), "--out", str(tmp_path / "fig.png")])
    assert out.stat().st_size > 10_000
    assert (smoke_run / "figures" / "heldout.png").exists()  # the run draws the same figure
    with pytest.raises(SystemExit, match="heldout.npz"):
        mod.main([str(tmp_path), "--out", str(tmp_path / "none.png")])
