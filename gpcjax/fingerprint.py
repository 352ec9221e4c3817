"""Fingerprints of the code and process settings that produce a cached artefact, for cache keys.

A cached data set or GP fit is valid only for what made it: a change to the dynamics, the cost,
the solver or the fit must miss the cache instead of silently serving old results, and an edit
that cannot change a number must not cost a 15-minute rebuild. :func:`code` therefore hashes

* each module's *normalised syntax tree* (:func:`source_digest`): comments, docstrings,
  blank lines and formatting do not enter it; any change to what the code does does;
* the process settings that change the bits (:func:`settings`): the jax and jaxlib versions,
  the package's float64 / device / BLAS settings (``gpcjax/__init__.py`` is one of the hashed
  modules) and, for a GP fit, the BLAS thread count its Cholesky runs on.
"""

from __future__ import annotations

import ast
import hashlib
import importlib
import os
import re
from functools import cache
from pathlib import Path

# modules whose code determines each artefact (the data set: everything the MPC closed loop
# runs through, with the package's process settings and the device split; a GP fit: the data
# set's key plus these)
DATASET_MODULES = (
    "gpcjax",
    "gpcjax.devices",
    "gpcjax.robot",
    "gpcjax.dynamics",
    "gpcjax.holonomic",
    "gpcjax.scenarios",
    "gpcjax.cost",
    "gpcjax.objective",
    "gpcjax.prediction",
    "gpcjax.ocp",
    "gpcjax.solvers",
    "gpcjax.mpc",
    "gpcjax.linalg",
    "gpcjax.sim",
    "gpcjax.dataset",
)
GP_MODULES = (
    "gpcjax",
    "gpcjax.devices",
    "gpcjax.features",
    "gpcjax.featuremath",
    "gpcjax.prediction",
    "gpcjax.gp.kernels",
    "gpcjax.gp.model",
    "gpcjax.gp.fit",
    "gpcjax.controller",
    "gpcjax.gpc",
    "gpcjax.barrier",  # the barrier features' look-ahead point
    "gpcjax.experiments.gpcache",
    "gpcjax.experiments.loops",
    "gpcjax.experiments.training",
)


def _strip_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                if isinstance(body[0].value.value, str):
                    node.body = body[1:] or [ast.Pass()]
    return tree


def source_digest(source: str) -> str:
    """SHA-256 of the source's syntax tree without docstrings (comments and layout never reach
    the tree): equal for two sources that differ only in those."""
    tree = _strip_docstrings(ast.parse(source))
    return hashlib.sha256(ast.dump(tree, annotate_fields=False, include_attributes=False).encode()).hexdigest()


def settings(modules: tuple[str, ...]) -> dict[str, str]:
    """The process settings that change an artefact's bits: the jax and jaxlib versions, the
    XLA flags other than the device count (the device split gives one device's bits, see
    ``gpcjax.devices``) and, where the GP's linear algebra runs (``GP_MODULES``), the BLAS
    thread count (``gpcjax.BLAS_THREADS``)."""
    import gpcjax

    out = {"jax": "none", "jaxlib": "none"}
    if gpcjax.jax is not None:
        import jaxlib

        out = {"jax": gpcjax.jax.__version__, "jaxlib": jaxlib.__version__}
    flags = re.sub(r"--xla_force_host_platform_device_count=\d+", "", os.environ.get("XLA_FLAGS", ""))
    out["xla_flags"] = " ".join(flags.split())
    if "gpcjax.gp.model" in modules:
        out["blas_threads"] = str(gpcjax.BLAS_THREADS)
    return out


def _hash(settings_of: tuple[str, ...], parts) -> str:
    """16 hex digits of sha256 over the gpcjax version, :func:`settings` of ``settings_of`` and ``parts`` (bytes)."""
    import gpcjax

    h = hashlib.sha256(gpcjax.__version__.encode())
    for k, v in sorted(settings(settings_of).items()):
        h.update(f"{k}={v};".encode())
    for part in parts:
        h.update(part)
    return h.hexdigest()[:16]


@cache
def code(modules: tuple[str, ...]) -> str:
    """A 16-hex-digit hash of the gpcjax version, :func:`settings` and the :func:`source_digest`
    of every module in ``modules``."""

    def parts():
        for name in modules:
            mod = importlib.import_module(name)
            yield name.encode()
            with open(mod.__file__, encoding="utf-8") as f:
                yield source_digest(f.read()).encode()

    return _hash(modules, parts())


def package() -> str:
    """:func:`code` of the whole package, read from its files (no module imported, so optional dependencies need
    not be there): every module's normalised source and the shipped configuration, with the settings of a GP fit.
    What ``benchmarks/gate.py`` records per cell."""
    import gpcjax

    pkg = Path(gpcjax.__file__).resolve().parent

    def parts():
        for f in sorted(pkg.rglob("*.py")):
            yield f.relative_to(pkg).as_posix().encode()
            yield source_digest(f.read_text(encoding="utf-8")).encode()
        for f in sorted(pkg.rglob("*.yaml")):  # the shipped configuration: its defaults are what a run composes
            yield f.relative_to(pkg).as_posix().encode()
            yield f.read_bytes()

    return _hash(("gpcjax.gp.model",), parts())
