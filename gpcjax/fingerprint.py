"""Fingerprints of the code that produces a cached artefact, for cache keys.

A cached data set or GP fit is valid only for the code that made it: a change to the dynamics,
the cost, the solver or the fit must miss the cache instead of silently serving old results.
:func:`code` hashes the package version and the source text of the modules that determine an
artefact (whitespace and comments included: a cosmetic edit costs one regeneration, a wrong
reuse costs a wrong result).
"""

from __future__ import annotations

import hashlib
import importlib
from functools import cache

# modules whose source determines each artefact (the data set: everything the MPC closed loop
# runs through; a GP fit: the data set's key plus these)
DATASET_MODULES = (
    "gpcjax.dynamics",
    "gpcjax.scenarios",
    "gpcjax.cost",
    "gpcjax.mpc",
    "gpcjax.linalg",
    "gpcjax.sim",
    "gpcjax.dataset",
)
GP_MODULES = (
    "gpcjax.features",
    "gpcjax.featuremath",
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


@cache
def code(modules: tuple[str, ...]) -> str:
    """A 16-hex-digit hash of the gpcjax version and the source of ``modules``."""
    import gpcjax

    h = hashlib.sha256(gpcjax.__version__.encode())
    for name in modules:
        mod = importlib.import_module(name)
        h.update(name.encode())
        with open(mod.__file__, "rb") as f:
            h.update(f.read())
    return h.hexdigest()[:16]
