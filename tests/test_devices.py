"""``gpcjax.devices``: the per-device parts run at the same time, results in order, errors re-raised."""

import time

import pytest

from gpcjax import devices


def test_call_each_runs_the_calls_at_the_same_time_and_keeps_their_order():
    def slow(v):
        def call():
            time.sleep(0.5)
            return v

        return call

    t0 = time.perf_counter()
    out = devices.call_each([slow(1), slow(2), slow(3)])
    assert out == [1, 2, 3]
    assert time.perf_counter() - t0 < 1.2  # one after another: 1.5 s


def test_call_each_raises_the_first_error_after_every_call_finished():
    done = []

    def ok():
        time.sleep(0.2)
        done.append(True)
        return 0

    def bad():
        raise ValueError("part 1 failed")

    with pytest.raises(ValueError, match="part 1 failed"):
        devices.call_each([ok, bad])
    assert done == [True]
    assert devices.call_each([lambda: 7]) == [7]
