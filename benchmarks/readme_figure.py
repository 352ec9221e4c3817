"""The README's figure from a default run: ``python benchmarks/readme_figure.py RUN_DIR [--out PATH]``.

Reads the run's ``heldout.npz`` (written by every pipeline run: :func:`gpcjax.experiments.pipeline.heldout_record`)
and draws :func:`gpcjax.plots.heldout_summary` (the held-out encounter the MPC passes closest, with the GPC alone
and the supervisor; every held-out environment's cost ratio, both splits) to ``--out`` (default
``docs/figures/heldout.png``, the README's copy). The run writes the same figure to ``figures/heldout.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from gpcjax import plots

ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "figures" / "heldout.png")
    args = ap.parse_args(argv)
    src = args.run_dir / "heldout.npz"
    if not src.exists():
        raise SystemExit(f"readme_figure: {src} not found; give the directory of a pipeline run (python -m gpcjax)")
    with np.load(src) as rec:
        out = plots.heldout_summary(dict(rec), args.out)
    print(out)
    return out


if __name__ == "__main__":
    main()
