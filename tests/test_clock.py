"""The stage clock: nested stages named by their path, re-entered ones added, nothing recorded outside."""

import time

from gpcjax.experiments.clock import clocked, stage, summary


def test_stages_nest_add_up_and_keep_their_order():
    with stage("ignored"):  # no clocked() around it: measures nothing, fails nothing
        pass
    with clocked() as s:
        with stage("a"):
            with stage("fit"):
                time.sleep(0.02)
            with stage("fit"):
                time.sleep(0.02)
        with stage("b"):
            time.sleep(0.01)
    assert list(s) == ["a", "a/fit", "b"]
    assert s["a/fit"] >= 0.04 and s["a"] >= s["a/fit"] and 0.01 <= s["b"] < s["a"]
    assert summary(s) == f"a {s['a']:.1f} s, b {s['b']:.1f} s"
    with clocked() as s2:
        pass
    assert s2 == {} and "ignored" not in s
