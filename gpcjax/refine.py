"""Closed-loop refinement of the GPC's mean weights through the differentiable simulator.

Imitation fits the GP to the MPC's inputs state by state; the closed loop compounds what is left
(the GPC turns back later, and a small shortfall of the evasive input grows into a close pass).
This module tunes the controller's mean weights ``w`` (o, m) (``μ(x) = k(x)ᵀ w``, every other
array fixed) by gradient descent on the closed-loop cost itself, through the JAX dynamics:

* **windows around the encounters**: for each training environment, ``window`` steps starting
  ``lead`` steps before the MPC's closest approach to the obstacle, from the state the GPC itself
  reaches there (its own closed loop, re-run each round: truncated back-propagation through time,
  on-policy); environments whose MPC never comes within :data:`gpcjax.calibration.ENCOUNTER_DISTANCE`
  of the obstacle have no window;
* **the loss**: the mean over windows of the GPC's running cost summed over its window over the
  MPC's over the same steps (the ratio the evaluation reports, per encounter), plus ``reg`` times
  the mean squared change of the mean input, in units of ``tau_max``, at anchor states (the MPC's
  training states): the imitation is the prior the refinement departs from;
* **the steps**: gradient steps in the metric of that change, ``Δw = −δ G⁻¹∇L / ‖G⁻¹∇L‖_G`` with
  ``G`` the anchors' Gram matrix of the mean's change (each step moves the mean input by an rms of
  ``δ · tau_max`` over the anchors, whatever the weights' scale and the kernel's conditioning),
  ``δ`` grown ×1.5 after a step that lowers the objective and halved (the step retried) after one
  that does not.

:func:`window_loss` is the objective (its gradient tested against central finite differences);
:func:`refine` runs the rounds and returns every round's weights, for a choice on validation
environments made by the caller (:func:`gpcjax.experiments.training.refine_choice`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from gpcjax import controller, gpc, scenarios, sim
from gpcjax.calibration import ENCOUNTER_DISTANCE
from gpcjax.objective import Cost
from gpcjax.robot import Robot

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class RefineParams:
    """``window``: steps per window; ``lead``: steps before the MPC's closest approach it starts;
    ``rounds``: rounds (each re-runs the GPC's closed loop for the windows' start states);
    ``steps``: gradient steps per round; ``step``: the first step's rms change of the mean input at
    the anchors, in units of ``tau_max``; ``reg``: weight of the mean's squared change at the anchor
    states (units of ``tau_max``²); ``anchors``: how many of the MPC's training states anchor it."""

    window: int = 40
    lead: int = 20
    rounds: int = 3
    steps: int = 20
    step: float = 0.02
    reg: float = 1.0
    anchors: int = 4000

    def __post_init__(self):
        for k in ("window", "rounds", "steps", "anchors"):
            if int(getattr(self, k)) < 1:
                raise ValueError(f"refine.{k}: must be >= 1, got {getattr(self, k)!r}")
        if int(self.lead) < 0:
            raise ValueError(f"refine.lead: must be >= 0, got {self.lead!r}")
        if not self.step > 0:
            raise ValueError(f"refine.step: must be > 0, got {self.step!r}")
        if not self.reg >= 0:
            raise ValueError(f"refine.reg: must be >= 0, got {self.reg!r}")


class Windows(NamedTuple):
    """The encounter windows: ``envs`` (K rows, time-shifted to each window's start, ``x0`` the
    GPC's state there), ``mpc_cost`` (K,) the MPC's running cost summed over the same steps."""

    envs: scenarios.Envs
    mpc_cost: Array


def window_starts(mpc_xy: np.ndarray, obstacle: np.ndarray, lead: int, window: int) -> tuple[np.ndarray, np.ndarray]:
    """``(rows, starts)``: the environments with an encounter (the MPC's robot within
    :data:`ENCOUNTER_DISTANCE` of the obstacle) and each window's first step, ``lead`` steps before
    the MPC's closest approach, kept inside the run. ``mpc_xy`` (E, T, 2) positions, ``obstacle`` (E, T, ≥2)."""
    d = np.linalg.norm(np.asarray(mpc_xy) - np.asarray(obstacle)[..., :2], axis=-1)  # (E, T)
    T = d.shape[1]
    if window > T:
        raise ValueError(f"refine.window: {window} steps is longer than the run's {T}")
    rows = np.nonzero(d.min(axis=1) < ENCOUNTER_DISTANCE)[0]
    starts = np.clip(d[rows].argmin(axis=1) - lead, 0, T - window)
    return rows, starts


def make_windows(
    envs: scenarios.Envs, x_start: Array, starts: np.ndarray, mpc_cost: np.ndarray, window: int, dt: float, robot: Robot
) -> Windows:
    """:class:`Windows` of ``envs`` (K rows, one per window) starting at ``starts`` (K,) from the
    states ``x_start`` (K, nx); ``mpc_cost`` (K, T): the MPC's running costs of those rows."""
    shifted = scenarios.time_shift(envs, jnp.asarray(starts), dt, robot)._replace(x0=jnp.asarray(x_start))
    idx = np.asarray(starts)[:, None] + np.arange(window)[None]
    return Windows(shifted, jnp.asarray(np.take_along_axis(np.asarray(mpc_cost), idx, axis=1).sum(axis=1)))


def mean_change(ctrl: controller.Controller, K_anchor: Array, dw: Array) -> Array:
    """The change of the mean input (n, o) at the anchors for a weight change ``dw`` (o, m):
    ``K_anchor`` (n, o, m) their kernel vectors (:func:`gpcjax.controller.kernel_vector`)."""
    return jnp.einsum("nom,om->no", K_anchor, dw) * ctrl.y_std


def window_loss(
    w: Array,
    ctrl: controller.Controller,
    win: Windows,
    K_anchor: Array,
    robot: Robot,
    cost: Cost,
    spm: sim.SimParams,
    reg: float,
) -> Array:
    """The refinement objective at mean weights ``w`` (o, m): the windows' mean GPC/MPC cost ratio
    plus ``reg`` × the mean squared change of the mean input at the anchors over ``tau_max²``.
    ``spm.n_steps``: the window length."""
    c = dataclasses.replace(ctrl, w=w)
    rec = sim.rollout(gpc.gpc_policy(False), c, win.envs, robot, cost, spm)
    ratio = rec.cost[:, : spm.n_steps].sum(axis=1) / win.mpc_cost
    dmu = mean_change(ctrl, K_anchor, w - ctrl.w) / ctrl.tau_max
    return jnp.mean(ratio) + reg * jnp.mean(dmu**2)


def with_weights(model, w):
    """The GP ``model`` (:class:`gpcjax.gp.fit.GPModel`) with the mean weights ``w`` (o, m) of a
    refined controller: every controller, checkpoint and closed loop built from it uses them (the
    variance, the hyperparameters and the support points are the model's)."""
    w = jnp.asarray(w)
    if w.shape != model.predictor.w.shape:
        raise ValueError(f"refine: weights of shape {w.shape} for a model with {model.predictor.w.shape}")
    return model._replace(predictor=model.predictor._replace(w=w))


def anchor_kernels(ctrl: controller.Controller, F: Array) -> Array:
    """Kernel vectors (n, o, m) of the controller at the anchor features ``F`` (n, d)."""
    return jax.jit(jax.vmap(lambda f: controller.kernel_vector(ctrl, f)))(jnp.asarray(F))


def refine(
    ctrl: controller.Controller,
    envs: scenarios.Envs,
    mpc_xy: np.ndarray,
    mpc_cost: np.ndarray,
    F_anchor: np.ndarray,
    robot: Robot,
    cost: Cost,
    spm: sim.SimParams,
    params: RefineParams = RefineParams(),
    log: Callable[[str], Any] = print,
) -> list[Array]:
    """The rounds of closed-loop refinement of ``ctrl``'s mean weights on the environments ``envs``
    (E rows; ``mpc_xy`` (E, T, 2) the MPC's positions, ``mpc_cost`` (E, T) its running costs there;
    ``spm``: the full run's simulator settings): ``[w₀, w₁, …, w_R]``, the weights before the first
    round and after each. ``F_anchor`` (n, d): the anchor features of the regulariser."""
    p = params
    rows, starts = window_starts(mpc_xy, np.asarray(envs.obstacle)[:, : mpc_xy.shape[1]], p.lead, p.window)
    if rows.size == 0:
        raise ValueError("refine: no training environment has an encounter to refine on")
    env_w = scenarios.take(envs, rows)
    K_a = anchor_kernels(ctrl, F_anchor)
    spw = spm._replace(n_steps=p.window)
    # G (o, m, m): ‖Δw‖²_G = mean over anchors of (Δμ / tau_max)², with a ridge (1e-3 of its mean eigenvalue) so
    # that directions no anchor sees are not the cheapest: a step there moves the mean where no anchor looks
    Ka = np.asarray(K_a) * (np.asarray(ctrl.y_std) / ctrl.tau_max)[None, :, None]
    G = np.einsum("nom,onk->omk", Ka, np.swapaxes(Ka, 0, 1)) / Ka.shape[0]
    G += 1e-3 * np.trace(G, axis1=1, axis2=2)[:, None, None] / G.shape[1] * np.eye(G.shape[1])
    L = np.linalg.cholesky(G)
    loss_fn = lambda w, win: window_loss(w, ctrl, win, K_a, robot, cost, spw, p.reg)  # noqa: E731
    loss_grad, loss_only = jax.jit(jax.value_and_grad(loss_fn)), jax.jit(loss_fn)
    w = np.asarray(ctrl.w)
    out = [ctrl.w]
    delta = p.step
    for r in range(1, p.rounds + 1):
        rec = sim.rollout(gpc.gpc_policy(False), dataclasses.replace(ctrl, w=jnp.asarray(w)), env_w, robot, cost, spm)
        x_start = np.asarray(rec.x)[np.arange(rows.size), starts]  # the GPC's own states: on-policy windows
        win = make_windows(env_w, x_start, starts, np.asarray(mpc_cost)[rows], p.window, spm.dt, robot)
        loss, g = (np.asarray(a) for a in loss_grad(jnp.asarray(w), win))
        first = float(loss)
        for _ in range(p.steps):
            d = np.stack([scipy.linalg.cho_solve((L[o], True), g[o]) for o in range(g.shape[0])])  # G⁻¹ ∇L
            norm = np.sqrt(np.sum(d * g))  # ‖G⁻¹∇L‖_G
            if not norm > 0:
                break
            for _try in range(6):
                w_new = w - delta * d / norm
                loss_new = float(loss_only(jnp.asarray(w_new), win))
                if loss_new < loss:
                    break
                delta *= 0.5
            else:
                break  # no descent at any step length tried: this round is done
            w, delta = w_new, 1.5 * delta
            loss, g = (np.asarray(a) for a in loss_grad(jnp.asarray(w), win))
        log(f"refine round {r}/{p.rounds}: {rows.size} windows, objective {first:.4f} -> {float(loss):.4f}")
        out.append(jnp.asarray(w))
    return out
