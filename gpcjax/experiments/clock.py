"""Wall seconds per stage of a run: ``with stage("dataset"): ...`` anywhere below :func:`clocked`.

The stages a run passed through, in order, with their seconds (re-entered stages add up). Stages
nest: ``first_fit`` entered inside ``env`` is recorded as ``env/first_fit`` (and counted in
``env`` too). The default run writes them to ``metrics.json`` as ``stages`` and logs a one-line
summary of the top-level ones. Outside a :func:`clocked` block :func:`stage` measures nothing.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar

_CURRENT: ContextVar[dict[str, float] | None] = ContextVar("gpcjax_stages", default=None)
_PATH: ContextVar[tuple[str, ...]] = ContextVar("gpcjax_stage_path", default=())


@contextmanager
def clocked() -> Iterator[dict[str, float]]:
    """Collect the seconds of every :func:`stage` entered inside; yields the dict it fills."""
    seconds: dict[str, float] = {}
    token = _CURRENT.set(seconds)
    try:
        yield seconds
    finally:
        _CURRENT.reset(token)


@contextmanager
def stage(name: str) -> Iterator[None]:
    """Add the wall seconds of the block to stage ``name`` of the enclosing :func:`clocked`."""
    seconds = _CURRENT.get()
    path = (*_PATH.get(), name)
    key = "/".join(path)
    if seconds is not None:
        seconds.setdefault(key, 0.0)  # the order entered, not the order finished
    token = _PATH.set(path)
    t0 = time.perf_counter()
    try:
        yield
    finally:
        _PATH.reset(token)
        if seconds is not None:
            seconds[key] += time.perf_counter() - t0


def summary(seconds: dict[str, float]) -> str:
    """``name 12.3 s, name 4.5 s, ...``: the top-level stages in the order run."""
    return ", ".join(f"{k} {v:.1f} s" for k, v in seconds.items() if "/" not in k)
