"""Our GP against scikit-learn's GaussianProcessRegressor, finite differences and known structure."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process import kernels as SK

from gpcjax.gp import checkpoint, kernels
from gpcjax.gp import fit as F
from gpcjax.gp import model as M


def data(n=40, d=3, seed=0, noise=0.1):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-2, 2, (n, d))
    y = np.sin(X[:, 0]) + 0.5 * X[:, 1] ** 2 - 0.3 * X[:, -1] + noise * rng.standard_normal(n)
    return X, y


LS = np.array([0.7, 1.3, 2.1])
VAR, NOISE, ALPHA = 1.7, 0.05, 0.8


def sk_kernel(name, ls=LS):
    base = {
        "rbf": SK.RBF(ls),
        "matern32": SK.Matern(ls, nu=1.5),
        "matern52": SK.Matern(ls, nu=2.5),
        "rq": SK.RationalQuadratic(length_scale=float(ls[0]), alpha=ALPHA),
    }[name]
    return SK.ConstantKernel(VAR) * base + SK.WhiteKernel(NOISE)


def ours_from_log(name, theta, d=3):
    """RawParams from sklearn's log-hyperparameter vector θ."""
    if name == "rq":
        log_c, log_a, log_l, log_n = theta  # sklearn orders hyperparameters by name
        ls = jnp.full(d, jnp.exp(log_l))
        alpha = jnp.exp(log_a)
    else:
        log_c, log_l, log_n = theta[0], theta[1 : 1 + d], theta[1 + d]
        ls, alpha = jnp.exp(log_l), 1.0
    sp_inv = M.softplus_inv
    return M.RawParams(sp_inv(ls), sp_inv(jnp.exp(log_c)), sp_inv(jnp.exp(log_n) - M.NOISE_FLOOR), sp_inv(alpha))


@pytest.mark.parametrize("name", kernels.KERNELS)
def test_lml_gradient_and_posterior_match_sklearn(name):
    X, y = data()
    Xs = np.random.default_rng(1).uniform(-2, 2, (15, 3))
    ls = LS if name != "rq" else np.full(3, 0.9)
    gpr = GaussianProcessRegressor(sk_kernel(name, ls), alpha=1e-12, optimizer=None).fit(X, y)
    theta = gpr.kernel_.theta
    lml_sk, grad_sk = gpr.log_marginal_likelihood(theta, eval_gradient=True)
    f = lambda th: M.exact_lml(name, ours_from_log(name, th), jnp.asarray(X), jnp.asarray(y))
    np.testing.assert_allclose(f(jnp.asarray(theta)), lml_sk, rtol=1e-6)
    np.testing.assert_allclose(jax.grad(f)(jnp.asarray(theta)), grad_sk, rtol=1e-6, atol=1e-8)
    raw = ours_from_log(name, jnp.asarray(theta))
    mean, var = M.exact_posterior(name, raw, jnp.asarray(X), jnp.asarray(y), jnp.asarray(Xs))
    mu_sk, std_sk = gpr.predict(Xs, return_std=True)
    np.testing.assert_allclose(mean, mu_sk, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(var + np.exp(theta[-1]), std_sk**2, rtol=1e-6)
    # the fast predictor equals the Cholesky reference
    pred = M.exact_predictor(name, raw, jnp.asarray(X), jnp.asarray(y))
    m1, v1, vn1 = jax.vmap(lambda x: M.predict_one(name, pred, x))(jnp.asarray(Xs))
    np.testing.assert_allclose(m1, mean, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(vn1, std_sk**2, rtol=1e-6)


@pytest.mark.parametrize("name", kernels.KERNELS)
def test_gram_equals_vmapped_pair_kernel(name):
    X, _ = data(n=30)
    Y = X[:7] + 0.1
    kp, _ = M.constrain(M.unconstrain(LS, VAR, NOISE, ALPHA))
    np.testing.assert_allclose(kernels.gram(name, kp, X, Y), kernels.gram_pairwise(name, kp, X, Y), rtol=1e-12)
    with pytest.raises(ValueError, match="dimension 3"):
        kernels.gram(name, kp, X[:, :2], Y[:, :2])


@pytest.mark.parametrize("name", kernels.KERNELS)
def test_sgpr_bound_gradient_matches_finite_differences(name):
    X, y = data(n=30)
    Z = jnp.asarray(X[:8]) + 0.1  # off the data rows (|x - z| = 0 is where the Matérn's r has its kink)
    raw = M.unconstrain(LS, VAR, NOISE, ALPHA)
    flat, unravel = jax.flatten_util.ravel_pytree((raw, Z))  # hyperparameters and inducing inputs
    f = jax.jit(lambda v: M.sgpr_elbo(name, *unravel(v), jnp.asarray(X), jnp.asarray(y)))
    g = jax.grad(f)(flat)
    h = 1e-6
    fd = np.array([(f(flat.at[i].add(h)) - f(flat.at[i].add(-h))) / (2 * h) for i in range(flat.size)])
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("name, slope", [("rbf", -0.5), ("matern32", -1.5), ("matern52", -5.0 / 6.0)])
def test_profile_slope_in_r2_is_finite_at_zero_and_matches_finite_differences(name, slope):
    """The closed-form derivatives in r² (the Matérn kernels carry their own): at r = 0 the known
    slope σ_f² κ'(0), elsewhere central differences of the profile."""
    kp, _ = M.constrain(M.unconstrain(LS, VAR, NOISE, ALPHA))
    prof = kernels.profile(name)
    d = jax.grad(lambda r2: prof(kp, r2))
    np.testing.assert_allclose(d(jnp.asarray(0.0)), slope * kp.variance, rtol=1e-12)
    h = 1e-6
    for r2 in (1e-3, 0.4, 2.0, 9.0):
        fd = (prof(kp, jnp.asarray(r2 + h)) - prof(kp, jnp.asarray(r2 - h))) / (2 * h)
        np.testing.assert_allclose(d(jnp.asarray(r2)), fd, rtol=1e-6)
    # and in the variance: the profile is linear in it
    dv = jax.grad(lambda v: prof(kp._replace(variance=v), jnp.asarray(0.7)))(kp.variance)
    np.testing.assert_allclose(dv, prof(kp, jnp.asarray(0.7)) / kp.variance, rtol=1e-12)


def test_sgpr_bound_below_exact_and_tight_at_m_equals_n():
    X, y = data(n=50)
    X, y = jnp.asarray(X), jnp.asarray(y)
    raw = M.unconstrain(LS, VAR, NOISE)
    exact = float(M.exact_lml("rbf", raw, X, y))
    bounds = [float(M.sgpr_elbo("rbf", raw, X[:m], X, y)) for m in (3, 10, 25, 50)]
    assert all(b <= exact + 1e-8 for b in bounds)
    assert bounds == sorted(bounds)  # nested inducing sets: the bound never decreases
    np.testing.assert_allclose(bounds[-1], exact, rtol=1e-6)
    # m = n inducing points at the data: the SGPR predictor is the exact GP
    Xs = jnp.asarray(np.random.default_rng(2).uniform(-2, 2, (10, 3)))
    ps = M.sgpr_predictor("rbf", raw, X, X, y)
    pe = M.exact_predictor("rbf", raw, X, y)
    a = jax.vmap(lambda x: M.predict_one("rbf", ps, x))(Xs)
    b = jax.vmap(lambda x: M.predict_one("rbf", pe, x))(Xs)
    for u, v in zip(a, b):
        np.testing.assert_allclose(u, v, rtol=1e-5, atol=1e-7)


def test_learnt_lml_reaches_sklearn_optimum():
    X, y = data(n=60, seed=3)
    ys = (y - y.mean()) / y.std()
    k = SK.ConstantKernel(1.0) * SK.RBF(np.ones(3)) + SK.WhiteKernel(0.1)
    sk = GaussianProcessRegressor(k, alpha=1e-12, n_restarts_optimizer=5, random_state=0).fit(
        (X - X.mean(0)) / X.std(0), ys
    )
    best = sk.log_marginal_likelihood_value_
    model, rep = F.fit(
        X, y[:, None], F.FitConfig(kind="exact", kernel="rbf", steps=100, optimizer="lbfgs"), progress=False
    )
    ours = rep.objective[-1, 0] * len(y)
    assert ours >= best - 1e-3 * abs(best), (ours, best)


def test_ard_learns_long_length_scales_for_irrelevant_inputs():
    rng = np.random.default_rng(4)
    X = rng.uniform(-2, 2, (300, 5))
    y = np.sin(1.5 * X[:, 0]) + 0.5 * X[:, 1] + 0.05 * rng.standard_normal(300)
    model, _ = F.fit(
        X, y[:, None], F.FitConfig(kind="exact", kernel="rbf", steps=100, optimizer="lbfgs"), progress=False
    )
    ls = F.hyperparameters(model)["lengthscale"][0]
    assert ls[2:].min() > 5 * ls[:2].max(), ls


def test_two_outputs_equal_separate_fits_and_jit_equals_eager():
    X, y = data(n=80, seed=5)
    Y = np.column_stack([y, np.cos(X[:, 1])])
    cfg = F.FitConfig(kind="sgpr", n_inducing=20, steps=10)
    both, _ = F.fit(X, Y, cfg, progress=False)
    Xs = np.random.default_rng(6).uniform(-2, 2, (7, 3))
    mb, vb, _ = F.predict(both, Xs)
    for j in range(2):
        one, _ = F.fit(X, Y[:, j : j + 1], cfg, progress=False)
        m1, v1, _ = F.predict(one, Xs)
        np.testing.assert_allclose(mb[:, j], m1[:, 0], rtol=1e-5, atol=1e-8)
        # latent variances are small differences of large terms: compare them absolutely
        np.testing.assert_allclose(vb[:, j], v1[:, 0], rtol=1e-3, atol=1e-6)
    # eager, point by point (op-by-op dispatch) equals the jitted batch
    eager = [F.predict_point(both, jnp.asarray(x)) for x in Xs[:3]]
    np.testing.assert_allclose(np.stack([e[0] for e in eager]), mb[:3], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.stack([e[1] for e in eager]), vb[:3], rtol=1e-6, atol=1e-9)


def test_bad_input_errors():
    X, y = data(n=20)
    X[3, 1] = np.nan
    X[7, 0] = np.inf
    with pytest.raises(ValueError, match=r"2 rows contain NaN or inf, e.g. rows \[3, 7\]"):
        F.fit(X, y[:, None], F.FitConfig(kind="exact"), progress=False)
    X, y = data(n=20)
    model, _ = F.fit(X, y[:, None], F.FitConfig(kind="exact", steps=5), progress=False)
    with pytest.raises(ValueError, match=r"expects inputs \(n, 3\); got \(4, 2\)"):
        F.predict(model, np.zeros((4, 2)))
    with pytest.raises(ValueError, match="gp.kernel"):
        F.fit(X, y[:, None], F.FitConfig(kernel="cosine"), progress=False)
    with pytest.raises(ValueError, match="max_exact"):
        F.fit(X, y[:, None], F.FitConfig(kind="exact", max_exact=10), progress=False)


def test_checkpoint_roundtrip_and_errors(tmp_path):
    X, y = data(n=60)
    Y = np.column_stack([y, -y])
    model, _ = F.fit(X, Y, F.FitConfig(kind="sgpr", n_inducing=16, steps=10, kernel="matern32"), progress=False)
    path = checkpoint.save(model, tmp_path / "gp", metadata={"features": {"frame": "body"}})
    restored, cfg = checkpoint.restore(path, expect_input_dim=3, expect={"features": {"frame": "body"}})
    Xs = np.random.default_rng(7).uniform(-2, 2, (9, 3))
    for a, b in zip(F.predict(model, Xs), F.predict(restored, Xs)):
        np.testing.assert_array_equal(a, b)
    assert cfg["fit_config"]["kernel"] == "matern32"
    with pytest.raises(checkpoint.CheckpointError, match="missing"):
        checkpoint.restore(tmp_path / "nothing")
    with pytest.raises(checkpoint.CheckpointError, match="input dimension 3, asked for 5"):
        checkpoint.restore(path, expect_input_dim=5)
    with pytest.raises(checkpoint.CheckpointError, match="metadata"):
        checkpoint.restore(path, expect={"features": {"frame": "world"}})
    (path / checkpoint.CONFIG_NAME).write_text("{not json")
    with pytest.raises(checkpoint.CheckpointError, match="corrupt"):
        checkpoint.restore(path)


def test_learnt_inducing_inputs_raise_the_bound():
    X, y = data(n=400, noise=0.05)
    Y = np.stack([y, np.cos(2 * X[:, 1])], 1)
    cfg = F.FitConfig(n_inducing=6, steps=60, lr=0.05, hyper_subset=None, learn_inducing=False)
    frozen, rf = F.fit(X, Y, cfg, progress=False)
    learnt, rl = F.fit(X, Y, F.FitConfig(**{**F.config_dict(cfg), "learn_inducing": True}), progress=False)
    # the same start (k-means), the same steps: moving the 6 inducing inputs buys a higher bound per output
    assert (rl.objective[-1] > rf.objective[-1] + 0.1).all(), (rl.objective[-1], rf.objective[-1])
    Zf, Zl = F.inducing_raw(frozen), F.inducing_raw(learnt)
    assert Zl.shape == (2, 6, 3)
    np.testing.assert_allclose(Zf[0], Zf[1], atol=1e-12)  # frozen: both outputs keep the k-means centres
    assert np.abs(Zl[0] - Zf[0]).max() > 0.05 and np.abs(Zl[0] - Zl[1]).max() > 0.05  # each output its own
    with pytest.raises(ValueError, match="no inducing inputs"):
        F.inducing_raw(F.fit(X[:30], Y[:30], F.FitConfig(kind="exact", steps=1), progress=False)[0])


_BLAS_PROBE = """
import hashlib, os, sys, jax, jax.numpy as jnp, numpy as np, threadpoolctl
import gpcjax
gpcjax.setup()  # the CLI's process settings: the BLAS threads pinned
from gpcjax.gp import model as M
if os.environ.get("PROBE_THREADS_ONLY"):  # the thread count alone: no objective to compile
    print("-", max(i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"))
    sys.exit()
rng = np.random.default_rng(0)
X, Z = jnp.asarray(rng.uniform(-2, 2, (1000, 4))), jnp.asarray(rng.uniform(-2, 2, (384, 4)))
y = jnp.sin(X[:, 0]) + X[:, 1]
raw = M.unconstrain(jnp.full(4, 0.2), 1.0, 1e-4)
v, g = jax.value_and_grad(lambda r: M.sgpr_elbo("matern52", r, Z, X, y))(raw)
leaves = [np.asarray(v)] + [np.asarray(a) for a in jax.tree.leaves(g)]
libs = [i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"]
print(hashlib.sha256(b"".join(a.tobytes() for a in leaves)).hexdigest(), max(libs))
"""


@pytest.mark.slow  # three subprocesses, each starting JAX and compiling the bound
def test_fit_bits_do_not_depend_on_inherited_blas_thread_settings():
    """jaxlib's Cholesky / triangular solves run in scipy's OpenBLAS, whose rounding depends on its
    thread count; launchers set it through the environment (joblib's loky workers: 1). gpcjax pins
    it to the process's cores in :func:`gpcjax.setup` (``GPCJAX_BLAS_THREADS`` to choose), so the SGPR
    objective and its gradient are the same bits under any inherited setting."""
    import gpcjax

    def probe(**env_over):
        env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
        env.pop("GPCJAX_BLAS_THREADS", None)
        env.update(env_over)
        out = subprocess.run([sys.executable, "-c", _BLAS_PROBE], env=env, capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr[-2000:]
        digest, threads = out.stdout.split()
        return digest, int(threads)

    plain = probe()
    loky_like = probe(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    assert plain[1] == loky_like[1] == gpcjax.BLAS_THREADS
    assert plain[0] == loky_like[0]
    assert probe(GPCJAX_BLAS_THREADS="1", PROBE_THREADS_ONLY="1")[1] == 1  # the knob is honoured


def test_calibration_coverage_against_normal_quantiles():
    """Labels drawn from the GP's own predictive distribution are covered at the Gaussian rates
    (scipy's normal CDF); labels with twice the spread at the rates of ±σ/2 and ±σ."""
    from scipy.stats import norm

    from gpcjax.calibration import coverage

    X, y = data()
    model, _ = F.fit(X, y[:, None], F.FitConfig(kind="exact", steps=5), progress=False)
    rng = np.random.default_rng(1)
    Xt = rng.uniform(-2, 2, (20000, 3))
    mu, _, var = (np.asarray(a) for a in F.predict(model, Xt))
    near = Xt[:, 0] > 0
    for spread, (c1, c2) in ((1.0, (1.0, 2.0)), (2.0, (0.5, 1.0))):
        Y = mu + spread * np.sqrt(var) * rng.standard_normal(mu.shape)
        cal = coverage(mu, var, Y, near)
        for key in ("", "_encounter", "_tracking"):
            assert abs(cal[f"test_coverage_1sigma{key}"] - (2 * norm.cdf(c1) - 1)) < 0.015
            if key:
                assert abs(cal[f"test_coverage_2sigma{key}"] - (2 * norm.cdf(c2) - 1)) < 0.015
    assert "test_coverage_1sigma_encounter" not in coverage(mu, var, Y, np.zeros(len(Xt), bool))
