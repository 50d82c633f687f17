"""`fovguard report`: reproduce the paper's experiments end to end and write DIR/report.md."""

from __future__ import annotations

import argparse
from pathlib import Path

from fovguard.common.calibration import load_checked
from fovguard.common.config import load_config
from fovguard.deploy.arguments import add_calibration_argument
from fovguard.deploy.experiments.arguments import add_experiment_arguments
from fovguard.deploy.outputs import out_dir

NAME = "report"
HELP = "run the paper's experiments through `fovguard launch` (lockstep) and write DIR/report.md with figures"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_experiment_arguments(p, "output directory", "short stages and reduced grids (for CI)", "the stage lengths")
    add_calibration_argument(p)


def run(args: argparse.Namespace) -> int:
    from fovguard.agents.perception.model_io import load_model, settings_from_config
    from fovguard.deploy.experiments.report import make_report

    cfg = load_config(args.config)
    load_model(args.model, settings_from_config(cfg))  # refused here, not by the first run
    if args.calibration:
        load_checked(args.calibration, cfg, args.model)  # likewise
    from fovguard.deploy.experiments.executor import make_executor

    out = out_dir(args.out)
    executor = make_executor(args.address, args.workers or 1)  # runs one at a time here unless --workers
    try:
        path = make_report(out, Path(args.model), args.quick, args.reuse, args.config, args.calibration, executor)
    finally:
        executor.close()
    print(f"wrote {path}")
    return 0
