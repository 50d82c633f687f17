"""`fovguard sim`: the simulator process of a distributed run (listens for the robots)."""

from __future__ import annotations

import argparse

from fovguard.deploy.arguments import add_config_arguments, add_run_arguments, config_from_args

NAME = "sim"
HELP = "run the simulator process of the run the config describes: camera frames, odometry and truth out, cmd_vel in"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_run_arguments(p, only=("robots", "env", "duration_s", "camera_seed", "lockstep"))
    add_config_arguments(p)


def run(args: argparse.Namespace) -> int:
    from fovguard.deploy.nodes import run_sim

    return run_sim(config_from_args(args), args.rerun)
