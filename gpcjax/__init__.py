"""gpcjax: off-policy Gaussian Predictive Control (GPC) in JAX.

Importing the package switches JAX to float64: the GP's linear algebra and the
tests' tolerances (1e-10 dynamics agreement, 1e-9 energy drift) need it. Import it before
any JAX computation so that the CPU-device setting below takes effect.
"""

import os
import re


def _cores() -> int:
    """Cores this process may run on (its CPU affinity: a SLURM or taskset allocation), else all."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


# One JAX CPU device per core this process may use, so that the batched MPC shards its
# environments over every core (measured 2.2-2.6x on 2 cores). Must be set before JAX creates its
# CPU client; override with GPCJAX_CPU_DEVICES, or by setting
# --xla_force_host_platform_device_count in XLA_FLAGS yourself.
_flags = os.environ.get("XLA_FLAGS", "")
_forced = re.search(r"--xla_force_host_platform_device_count=(\d+)", _flags)
if _forced:
    _n = int(_forced.group(1))
else:
    _n = int(os.environ.get("GPCJAX_CPU_DEVICES", str(_cores())))
    os.environ["XLA_FLAGS"] = f"{_flags} --xla_force_host_platform_device_count={_n}".strip()
# XLA:CPU runs each device's computation on a thread of its intra-op pool (one thread per
# core), and jaxlib's batched LAPACK kernels (eigh, LU, Cholesky) block their pool thread
# until sub-tasks queued on the same pool finish. With as many devices as pool threads, all
# of them can block at once and the process deadlocks (found 2026-12-14). Our MPC's own solves use
# no LAPACK (gpcjax.linalg); for the solvers that do (newton: eigh, lbfgsb: LU) one pool
# thread more than devices keeps a thread free to run the queued tasks. PJRT_NPROC sizes
# that pool; set it yourself to override.
if "PJRT_NPROC" not in os.environ and _n > 1:
    os.environ["PJRT_NPROC"] = str(max(_cores(), _n + 1))
# BLAS / LAPACK threads. jaxlib runs Cholesky factorisations and triangular solves (the GP's fit)
# in scipy's OpenBLAS, whose rounding depends on its thread count, which it reads from
# OPENBLAS_NUM_THREADS (else OMP_NUM_THREADS) when it is loaded. Launchers set those variables
# (joblib's loky workers: 1 thread), so the same fit gave other bits in a sweep job than in a
# standalone run, and the closed loops amplified the difference (measured: GPC/MPC median 1.160 vs
# 1.244 for one seed). The count is pinned to the cores of this process instead, whatever the
# environment says: the same cores give the same bits in any kind of process. GPCJAX_BLAS_THREADS
# chooses another count. A library loaded later reads the variable; one loaded already
# (numpy's OpenBLAS, scipy's if imported first) is set through threadpoolctl below.
BLAS_THREADS = int(os.environ.get("GPCJAX_BLAS_THREADS", str(_cores())))
os.environ["OPENBLAS_NUM_THREADS"] = str(BLAS_THREADS)
try:
    from threadpoolctl import threadpool_limits
except ImportError:  # the numpy-only runtime on a robot computer
    pass
else:
    threadpool_limits(BLAS_THREADS, user_api="blas")

try:
    import jax  # noqa: E402
except ImportError:  # a robot computer with numpy only: gpcjax.runtime still works
    jax = None
    __all__ = []
else:
    jax.config.update("jax_enable_x64", True)
    # A single-device computation runs in the calling thread instead of being handed to a
    # worker thread and waited for. A GPC decision is ~20 µs of work; the hand-off and the
    # wake-up of an idle core cost several times that (measured: jitted decide 148 µs async,
    # 18 µs inline; benchmarks/gpc.py). Multi-device computations (the sharded data set) are
    # not affected. GPCJAX_CPU_ASYNC=1 restores JAX's default.
    if os.environ.get("GPCJAX_CPU_ASYNC", "0") != "1":
        jax.config.update("jax_cpu_enable_async_dispatch", False)

    from gpcjax import dynamics  # noqa: E402

    __all__ = ["dynamics"]
__version__ = "0.1.0"
