"""Golden hashes: float64 fingerprints of what the package computes, so that a refactor that must change no
arithmetic is checked bit for bit.

``python benchmarks/golden.py [--out FILE] [--compare FILE]``

At ``experiment=smoke`` size, one CPU device, from an empty cache, it records the sha256 of the float64 bytes
(with the shape and the first values) of

* the MPC's data set (its closed loops on every environment: states, torques, running costs),
* the Gauss–Newton model's gradient and curvature (``mpc.gauss_newton_model``) at fixed instances of the data set,
* the GP's features of the data set (``features.batch``) and the first fit's predictor,
* closed loops of the GPC alone, the paper's supervisor, the look-ahead supervisor and the GPC through the
  safety filter on the held-out environments (``loops.closed_loops``: records and per-environment summaries),
* DAgger's labels along the GPC's closed loop (``training.shadow_labels``),
* the numpy runtime's decisions (``runtime.NumpyController``) at states of the data set.

``--out`` writes them as JSON (default ``benchmarks/results/golden.json``); ``--compare FILE`` also lists every
entry that differs from FILE's and exits 1 if any does. Hashes depend on the CPU and the BLAS threads: compare
runs of one machine only (the tests compare the deterministic pieces with a tolerance instead).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

import gpcjax

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "benchmarks" / "results" / "golden.json"


def digest(a) -> dict:
    """sha256 of ``a`` as float64 bytes (C order), its shape and its first three values."""
    a = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
    return {"sha256": hashlib.sha256(a.tobytes()).hexdigest(), "shape": list(a.shape), "head": a.ravel()[:3].tolist()}


def tree_digests(prefix: str, tree) -> dict[str, dict]:
    """:func:`digest` of every numeric leaf of ``tree`` (NamedTuples and dicts), keyed ``prefix.path``."""
    import jax

    out = {}
    for path, leaf in jax.tree_util.tree_leaves_with_path(tree):
        a = np.asarray(leaf)
        if a.dtype.kind in "fiub":
            out[prefix + jax.tree_util.keystr(path)] = digest(a)
    return out


def record(cache: Path) -> dict[str, dict]:
    import jax
    import jax.numpy as jnp

    from gpcjax import controller, dataset, mpc, scenarios
    from gpcjax.cli import composed
    from gpcjax.config import parse
    from gpcjax.experiments import loops, training
    from gpcjax.experiments.stages import build_envs, dataset_spec
    from gpcjax.runtime import NumpyController

    rp = parse(composed("experiment=smoke", f"cache_dir={cache}"))
    envs = build_envs(rp)
    spec = dataset_spec(rp)
    ds = dataset.generate(spec, cache / "datasets", progress=False)
    out = {f"dataset.{k}": digest(getattr(ds, k)) for k in ("x", "x_final", "tau", "cost", "total_cost")}

    # the Gauss-Newton model at instances of the data set: every 7th step of environment 0, warm start = its torques;
    # jitted, as the solver runs it (op by op, XLA rounds some of its fused operations differently)
    mp, N = rp.mpc, rp.mpc.horizon
    gn = jax.jit(mpc.gauss_newton_model, static_argnums=0)
    for t in range(1, ds.x.shape[1] - N, 7):
        data = mpc.OCPData(
            x0=jnp.asarray(ds.x[0, t]),
            ref=jnp.asarray(ds.ref[0, t]),
            obstacle=jnp.asarray(ds.obstacle[0, t]),
            u_prev=jnp.asarray(ds.tau[0, t - 1] / mp.tau_max),
        )
        z = jnp.asarray(ds.tau[0, t : t + N].ravel() / mp.tau_max)
        g, H = gn(mp, rp.robot, rp.cost, data, z)
        out[f"gauss_newton.t{t}.g"], out[f"gauss_newton.t{t}.H"] = digest(g), digest(H)

    feat = rp.features
    X, Y = dataset.training_arrays(ds, feat)
    out["features.X"], out["features.Y"] = digest(X), digest(Y)

    train, test = training.split_rows(ds, rp.scenario, rp.gpc.split, rp.gpc.test_fraction, rp.seed)
    model, _, _ = training.first_fit(rp, ds, train, rp.gp, feat, spec.key, log=lambda *_: None)
    out.update(tree_digests("first_fit.predictor", model.predictor))

    loops_out = loops.closed_loops(rp, model, ds.cost[train], scenarios.take(envs, test), feat, rp.gpc)
    for name in ("rec_gpc", "rec_sup"):
        rec = loops_out[name]
        out.update({f"closed_loop.{name}.{k}": digest(getattr(rec, k)) for k in ("x", "tau", "cost")})
    for name in ("gpc", "sup", "look", "bar"):
        out.update({f"closed_loop.{name}.{k}": digest(v) for k, v in sorted(loops_out[name].items())})
    out["closed_loop.bar_active"] = digest(loops_out["bar_active"])

    out["dagger.labels"] = digest(training.shadow_labels(rp, loops_out["rec_gpc"]))

    ctrl = loops.make_controller(rp, model, feat, rp.gpc)
    npz = controller.export_npz(ctrl, cache / "gpc_controller.npz")
    runtime = NumpyController.load(npz)
    P = feat.max_preview
    rows = [(e, t) for e in range(ds.x.shape[0]) for t in range(0, ds.x.shape[1] - P, 11)]
    taus = [runtime.decide(ds.x[e, t], ds.ref[e, t, : P + 1], ds.obstacle[e, t])[0] for e, t in rows]
    out["runtime.decide"] = digest(np.array(taus))
    return out


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else the platform's processor string."""
    import platform

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--compare", type=Path, default=None)
    opts = ap.parse_args()
    gpcjax.setup(cpu_devices=1)
    with tempfile.TemporaryDirectory() as tmp:
        hashes = record(Path(tmp))
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    doc = {"commit": commit, "cpu": cpu_name(), "setup": {"cpu_devices": 1, "blas_threads": gpcjax.BLAS_THREADS}}
    doc["hashes"] = hashes
    opts.out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = opts.out.with_suffix(".tmp")
    tmp_out.write_text(json.dumps(doc, indent=1) + "\n")
    tmp_out.replace(opts.out)
    print(f"{len(hashes)} hashes at {commit[:10]} -> {opts.out}")
    if opts.compare is None:
        return 0
    ref = json.loads(opts.compare.read_text())["hashes"]
    entry = lambda d, k, field: d.get(k, {}).get(field)  # noqa: E731
    differ = sorted(k for k in set(ref) | set(hashes) if entry(ref, k, "sha256") != entry(hashes, k, "sha256"))
    for k in differ:
        print(f"differs: {k}  {entry(ref, k, 'head')} -> {entry(hashes, k, 'head')}")
    print(f"{len(differ)} of {len(set(ref) | set(hashes))} differ from {opts.compare}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
