"""The deployable controller against the GP it is built from (gpcjax.gp.fit.predict, itself tested
against scikit-learn), its variance paths, its checkpoint and the numpy-only runtime."""

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gpcjax import barrier, controller, features, runtime
from gpcjax import robot as robots
from gpcjax.gp import checkpoint
from gpcjax.gp import fit as gpfit

FEAT = features.FeatureSpec(preview=(0, 3), obstacle_scale=1.0, encounter=True, cpa=True, barrier=True)  # every block
TAU = 0.2


def observations(n, seed):
    """Random states, reference previews (4 rows) and obstacles near the robot."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 10))
    ref = x[:, None, [0, 1, 2, 5, 6, 7, 8, 9]] + 0.3 * rng.normal(size=(n, 4, 8))
    obstacle = np.concatenate([x[:, :2] + rng.normal(size=(n, 2)), rng.normal(size=(n, 2))], axis=1)
    return x, ref, obstacle


@pytest.fixture(scope="module", params=[("sgpr", "rbf"), ("exact", "rq")])
def fitted(request):
    kind, kernel = request.param
    x, ref, ob = observations(200, 0)
    X = np.asarray(features.batch(FEAT, jnp.asarray(x), jnp.asarray(ref), jnp.asarray(ob)))
    Y = np.stack([np.tanh(X[:, 0] - X[:, -4]), 0.3 * np.sin(X[:, 2] + X[:, -3])], axis=1) * TAU
    cfg = gpfit.FitConfig(kind=kind, kernel=kernel, n_inducing=48, steps=15, hyper_subset=None)
    model, _ = gpfit.fit(X, Y, cfg, progress=False)
    return model


def test_exact_path_equals_the_gp_prediction(fitted):
    c = controller.from_model(fitted, FEAT, TAU)
    x, ref, ob = observations(50, 1)
    F = features.batch(FEAT, jnp.asarray(x), jnp.asarray(ref), jnp.asarray(ob))
    mu, _, var = (np.asarray(a) for a in gpfit.predict(fitted, F))
    m, v = (np.asarray(a) for a in controller.predict_batch(c, F))
    np.testing.assert_allclose(m, mu, rtol=0, atol=1e-9)
    np.testing.assert_allclose(v, var, rtol=1e-9, atol=1e-12)
    decide = jax.jit(lambda c, x, r, o: controller.decide(c, x, r, o))
    for i in range(3):  # the decision: features, mean clipped to the bound; jit == eager
        tau, var_i = decide(c, x[i], ref[i], ob[i])
        tau_e, _ = controller.decide(c, jnp.asarray(x[i]), jnp.asarray(ref[i]), jnp.asarray(ob[i]))
        np.testing.assert_allclose(tau, np.clip(mu[i], -TAU, TAU), atol=1e-9)
        np.testing.assert_allclose(tau, tau_e, atol=1e-12)
        np.testing.assert_allclose(var_i, var[i], rtol=1e-9)
    tau_m, none = controller.decide(c, jnp.asarray(x[0]), jnp.asarray(ref[0]), jnp.asarray(ob[0]), False)
    assert none is None and np.allclose(tau_m, np.clip(mu[0], -TAU, TAU), atol=1e-9)


def test_output_gain_scales_the_decision_and_survives_a_checkpoint(fitted, tmp_path):
    """``with_output_gain``: the controller of the gained GP decides ``clip(g · μ)`` with the variance
    ``g² σ²`` of the original GP's prediction, and its checkpoint restores that controller."""
    g = 1.3
    model = gpfit.with_output_gain(fitted, g)
    x, ref, ob = observations(40, 2)
    F = features.batch(FEAT, jnp.asarray(x), jnp.asarray(ref), jnp.asarray(ob))
    mu, _, var = (np.asarray(a) for a in gpfit.predict(fitted, F))
    c = controller.from_model(model, FEAT, TAU)
    m, v = (np.asarray(a) for a in controller.predict_batch(c, F))
    np.testing.assert_allclose(m, g * mu, rtol=0, atol=1e-9)
    np.testing.assert_allclose(v, g**2 * var, rtol=1e-9, atol=1e-12)
    tau, _ = controller.decide(c, jnp.asarray(x[0]), jnp.asarray(ref[0]), jnp.asarray(ob[0]), False)
    np.testing.assert_allclose(tau, np.clip(g * mu[0], -TAU, TAU), atol=1e-9)
    controller.save(model, c, tmp_path / "ckpt")
    c2, _, _ = controller.restore(tmp_path / "ckpt")
    np.testing.assert_allclose(np.asarray(controller.predict_batch(c2, F)[0]), m, rtol=0, atol=1e-12)
    assert gpfit.with_output_gain(fitted, 1.0) is fitted
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="output gain: must be a finite number > 0"):
            gpfit.with_output_gain(fitted, bad)


def test_raw_unit_metric_holds_for_inputs_far_from_zero():
    """The controller evaluates the ARD distance in raw feature units (``zq + qd·f² − 2 Zq f``), whose
    rounding grows with ``|x_mean / x_std|²``: rows offset by 10³ times their spread (the default
    features' largest ratio is 13) still give the GP's own prediction, which standardises first; at
    10⁶ (torque error 3e-5 measured) the controller refuses the model and names the input."""
    rng = np.random.default_rng(3)
    X = rng.normal(size=(150, FEAT.dim))
    Y = np.stack([np.sin(X[:, 0]) + 0.5 * X[:, 1], np.cos(X[:, 2])], axis=1) * TAU
    X[:, 1] += 1e3
    model, _ = gpfit.fit(X, Y, gpfit.FitConfig(kind="exact", kernel="rbf", steps=10), progress=False)
    c = controller.from_model(model, FEAT, TAU)
    F = jnp.asarray(X[:40] + 0.1 * rng.normal(size=(40, FEAT.dim)))
    mu, _, var = (np.asarray(a) for a in gpfit.predict(model, F))
    m, v = (np.asarray(a) for a in controller.predict_batch(c, F))
    assert np.abs(np.asarray(c.x_mean)[1] / np.asarray(c.x_std)[1]) > 500
    np.testing.assert_allclose(m, mu, rtol=0, atol=1e-9)
    np.testing.assert_allclose(v, var, rtol=1e-8, atol=1e-12)
    X[:, 1] += 1e6
    far, _ = gpfit.fit(X, Y, gpfit.FitConfig(kind="exact", kernel="rbf", steps=2), progress=False)
    with pytest.raises(ValueError, match="GP input 1 has mean"):
        controller.from_model(far, FEAT, TAU)


@pytest.mark.parametrize("variance", ["exact", "lowrank"])
def test_compiled_decision_equals_decide(fitted, variance):
    c = controller.from_model(fitted, FEAT, TAU, variance, rank=8)
    x, ref, ob = observations(5, 2)
    long_ref = np.concatenate([ref, ref[:, -1:].repeat(3, axis=1)], axis=1)  # the MPC's longer preview
    with_var = controller.compile_decide(c, True)
    mean_only = controller.compile_decide(c, False, ref_rows=long_ref.shape[1])
    packed = controller.compile_decide(c, True, ref_rows=long_ref.shape[1], packed=True)
    bp, robot = barrier.BarrierParams(radius=1.0, gamma=2.0), robots.ddmr()  # wide: it acts on these observations
    safe = controller.compile_decide(c, False, packed=True, safety=barrier.torque_filter(bp, robot, TAU))
    changed = 0
    for i in range(5):
        tau, var = controller.decide(c, jnp.asarray(x[i]), jnp.asarray(ref[i]), jnp.asarray(ob[i]))
        t1, v1 = with_var(jnp.asarray(x[i]), jnp.asarray(ref[i]), jnp.asarray(ob[i]))
        t2, none = mean_only(jnp.asarray(x[i]), jnp.asarray(long_ref[i]), jnp.asarray(ob[i]))
        obs = controller.pack_observation(x[i], long_ref[i], ob[i])  # one flat numpy array in
        t3, v3 = packed(obs)
        np.testing.assert_allclose(t1, tau, rtol=0, atol=1e-12)
        np.testing.assert_allclose(v1, var, rtol=1e-12)
        np.testing.assert_allclose(t2, tau, rtol=0, atol=1e-12)
        np.testing.assert_allclose(t3, tau, rtol=0, atol=1e-12)
        np.testing.assert_allclose(v3, var, rtol=1e-12)
        assert none is None
        # a safety filter compiled into the same call: the filter applied to the decision
        want, active = barrier.filter_torque(bp, robot, jnp.asarray(x[i]), jnp.asarray(ob[i]), tau, TAU)
        np.testing.assert_allclose(safe(controller.pack_observation(x[i], ref[i], ob[i]))[0], want, atol=1e-12)
        changed += bool(active)
        back = controller.unpack_observation(jnp.asarray(obs), long_ref.shape[1])
        for got, want in zip(back, (x[i], long_ref[i], ob[i])):
            np.testing.assert_array_equal(got, want)
    assert changed > 0  # the filter acted on some of these observations (obstacles ~1 m away)
    with pytest.raises(ValueError, match="ref_rows=2"):
        controller.compile_decide(c, False, ref_rows=2)
    with pytest.raises(ValueError, match="pack_observation: want x"):
        controller.pack_observation(x[0], long_ref[0].ravel(), ob[0])


def test_single_device_computations_run_inline():
    # set by importing gpcjax (a decision is ~5x faster than with async dispatch here)
    assert jax.config.read("jax_cpu_enable_async_dispatch") is False


def test_lowrank_keeps_the_directions_kernel_vectors_occupy(fitted):
    """At a small rank the low-rank path beats the plain truncation of W to its largest eigenpairs
    (computed here from the exact controller's W): those are K_uu⁻¹'s near-null directions."""
    exact = controller.from_model(fitted, FEAT, TAU)
    x, ref, ob = observations(300, 3)
    F = np.asarray(features.batch(FEAT, jnp.asarray(x), jnp.asarray(ref), jnp.asarray(ob)))
    r = 6
    W = np.asarray(exact.Wv)
    lam, U = np.linalg.eigh(0.5 * (W + np.swapaxes(W, 1, 2)))
    V_eig = U[:, :, -r:] * np.sqrt(np.maximum(lam[:, -r:], 0.0))[:, None, :]
    K = np.stack([np.asarray(controller.kernel_vector(exact, jnp.asarray(f))) for f in F])  # (n, o, m)
    prior, noise, ys2 = (np.asarray(a) for a in (exact.prior, exact.noise, exact.y_std**2))
    v_eig = (np.maximum(prior - np.sum(np.einsum("omr,nom->nor", V_eig, K) ** 2, -1), 0.0) + noise) * ys2
    v_exact = np.asarray(controller.predict_batch(exact, F)[1])
    v_low = np.asarray(controller.predict_batch(controller.from_model(fitted, FEAT, TAU, "lowrank", r), F)[1])
    err = lambda v: np.median(np.abs(np.sqrt(v) - np.sqrt(v_exact)))  # noqa: E731
    assert np.all(v_low >= v_exact - 1e-12)  # still conservative
    assert err(v_low) < 0.5 * err(v_eig)


def test_approximate_variance_paths(fitted):
    exact = controller.from_model(fitted, FEAT, TAU)
    x, ref, ob = observations(200, 2)
    F = np.asarray(features.batch(FEAT, jnp.asarray(x), jnp.asarray(ref), jnp.asarray(ob)))
    m = exact.n_support
    full = controller.from_model(fitted, FEAT, TAU, "lowrank", rank=m)  # every eigenpair: exact again
    np.testing.assert_allclose(
        np.asarray(controller.predict_batch(full, F)[1]),
        np.asarray(controller.predict_batch(exact, F)[1]),
        rtol=1e-8,
        atol=1e-12,
    )
    errs = {
        r: controller.variance_error(controller.from_model(fitted, FEAT, TAU, "lowrank", r), exact, F)
        for r in (2, m // 2)
    }
    assert errs[m // 2]["std_err_max"] <= errs[2]["std_err_max"] + 1e-12  # more rank, no larger error
    # W is positive semi-definite, so dropping eigenpairs only raises the variance: a conservative gate
    v_exact = np.asarray(controller.predict_batch(exact, F)[1])
    v_r = np.asarray(controller.predict_batch(controller.from_model(fitted, FEAT, TAU, "lowrank", 4), F)[1])
    assert np.all(v_r >= v_exact - 1e-12)
    e32 = controller.variance_error(controller.from_model(fitted, FEAT, TAU, "float32"), exact, F)
    assert e32["std_err_rel_max"] < 1e-3
    for c in (full, controller.from_model(fitted, FEAT, TAU, "float32")):  # the mean never changes
        np.testing.assert_array_equal(
            np.asarray(controller.predict_batch(c, F)[0]), np.asarray(controller.predict_batch(exact, F)[0])
        )


def test_float32_mean_is_float32_rounding_of_the_exact_one(fitted, tmp_path):
    """``with_float32_mean``: the decision's kernel vector and ``kᵀw`` in float32. Its mean differs
    from the float64 one by float32 rounding of the sum, bounded by ~(d + 10) eps32 · Σ|wᵢ kᵢ| (in
    N·m, times the output scale), and not by less than float64 rounding (it is a float32 path); the
    variance path is unchanged; jit equals eager; the numpy runtime refuses it."""
    exact = controller.from_model(fitted, FEAT, TAU)
    c32 = controller.with_float32_mean(exact)
    assert c32.Zq.dtype == jnp.float32 and c32.w.dtype == jnp.float32 and c32.y_std.dtype == jnp.float64
    x, ref, ob = observations(100, 5)
    F = jnp.asarray(features.batch(FEAT, jnp.asarray(x), jnp.asarray(ref), jnp.asarray(ob)))
    m64, v64 = (np.asarray(a) for a in controller.predict_batch(exact, F))
    m32, v32 = (np.asarray(a) for a in controller.predict_batch(c32, F))
    assert m32.dtype == np.float64
    k = np.asarray(jax.vmap(lambda f: controller.kernel_vector(exact, f))(F))  # (n, o, m), float64
    scale = np.sum(np.abs(k * np.asarray(exact.w)), axis=-1) * np.asarray(exact.y_std)  # (n, o)
    err = np.abs(m32 - m64)
    eps32 = np.finfo(np.float32).eps
    assert np.all(err <= (FEAT.dim + 10) * eps32 * scale + 1e-12)
    assert err.max() > 1e-12  # really float32 arithmetic
    np.testing.assert_allclose(v32, v64, rtol=1e-4)
    tau_j, _ = jax.jit(lambda x, r, o: controller.decide(c32, x, r, o, False))(x[0], ref[0], ob[0])
    tau_e, _ = controller.decide(c32, jnp.asarray(x[0]), jnp.asarray(ref[0]), jnp.asarray(ob[0]), False)
    bound = (FEAT.dim + 10) * eps32 * scale[0] + 1e-12  # jit, eager and vmap round differently: each within it
    for tau in (tau_j, tau_e):
        assert np.all(np.abs(np.asarray(tau) - np.clip(m64[0], -TAU, TAU)) <= bound)
    with pytest.raises(ValueError, match="export_npz: the numpy runtime evaluates the float64 controller"):
        controller.export_npz(c32, tmp_path / "c.npz")


def test_bad_input_is_named(fitted):
    with pytest.raises(ValueError, match="variance: must be one of"):
        controller.from_model(fitted, FEAT, TAU, "cheap")
    with pytest.raises(ValueError, match="does not match features of dimension"):
        controller.from_model(fitted, features.FeatureSpec(preview=(0,)), TAU)


def test_checkpoint_restores_a_working_controller(fitted, tmp_path):
    c = controller.from_model(fitted, FEAT, TAU, "lowrank", rank=8)
    controller.save(fitted, c, tmp_path / "ckpt", {"note": "test"})
    r, model, cfg = controller.restore(tmp_path / "ckpt", rank=8)
    assert (r.spec, r.tau_max, r.kernel, r.variance) == (FEAT, TAU, c.kernel, "lowrank")
    assert cfg["metadata"]["note"] == "test"
    x, ref, ob = observations(5, 3)
    for i in range(5):
        a = controller.decide(c, jnp.asarray(x[i]), jnp.asarray(ref[i]), jnp.asarray(ob[i]))
        b = controller.decide(r, jnp.asarray(x[i]), jnp.asarray(ref[i]), jnp.asarray(ob[i]))
        np.testing.assert_array_equal(np.asarray(a[0]), np.asarray(b[0]))
        np.testing.assert_array_equal(np.asarray(a[1]), np.asarray(b[1]))
    checkpoint.save(fitted, tmp_path / "bare")  # a plain GP checkpoint is not a controller
    with pytest.raises(checkpoint.CheckpointError, match="without controller metadata"):
        controller.restore(tmp_path / "bare")


@pytest.mark.parametrize("variance", ["exact", "lowrank", "float32"])
def test_numpy_runtime_equals_the_jax_controller_without_jax(fitted, tmp_path, variance):
    c = controller.from_model(fitted, FEAT, TAU, variance, rank=16)
    controller.export_npz(c, tmp_path / "gpc.npz")
    x, ref, ob = observations(40, 4)
    np.savez(tmp_path / "obs.npz", x=x, ref=ref, ob=ob)
    robot_computer = tmp_path / "robot" / "gpcjax"  # only the files the runtime's docstring lists
    robot_computer.mkdir(parents=True)
    for name in runtime.FILES:
        shutil.copy(Path(runtime.__file__).parent / name, robot_computer / name)
    code = textwrap.dedent(
        f"""
        import sys
        sys.modules["jax"] = None  # importing jax now fails: the runtime must not need it
        sys.path.insert(0, {str(robot_computer.parent)!r})
        import numpy as np
        from gpcjax.runtime import NumpyController
        ctrl = NumpyController.load({str(tmp_path / "gpc.npz")!r})
        z = np.load({str(tmp_path / "obs.npz")!r})
        out = [ctrl.decide(z["x"][i], z["ref"][i], z["ob"][i]) for i in range(len(z["x"]))]
        np.savez({str(tmp_path / "out.npz")!r}, tau=np.array([o[0] for o in out]), var=np.array([o[1] for o in out]))
        loaded = {{m.__file__ for n, m in sys.modules.items() if n.split(".")[0] == "gpcjax"}}
        assert all(f.startswith({str(robot_computer)!r}) for f in loaded), loaded  # nothing from elsewhere
        """
    )
    subprocess.run([sys.executable, "-c", code], check=True, env=dict(os.environ), timeout=120)
    out = np.load(tmp_path / "out.npz")
    dec = jax.jit(jax.vmap(lambda a, b, o: controller.decide(c, a, b, o)))
    tau, var = (np.asarray(a) for a in dec(jnp.asarray(x), jnp.asarray(ref), jnp.asarray(ob)))
    np.testing.assert_allclose(out["tau"], tau, rtol=0, atol=1e-9)
    # float32: the same factor in float32, summed in another order by numpy and XLA
    np.testing.assert_allclose(out["var"], var, rtol=1e-5 if variance == "float32" else 1e-9, atol=1e-12)


@pytest.mark.parametrize("kernel", ["matern32", "matern52"])
def test_numpy_runtime_equals_the_jax_decision_for_the_matern_kernels(kernel, tmp_path):
    """The runtime's kernel profiles for the Matérn kernels (the default is Matérn-5/2) against the
    compiled JAX decision, mean and variance, at random observations."""
    from gpcjax.runtime import NumpyController

    x, ref, ob = observations(120, 5)
    X = np.asarray(features.batch(FEAT, jnp.asarray(x), jnp.asarray(ref), jnp.asarray(ob)))
    Y = np.stack([np.tanh(X[:, 0] - X[:, -4]), 0.3 * np.sin(X[:, 2] + X[:, -3])], axis=1) * TAU
    cfg = gpfit.FitConfig(kind="sgpr", kernel=kernel, n_inducing=24, steps=5, hyper_subset=None)
    model, _ = gpfit.fit(X, Y, cfg, progress=False)
    c = controller.from_model(model, FEAT, TAU, "exact")
    controller.export_npz(c, tmp_path / "gpc.npz")
    ctrl = NumpyController.load(tmp_path / "gpc.npz")
    x, ref, ob = observations(30, 6)
    dec = jax.jit(jax.vmap(lambda a, b, o: controller.decide(c, a, b, o)))
    tau, var = (np.asarray(a) for a in dec(jnp.asarray(x), jnp.asarray(ref), jnp.asarray(ob)))
    out = [ctrl.decide(x[i], ref[i], ob[i]) for i in range(len(x))]
    np.testing.assert_allclose(np.array([o[0] for o in out]), tau, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array([o[1] for o in out]), var, rtol=1e-9, atol=1e-12)
    assert np.ptp(tau) > 1e-3  # not a constant controller: the kernels' shapes are compared
