"""`fovguard sim`: the simulator process of a distributed run (listens for the robots)."""

from __future__ import annotations

import argparse

from common.messages import MAX_ROBOTS
from deploy.nodes import run_sim
from deploy.run_config import add_config_arguments, config_from_args

NAME = "sim"
HELP = "run the simulator process: publish camera frames, odometry and truth, apply cmd_vel"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", type=int, default=3, help=f"robots in the world, leader included (1..{MAX_ROBOTS})")
    p.add_argument("--env", choices=("oval", "outdoor"), default="oval")
    p.add_argument("--duration", type=float, help="simulated seconds (default: the stage schedule)")
    p.add_argument("--lockstep", action="store_true", help="each camera tick waits for every robot's command")
    p.add_argument("--camera-seed", type=int, default=0, help="seed of the camera noise")
    add_config_arguments(p)


def run(args: argparse.Namespace) -> int:
    from deploy.cli import UsageError

    if not 1 <= args.robots <= MAX_ROBOTS:
        raise UsageError(f"--robots must be in 1..{MAX_ROBOTS}, got {args.robots}")
    cfg = config_from_args(args, {"runtime.clock": "lockstep"} if args.lockstep else None)
    duration = args.duration if args.duration is not None else cfg.scenario.duration_s
    if not duration > 0:
        raise UsageError("--duration must be positive")
    return run_sim(cfg, args.env, args.robots, duration, args.rerun, args.camera_seed)
