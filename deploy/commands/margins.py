"""`fovguard margins`: where fixed margins fail, and what conformal margins do there (a report section alone)."""

from __future__ import annotations

import argparse
from pathlib import Path

from fovguard.common.config import ConfigError, load_config
from fovguard.deploy.experiments.arguments import add_experiment_arguments
from fovguard.deploy.outputs import out_dir

NAME = "margins"
HELP = ("search settings where no margin or the fixed margins let the true leader out of view, then run those "
        "and the default one with no, fixed and conformal margins (lockstep, learned estimator): "
        "DIR/margins.md, margins.json, margins.png")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_experiment_arguments(p, "output directory (runs/, configs/, calibrations/ inside)",
                             "1 setting x 4 margins x 1 seed, short stages, no search", "the stages and the start")


def run(args: argparse.Namespace) -> int:
    if not Path(args.model).is_file():
        raise ConfigError(f"model {args.model} not found: train one with `fovguard train` (make demo does)")
    cfg = load_config(args.config)
    from fovguard.agents.perception.model_io import load_model, settings_from_config  # torch: after the cheap checks
    from fovguard.deploy.experiments.margins import run_experiment

    load_model(args.model, settings_from_config(cfg))  # refused here, not by the first run
    from fovguard.deploy.experiments.executor import make_executor

    out = out_dir(args.out)
    executor = make_executor(args.address, args.workers or 1)  # runs one at a time here unless --workers
    try:
        doc = run_experiment(out, Path(args.model), args.quick, args.reuse, args.config, executor)
    finally:
        executor.close()
    print(f"wrote {out / 'margins.md'}, {out / 'margins.json'}, {out / 'margins.png'} ({doc['wall_s'] / 60:.1f} min)")
    return 0
