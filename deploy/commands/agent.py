"""`fovguard agent`: one robot process of the run the config describes (robot 0 leads, robot i follows i - 1)."""

from __future__ import annotations

import argparse

from fovguard.common.config import ConfigError
from fovguard.deploy.arguments import (
    add_calibration_argument,
    add_config_arguments,
    add_run_arguments,
    config_from_args,
)

NAME = "agent"
HELP = "run one robot process: perception, formation controller, CBF filter over the bus"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--id", type=int, required=True, help="this robot's index in the chain (0 = leader; robot i "
                   "follows robot i - 1)")
    p.add_argument("--leader", type=int, help="the robot this one follows: must be ID - 1 (kept for old scripts)")
    add_run_arguments(p, only=("robots", "controller", "estimator", "model", "lockstep"))
    add_calibration_argument(p)
    add_config_arguments(p)


def run(args: argparse.Namespace) -> int:
    if args.id < 0:
        raise ConfigError(f"--id must be >= 0, got {args.id}")
    if args.leader is not None and args.leader != args.id - 1:
        raise ConfigError(f"--leader must be {args.id - 1} for robot {args.id}: robot i follows robot i - 1")
    if args.listen:
        raise ConfigError("--listen is the simulator's: a robot only connects (--connect its hub or router)")
    cfg = config_from_args(args)
    if args.id >= cfg.run.robots:
        raise ConfigError(f"--id {args.id} is not a robot of a chain of {cfg.run.robots} (run.robots)")
    from fovguard.deploy.nodes import run_agent  # the robot's code: only for this command

    return run_agent(cfg, args.id, args.rerun)
