"""Thin Hydra entry point: config → typed parameters → plain function calls."""

from __future__ import annotations

import logging
import os
import signal
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

import gpcjax
from gpcjax.config import ConfigError, parse
from gpcjax.dataset import GenerationStalled

CONF_DIR = str(Path(__file__).resolve().parent / "conf")  # shipped in the package (a wheel has it too)


def composed(*overrides: str) -> dict:
    """The project's Hydra config (a plain dict) with ``overrides``, outside a Hydra app (tests,
    benchmarks)."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return OmegaConf.to_container(compose(config_name="config", overrides=list(overrides)), resolve=True)


def run_from_config(cfg: dict, run_dir: Path) -> dict:
    """Validate ``cfg`` and run its experiment into ``run_dir``."""
    from gpcjax.experiments import paper, pipeline

    rp = parse(cfg)
    enable_compilation_cache(rp.cache_dir / "jax")
    if rp.experiment.name in paper.EXPERIMENTS:
        return paper.run(rp, run_dir)
    return pipeline.run(rp, run_dir)


def enable_compilation_cache(path: Path) -> None:
    """JAX's persistent compilation cache: sweeps and repeated runs reuse compiled MPC/GP code.

    Every program is cached, however fast it compiled (JAX's default skips those under 1 s): a
    smoke run compiles ~380 programs, most of them in well under a second, and a second run on
    the warm cache took 29 s of CPU instead of 39 s with the 1 s floor (measured with a sweep
    sharing the 2 cores; the cache is 3.9 MB instead of 2.3 MB)."""
    import jax

    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path.resolve()))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def terminate_as_interrupt() -> None:
    """SIGTERM (a scheduler's cancel or time limit) unwinds like Ctrl-C: every write is atomic and
    every lock is released, so the run resumes where it stopped. A handler someone else installed
    (e.g. submitit's) is left alone."""
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:

        def handler(signum, frame):
            raise KeyboardInterrupt(f"signal {signum}")

        signal.signal(signal.SIGTERM, handler)


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def main(cfg: DictConfig) -> float | None:
    gpcjax.setup()  # devices per core, BLAS threads pinned, inline dispatch: the same bits in any launcher
    plain = OmegaConf.to_container(cfg, resolve=True)
    run_dir = Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
    terminate_as_interrupt()
    try:
        metrics = run_from_config(plain, run_dir)
    except KeyboardInterrupt:
        print(
            "interrupted: finished data-set chunks and GP fits are kept in the cache; "
            "run the same command again to resume",
            file=sys.stderr,
            flush=True,
        )
        # the interrupted computation may still hold XLA's threads, whose teardown at interpreter exit can abort
        # (seen once: "terminate called ... exception not rethrown", exit -6): every write is atomic already
        sys.stdout.flush()
        logging.shutdown()
        os._exit(130)
    except ConfigError as e:
        print(f"config error: {e}", file=sys.stderr)
        sys.exit(2)
    except GenerationStalled as e:
        # the stuck computation still holds XLA's threads: leave without waiting for them
        print(f"stalled: {e}", file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(3)
    cl = metrics.get("closed_loop", {})
    return cl.get("cost_ratio_median")
