"""The traced straight-line features against numpy's and JAX's evaluation of the same code, and the
tracer's own rules (dead code dropped, shared subexpressions once, clear errors)."""

import itertools

import jax.numpy as jnp
import numpy as np
import pytest

from gpcjax import featuremath, features, straightline
from gpcjax.runtime import feature_function

rng = np.random.default_rng(3)


def scenes(n, rows):
    """Random observations, the obstacle sometimes on the robot (weights near 1), sometimes far."""
    for i in range(n):
        x = rng.normal(size=10)
        ref = rng.normal(size=(rows, 8))
        ob = rng.normal(size=4) * (0.3 if i % 2 else 3.0)
        ob[:2] += x[:2]
        yield x, ref, ob


@pytest.mark.parametrize(
    "frame, scale, encounter, cpa, barrier",
    [
        (f, s, e, c, b)
        for f, s in itertools.product(("body", "world"), (None, 1.0, 0.7))
        for e, c, b in (
            (False, False, False),
            (True, False, False),
            (True, True, False),
            (True, True, True),
            (False, False, True),
        )
    ],
)
def test_traced_features_equal_numpy_and_jax_for_every_option(frame, scale, encounter, cpa, barrier):
    spec = features.FeatureSpec(
        preview=(0, 3, 7), frame=frame, obstacle_scale=scale, encounter=encounter, dt=0.1, cpa=cpa, barrier=barrier
    )
    d = spec._asdict()
    traced = feature_function(d)
    for x, ref, ob in scenes(12, spec.max_preview + 3):  # longer reference than traced: leading rows taken
        want_np = featuremath.features(np, *spec[:-1], x, ref, ob)
        want_jax = np.asarray(features.features(spec, jnp.asarray(x), jnp.asarray(ref), jnp.asarray(ob)))
        got = traced(x, ref, ob)
        assert got.shape == (spec.dim,) and got.dtype == np.float64
        # the same IEEE operations; math's and numpy's cos/sin/exp may differ in the last unit
        np.testing.assert_allclose(got, want_np, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(got, want_jax, rtol=1e-12, atol=1e-14)


def test_dead_code_is_dropped_and_shared_subexpressions_are_computed_once():
    def fn(xp, a):
        unused = xp.exp(a[0]) * 3.0  # noqa: F841 - no output needs it
        s = a[0] * a[1]
        t = a[0] * a[1]  # the same expression: the same line
        return xp.stack([s + t, xp.clip(a[2], -1.0, 1.0), a[0] * 1.0, 2.5])

    comp = straightline.compile_function(fn, [(3,)])
    assert "exp" not in comp.source
    assert comp.source.count("a0_0 * a0_1") == 1
    assert "* 1.0" not in comp.source  # x * 1 is x exactly
    for v in ([0.3, -2.0, 5.0], [1.5, 4.0, -7.0], [0.0, 1.0, 0.2]):
        a, b, c = v
        np.testing.assert_array_equal(comp(np.array(v)), [a * b + a * b, min(max(c, -1.0), 1.0), a, 2.5])
    assert np.isnan(comp(np.array([0.0, 0.0, np.nan]))[1])  # clip passes NaN through, as numpy's


def test_unsupported_code_and_bad_shapes_fail_clearly():
    with pytest.raises(AttributeError, match="xp.tanh is not supported"):
        straightline.compile_function(lambda xp, a: xp.tanh(a), [(2,)])
    with pytest.raises(TypeError, match="no truth value"):
        straightline.compile_function(lambda xp, a: a[0] if a[1] else a[0] * 2.0, [(2,)])
    comp = straightline.compile_function(lambda xp, a, b: a * b[0], [(2,), (3, 2)])
    b = np.array([[3.0, -1.0], [5.0, 5.0], [7.0, 7.0], [9.0, 9.0]])  # more rows than traced: the first three
    np.testing.assert_array_equal(comp(np.array([1.0, 2.0]), b), [3.0, -2.0])
    with pytest.raises(ValueError, match=r"shape \(2, 2\), traced with \(3, 2\)"):
        comp(np.array([1.0, 2.0]), np.ones((2, 2)))
