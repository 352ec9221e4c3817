"""Run one batched computation on every CPU device: split the environment axis, run the *same*
single-device program on each part, join the parts.

Why not ``jax.sharding`` / ``shard_map`` over the whole batch: both compile one SPMD program for
all devices, and XLA compiles that program differently from the single-device one, so its
rounding differs (1e-12 after one MPC solve, 1.6e-7 after 20 closed-loop steps at horizon 30:
the closed loop amplifies it). A single-device program gives the same bits for any batch size,
so the split run equals the one-device run exactly. The parts run concurrently, one thread per
device (:func:`start_each`: with ``gpcjax.setup``'s inline dispatch a computation runs in the thread
that calls it); there is no communication between them, so no device ever waits on another inside a
solver loop.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["pad_rows", "split", "join", "run_split", "start_each", "call_each"]


def pad_rows(tree: Any, multiple: int) -> Any:
    """Repeat the last row of every leaf (leading axis E) until E is a multiple of ``multiple``.
    The copies' results are dropped by :func:`join`."""
    E = jax.tree.leaves(tree)[0].shape[0]
    pad = -E % multiple
    if not pad:
        return tree
    return jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]), tree)


def split(tree: Any, devices: Sequence[jax.Device] | None = None) -> list[Any]:
    """``tree`` (leading axis E) padded and cut into one contiguous part per device, each part
    placed on its device. Part sizes differ by at most one padded row."""
    devices = list(devices or jax.devices())
    n = len(devices)
    padded = pad_rows(tree, n)
    size = jax.tree.leaves(padded)[0].shape[0] // n
    return [
        jax.device_put(jax.tree.map(lambda a, i=i: a[i * size : (i + 1) * size], padded), d)
        for i, d in enumerate(devices)
    ]


def join(parts: Sequence[Any], n_rows: int) -> Any:
    """The parts' leaves concatenated along axis 0 (as numpy arrays), cut to ``n_rows`` rows."""
    return jax.tree.map(lambda *a: np.concatenate([np.asarray(x) for x in a])[:n_rows], *parts)


def run_split(fn: Callable[..., Any], shared: tuple, batched: tuple, n_rows: int, multiple: int = 1) -> Any:
    """``fn(*shared, *batched)`` with every ``batched`` argument's leading axis split over the
    devices (:func:`split`), each part padded to a multiple of ``multiple`` rows; ``fn`` is a
    jitted function, compiled once per device. Returns the joined result (numpy leaves,
    ``n_rows`` rows)."""
    devices = jax.devices()
    batched = tuple(pad_rows(b, multiple * len(devices)) for b in batched)
    if len(devices) == 1:
        return join([fn(*shared, *batched)], n_rows)
    parts = list(zip(*[split(b, devices) for b in batched]))
    calls = [lambda d=d, p=p: fn(*jax.device_put(shared, d), *p) for d, p in zip(devices, parts)]
    return join(call_each(calls), n_rows)


class Calls(NamedTuple):
    """Calls running in daemon threads (:func:`start_each`): ``threads``, and per call its result
    (``results``, computed: ``block_until_ready``) or the exception it raised (``errors``)."""

    threads: list[threading.Thread]
    results: list[Any]
    errors: list[BaseException | None]

    def alive(self) -> bool:
        return any(t.is_alive() for t in self.threads)

    def outcome(self) -> list[Any]:
        """The results, once every call has finished; the first exception re-raised."""
        for e in self.errors:
            if e is not None:
                raise e
        return list(self.results)


def start_each(calls: Sequence[Callable[[], Any]]) -> Calls:
    """Start every call in a thread of its own and return at once.

    With inline dispatch (``gpcjax.setup``: single-device computations run in the calling thread) a
    loop over the devices runs their parts one after another; one thread per part runs them at the
    same time, one per core, and their first calls' compiles overlap too (XLA compiles without the
    GIL). Daemon threads: a computation stuck inside XLA cannot keep the process from exiting."""
    n = len(calls)
    out = Calls([], [None] * n, [None] * n)

    def run(i: int, call: Callable[[], Any]) -> None:
        try:
            out.results[i] = jax.block_until_ready(call())
        except BaseException as e:  # noqa: BLE001  (re-raised by Calls.outcome in the caller's thread)
            out.errors[i] = e

    for i, c in enumerate(calls):
        out.threads.append(threading.Thread(target=run, args=(i, c), daemon=True, name=f"gpcjax-call-{i}"))
        out.threads[-1].start()
    return out


def call_each(calls: Sequence[Callable[[], Any]]) -> list[Any]:
    """``[c() for c in calls]``, computed, the calls run concurrently (:func:`start_each`)."""
    if len(calls) == 1:
        return [jax.block_until_ready(calls[0]())]
    running = start_each(calls)
    for t in running.threads:
        t.join()
    return running.outcome()
