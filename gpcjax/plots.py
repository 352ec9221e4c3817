"""Matplotlib figures. Every function takes plain arrays, writes one PNG atomically, returns its path."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    os.replace(tmp, path)
    return path


def trajectories(refs: Sequence[np.ndarray], names: Sequence[str], path: Path) -> Path:
    """All reference trajectories (like the paper's Fig. 4), one panel each, start marked."""
    n = len(refs)
    cols = min(5, n)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.0 * cols, 3.0 * rows), squeeze=False)
    for ax, ref, name in zip(axes.flat, refs, names):
        ax.plot(ref[:, 0], ref[:, 1], lw=1.5)
        ax.plot(ref[0, 0], ref[0, 1], "go", ms=5)
        k = len(ref) // 8
        ax.annotate("", xy=ref[k + 1, :2], xytext=ref[k, :2], arrowprops=dict(arrowstyle="->", color="C0"))
        ax.set_title(name, fontsize=9)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle("Reference trajectories (start: green dot)")
    return _save(fig, path)


def environment(
    ref: np.ndarray,
    obstacle: np.ndarray,
    runs: Mapping[str, np.ndarray],
    title: str,
    path: Path,
    collision_radius: float | None = None,
) -> Path:
    """One environment: reference, obstacle path, and the robot paths of ``runs`` (label → (T+1, ≥2)).

    The robot's and the obstacle's positions at the moment of closest approach of the first
    run are drawn, with the collision radius around the obstacle.
    """
    fig, ax = plt.subplots(figsize=(6, 5))
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1, label="reference")
    ax.plot(obstacle[:, 0], obstacle[:, 1], color="C3", lw=1, alpha=0.7, label="obstacle path")
    for i, (label, x) in enumerate(runs.items()):
        ax.plot(x[:, 0], x[:, 1], color=f"C{i}", lw=1.5, label=label)
    if runs:
        x = next(iter(runs.values()))
        n = min(len(x), len(obstacle))
        k = int(np.argmin(np.linalg.norm(x[:n, :2] - obstacle[:n, :2], axis=1)))
        ax.plot(*x[k, :2], "o", color="C0", ms=6)
        ax.plot(*obstacle[k, :2], "s", color="C3", ms=6)
        if collision_radius:
            ax.add_patch(plt.Circle(obstacle[k, :2], collision_radius, color="C3", alpha=0.2))
        ax.set_title(f"{title}\nclosest approach at t-step {k}: {np.linalg.norm(x[k, :2] - obstacle[k, :2]):.2f} m")
    else:
        ax.set_title(title)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return _save(fig, path)


def env_grid(
    refs: np.ndarray,
    obstacles: np.ndarray,
    xs: np.ndarray,
    names: Sequence[str],
    path: Path,
    collided: np.ndarray | None = None,
) -> Path:
    """Small multiples of many environments: reference, obstacle path and robot path each."""
    n = len(refs)
    cols = int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(1.9 * cols, 1.9 * rows), squeeze=False)
    for i, ax in enumerate(axes.flat):
        ax.set_xticks([])
        ax.set_yticks([])
        if i >= n:
            ax.axis("off")
            continue
        ax.plot(refs[i][:, 0], refs[i][:, 1], "k--", lw=0.6)
        ax.plot(obstacles[i][:, 0], obstacles[i][:, 1], color="C3", lw=0.6, alpha=0.7)
        ax.plot(xs[i][:, 0], xs[i][:, 1], color="C0", lw=0.9)
        bad = collided is not None and bool(collided[i])
        ax.set_title(names[i], fontsize=5, color="red" if bad else "black")
        ax.set_aspect("equal")
    return _save(fig, path)


def time_series(
    t: np.ndarray,
    panels: Sequence[tuple[str, Mapping[str, np.ndarray]]],
    path: Path,
    title: str = "",
    bands: Mapping[tuple[int, str], np.ndarray] | None = None,
    vlines: Sequence[tuple[float, str]] = (),
    xlabel: str = "time (s)",
) -> Path:
    """Stacked panels sharing the time axis; ``panels`` = [(ylabel, {label: (T,)})].

    ``bands[(panel, label)]`` = (T,) half-width drawn as a shaded band around that curve;
    ``vlines`` = [(x, label)] marks, e.g. where the training data end.
    """
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.2 * len(panels)), sharex=True, squeeze=False)
    for k, (ax, (ylabel, curves)) in enumerate(zip(axes[:, 0], panels)):
        for i, (label, y) in enumerate(curves.items()):
            ax.plot(t[: len(y)], y, color=f"C{i}", lw=1.2, label=label)
            if bands and (k, label) in bands:
                w = bands[(k, label)]
                ax.fill_between(t[: len(y)], y - w, y + w, color=f"C{i}", alpha=0.2)
        for xv, lab in vlines:
            ax.axvline(xv, color="0.3", ls=":", lw=1, label=lab if k == 0 else None)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel(xlabel)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def histogram(samples: Mapping[str, np.ndarray], xlabel: str, path: Path, title: str = "") -> Path:
    """Overlaid histograms on a log-spaced axis (e.g. per-step compute times)."""
    fig, ax = plt.subplots(figsize=(7, 4))
    allv = np.concatenate([np.asarray(v).ravel() for v in samples.values()])
    allv = allv[allv > 0]
    bins = np.logspace(np.log10(allv.min()) - 0.05, np.log10(allv.max()) + 0.05, 50)
    for label, v in samples.items():
        ax.hist(np.asarray(v).ravel(), bins=bins, alpha=0.6, label=label)
    ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("count")
    ax.legend()
    if title:
        ax.set_title(title)
    return _save(fig, path)


def heldout_summary(rec: Mapping[str, np.ndarray], path: Path) -> Path:
    """The README's figure from a run's ``heldout.npz`` (:func:`gpcjax.experiments.pipeline.heldout_record`):
    left, the held-out encounter the MPC passes closest (reference, MPC, GPC alone, supervisor, and the
    obstacle at every 20th step, darker later); right, every held-out environment's total-cost ratio
    against the MPC, GPC alone and supervisor, per split."""
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.6), gridspec_kw={"width_ratios": [1.1, 1]})
    ref, ob, radius = rec["ref"], rec["obstacle"], float(rec["collision_radius"])
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1, label="reference")
    for i, (label, key, style) in enumerate(
        (
            ("MPC", "x_mpc", dict(lw=3.0, alpha=0.6)),
            ("GPC alone", "x_gpc", dict(lw=1.5)),
            ("supervisor", "x_sup", dict(lw=1.5, ls="--")),
        )
    ):
        ax.plot(rec[key][:, 0], rec[key][:, 1], color=f"C{i}", label=label, **style)
    x = rec["x_gpc"]
    n = min(len(x), len(ob))
    k = int(np.argmin(np.linalg.norm(x[:n, :2] - ob[:n, :2], axis=1)))  # the GPC alone's closest approach
    ax.add_patch(plt.Circle(ob[k, :2], radius, fill=False, color="C3", lw=1.2))
    ax.plot(*x[k, :2], "o", color="C1", ms=5)
    ax.plot(
        [],
        [],
        "o",
        mfc="none",
        color="C3",
        label=f"obstacle at the GPC's closest: {np.linalg.norm(x[k, :2] - ob[k, :2]):.2f} m",
    )
    steps = np.arange(0, len(ob), 20)
    for j, k in enumerate(steps):
        shade = 0.15 + 0.75 * j / max(len(steps) - 1, 1)
        ax.add_patch(plt.Circle(ob[k, :2], radius, color="C3", alpha=0.25 * shade, lw=0))
        ax.plot(*ob[k, :2], ".", color="C3", alpha=shade, ms=4)
    ax.plot([], [], "o", color="C3", alpha=0.5, label=f"obstacle every 20 steps ({radius:g} m)")
    ax.set_title(f"held-out encounter: {rec['name']}", fontsize=10)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    splits = [str(s) for s in rec["splits"]]
    data, labels = [], []
    for s in splits:
        for who in ("gpc", "sup"):
            data.append(rec[f"ratio_{who}_{s}"])
            labels.append(f"{'GPC alone' if who == 'gpc' else 'supervisor'}\n{s}")
    bx.boxplot(data, whis=(0, 100), widths=0.5)
    for i, d in enumerate(data):
        jitter = np.random.default_rng(i).uniform(-0.12, 0.12, len(d))
        bx.plot(np.full(len(d), i + 1.0) + jitter, d, ".", color=f"C{1 + i % 2}", alpha=0.7, ms=5)
    bx.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
    bx.axhline(1.0, color="k", lw=0.8, ls=":")
    bx.set_ylabel("total cost / MPC's, per held-out environment")
    bx.set_title("cost ratios (1 = as good as the MPC)", fontsize=10)
    bx.grid(alpha=0.3, axis="y")
    return _save(fig, path)
