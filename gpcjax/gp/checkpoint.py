"""orbax checkpoints of a fitted :class:`~gpcjax.gp.fit.GPModel`.

A checkpoint folder holds the array pytree (scaler, predictor: support points, weights,
hyperparameters) written by orbax, and ``gp_config.json`` with the :class:`FitConfig`, the
input/output dimensions, the support size and any caller metadata (e.g. the feature spec) —
everything needed to rebuild the model. Saving goes to a temporary folder that is renamed into
place, so a crash never leaves a half-written checkpoint under the final name.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from gpcjax.gp import model as M
from gpcjax.gp.fit import FitConfig, GPModel, Scaler

logging.getLogger("absl").setLevel(logging.WARNING)  # orbax's per-save INFO lines drown the progress output

CONFIG_NAME = "gp_config.json"
FORMAT = "gpcjax-gp-v1"


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, or does not match what was asked for."""


def _arrays(model: GPModel) -> dict[str, Any]:
    p = model.predictor
    out = {
        "scaler": {k: np.asarray(v) for k, v in model.scaler._asdict().items()},
        "support": np.asarray(p.support),
        "w": np.asarray(p.w),
        "W": np.asarray(p.W),
        "raw": {k: np.asarray(v) for k, v in p.raw._asdict().items()},
    }
    return out


def save(model: GPModel, path: Path, metadata: dict | None = None) -> Path:
    """Write ``model`` to the folder ``path`` (replaced if it exists). Returns ``path``."""
    path = Path(path).resolve()
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    ckptr = ocp.PyTreeCheckpointer()
    ckptr.save(tmp / "arrays", _arrays(model))
    cfg = {
        "format": FORMAT,
        "fit_config": model.config.__dict__,
        "input_dim": model.input_dim,
        "n_outputs": model.n_outputs,
        "support_size": int(model.predictor.support.shape[1]),
        "metadata": metadata or {},
    }
    (tmp / CONFIG_NAME).write_text(json.dumps(cfg, indent=2, sort_keys=True, default=str))
    if path.exists():
        shutil.rmtree(path)
    try:
        os.replace(tmp, path)
    except OSError:  # another writer (a job on another node, no working lock) put one there first
        if not (path / CONFIG_NAME).exists():
            raise
        shutil.rmtree(tmp, ignore_errors=True)
    return path


def read_config(path: Path) -> dict:
    path = Path(path)
    f = path / CONFIG_NAME
    if not f.exists():
        raise CheckpointError(f"no GP checkpoint at {path} ({CONFIG_NAME} missing)")
    try:
        cfg = json.loads(f.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"corrupt {f}: {e}") from e
    if cfg.get("format") != FORMAT:
        raise CheckpointError(f"{f}: format {cfg.get('format')!r}, expected {FORMAT!r}")
    return cfg


def restore(path: Path, expect_input_dim: int | None = None, expect: dict | None = None) -> tuple[GPModel, dict]:
    """Rebuild the model saved at ``path``; returns ``(model, config dict)``.

    ``expect_input_dim`` and ``expect`` (metadata keys → values) are checked against the saved
    config; a mismatch, a missing folder or unreadable arrays raise :class:`CheckpointError`.
    """
    path = Path(path).resolve()
    cfg = read_config(path)
    if expect_input_dim is not None and cfg["input_dim"] != expect_input_dim:
        raise CheckpointError(f"{path}: saved for input dimension {cfg['input_dim']}, asked for {expect_input_dim}")
    for k, v in (expect or {}).items():
        saved = cfg["metadata"].get(k)
        if saved != v:
            raise CheckpointError(f"{path}: metadata {k!r} is {saved!r}, expected {v!r}")
    try:
        a = ocp.PyTreeCheckpointer().restore(path / "arrays")
    except Exception as e:  # orbax raises several types for missing / damaged files
        raise CheckpointError(f"{path}: cannot read the arrays ({type(e).__name__}: {e})") from e
    try:
        raw = M.RawParams(**{k: jnp.asarray(a["raw"][k]) for k in M.RawParams._fields})
        pred = M.Predictor(support=jnp.asarray(a["support"]), w=jnp.asarray(a["w"]), W=jnp.asarray(a["W"]), raw=raw)
        scaler = Scaler(**{k: jnp.asarray(a["scaler"][k]) for k in Scaler._fields})
        fit_cfg = FitConfig(**cfg["fit_config"])
    except (KeyError, TypeError) as e:
        raise CheckpointError(f"{path}: arrays incomplete ({e})") from e
    if pred.support.shape[-1] != cfg["input_dim"] or scaler.y_mean.shape[0] != cfg["n_outputs"]:
        raise CheckpointError(f"{path}: arrays do not match {CONFIG_NAME} (input_dim / n_outputs)")
    model = GPModel(config=fit_cfg, scaler=scaler, predictor=pred)
    jax.block_until_ready(model.predictor)
    return model, cfg
