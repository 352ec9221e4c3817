"""The cost protocol (gpcjax.objective): the Gauss-Newton model from a cost's declared structure, with the
residual's Jacobian declared or computed; a cost without that structure solved by Newton's method; and the
generic modules reaching the robot and the cost only through the protocols."""

import ast
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
import pytest

from gpcjax import config, mpc, objective
from gpcjax import robot as robots
from gpcjax.cost import CostParams, running_cost

ROBOT, MP = robots.ddmr(), mpc.MPCParams()


def instances(rec):
    """OCP instances the closed-loop MPC met through its encounters, each with its warm start."""
    e, t = np.meshgrid(np.arange(8), [20, 28, 34], indexing="ij")
    return mpc.instances_from_record(rec, MP, e.ravel(), t.ravel())


class Computed(CostParams):
    """The paper's cost with its residual's Jacobian computed, not declared."""

    residual_rows = None


class PlainCost(NamedTuple):
    """The paper's running cost with no declared structure: only ``running``."""

    weights_of: CostParams = CostParams()

    def running(self, s, ref_row, obstacle_xy):
        return running_cost(self.weights_of, s, ref_row, obstacle_xy)


def test_gauss_newton_model_equals_with_the_residual_jacobian_computed(encounter_closed_loop):
    data, U0 = instances(encounter_closed_loop)
    model = jax.jit(jax.vmap(lambda c, d, z: mpc.gauss_newton_model(MP, ROBOT, c, d, z), in_axes=(None, 0, 0)))
    z = U0.reshape(U0.shape[0], -1)
    g, H = model(CostParams(), data, z)
    g_c, H_c = model(Computed(), data, z)
    np.testing.assert_allclose(g_c, g, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(H_c, H, rtol=1e-12, atol=1e-12)
    assert objective.least_squares(CostParams()) and not objective.least_squares(PlainCost())


def test_a_cost_without_least_squares_structure_is_solved_by_newton(encounter_closed_loop):
    data, U0 = instances(encounter_closed_loop)

    def solve(mp, cost):
        return jax.jit(jax.vmap(lambda d, u: mpc.solve(mp, ROBOT, cost, d, u)))(data, U0)

    plain = solve(MP, PlainCost())
    newton = solve(MP._replace(solver="newton"), CostParams())
    for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(newton)):
        np.testing.assert_array_equal(a, b)
    gauss_newton = solve(MP, CostParams())
    assert not np.array_equal(gauss_newton[1].iters, newton[1].iters)  # the fallback is another solver
    np.testing.assert_allclose(plain[1].cost, gauss_newton[1].cost, rtol=1e-3)  # the same optimum


def test_cost_group_picks_the_cost_by_name():
    assert config.parse_cost({}) == CostParams() and config.parse_cost({"name": "paper", "k": 6.0}).k == 6.0
    for section, key in (({"name": "mine"}, "cost.name"), ({"k": -1.0}, "cost.k")):
        with pytest.raises(config.ConfigError, match=key):
            config.parse_cost(section)


GENERIC = ("sim", "mpc", "gpc", "dataset", "features", "featuremath", "barrier", "controller", "runtime", "scenarios")


def test_generic_modules_import_neither_the_ddmr_nor_the_papers_cost():
    """The DDMR (gpcjax.dynamics) and the paper's cost (gpcjax.cost) are reached through gpcjax.robot and
    gpcjax.objective only: no generic module imports them."""
    root = Path(__file__).resolve().parents[1] / "gpcjax"
    for name in GENERIC:
        tree = ast.parse((root / f"{name}.py").read_text())
        imported = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                imported |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module:
                imported.add(node.module)
                imported |= {f"{node.module}.{a.name}" for a in node.names}
        assert not imported & {"gpcjax.dynamics", "gpcjax.cost"}, (name, sorted(imported))
