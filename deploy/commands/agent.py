"""`fovguard agent`: one robot process (leader without --leader, follower with it)."""

from __future__ import annotations

import argparse

from deploy.run_config import add_calibration_argument, add_config_arguments, calibration_overrides, config_from_args

NAME = "agent"
HELP = "run one robot process: perception, formation controller, CBF filter over the bus"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--id", type=int, required=True, help="this robot's index in the chain (0 = leader)")
    p.add_argument("--leader", type=int, help="index of the robot this one follows (omit for robot 0)")
    p.add_argument("--controller", choices=("cbf", "baseline"), default="cbf")
    p.add_argument("--estimator", choices=("learned", "oracle"), default="learned")
    p.add_argument("--model", help="bearing MLP file for --estimator learned")
    p.add_argument("--lockstep", action="store_true", help="the run uses the lockstep clock")
    add_calibration_argument(p)
    add_config_arguments(p)


def run(args: argparse.Namespace) -> int:
    from agents.node import require_model  # the robot's code: only for this command
    from deploy.cli import UsageError
    from deploy.nodes import run_agent

    if args.id < 0 or (args.leader is not None and (args.leader < 0 or args.leader == args.id)):
        raise UsageError("--id must be >= 0 and --leader another robot's index")
    if args.id > 0 and args.leader is None:
        raise UsageError(f"robot {args.id} needs --leader (only robot 0 drives the route)")
    if args.listen:
        raise UsageError("--listen is the simulator's: a robot only connects (--connect its hub or router)")
    if args.leader is not None:
        require_model(args.estimator, args.model)
    extra = {"runtime.clock": "lockstep"} if args.lockstep else {}
    cfg = config_from_args(args, {**extra, **calibration_overrides(args.calibration)})
    return run_agent(cfg, args.id, args.leader, args.controller, args.estimator, args.model, args.rerun)
