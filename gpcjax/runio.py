"""Run-directory I/O: atomic writes (temporary name, then rename) and ``metrics.json``."""

from __future__ import annotations

import contextlib
import fcntl
import io
import json
import os
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np


def atomic_write_bytes(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` via a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _plain(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if hasattr(v, "shape") and np.ndim(v) == 0:
        v = np.asarray(v).item()
    if hasattr(v, "shape"):
        return _plain(np.asarray(v).tolist())
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def write_json(path: Path, obj: Mapping[str, Any]) -> Path:
    return atomic_write_bytes(path, (json.dumps(_plain(obj), indent=2, sort_keys=True) + "\n").encode())


def write_npz(path: Path, arrays: Mapping[str, Any]) -> Path:
    """``np.savez`` of ``arrays`` written atomically (:func:`atomic_write_bytes`)."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def write_text(path: Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def update_metrics(run_dir: Path, section: str, values: Mapping[str, Any]) -> dict:
    """Merge ``values`` into ``metrics.json[section]`` and rewrite the file atomically.

    Only computed values are passed in: a key a run does not compute never appears.
    """
    path = Path(run_dir) / "metrics.json"
    metrics = json.loads(path.read_text()) if path.exists() else {}
    metrics.setdefault(section, {}).update(_plain(dict(values)))
    write_json(path, metrics)
    return metrics


@contextlib.contextmanager
def file_lock(path: Path) -> Iterator[None]:
    """An exclusive ``flock`` on ``path`` (created if needed) for the ``with`` block.

    Parallel sweep jobs that need the same cached artefact (a data set, a GP fit) serialise on
    it: the first builds it, the others wait and then reuse it instead of building it again.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
