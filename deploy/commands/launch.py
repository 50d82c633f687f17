"""`fovguard launch`: a local distributed run (one simulator and N robot processes over Zenoh)."""

from __future__ import annotations

import argparse
import json
import sys

from common.messages import MAX_ROBOTS
from deploy.errors import UsageError
from deploy.launch import launch
from deploy.processes import RunFailed
from deploy.run_config import add_calibration_argument, add_config_arguments

NAME = "launch"
HELP = "run the simulator and N robot processes locally; write DIR/metrics.json, pairs.png, run.rrd"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", type=int, default=3, help=f"chain length, leader included (2..{MAX_ROBOTS})")
    p.add_argument("--env", choices=("oval", "outdoor"), default="oval")
    p.add_argument("--controller", choices=("cbf", "baseline"), default="cbf")
    p.add_argument("--estimator", choices=("learned", "oracle"), default="learned")
    p.add_argument("--model", help="bearing MLP file for --estimator learned")
    p.add_argument("--duration", type=float, help="simulated seconds (default: the stage schedule)")
    p.add_argument("--drop", type=float, help="drop probability of every leader-to-follower state link")
    p.add_argument("--latency-ms", type=float, help="latency of every leader-to-follower state link [ms]")
    p.add_argument("--jitter-ms", type=float, help="jitter (uniform +-) of every state link [ms]")
    p.add_argument("--lockstep", action="store_true", help="deterministic lockstep clock instead of real time")
    p.add_argument("--camera-seed", type=int, default=0, help="seed of the simulator's camera noise")
    p.add_argument("--port", type=int, help="loopback port of the simulator's endpoint (default: a free one)")
    p.add_argument("--no-rrd", action="store_true", help="do not record run.rrd")
    p.add_argument("--out", required=True, help="output directory")
    add_calibration_argument(p)
    add_config_arguments(p)


def run(args: argparse.Namespace) -> int:
    if args.robots > MAX_ROBOTS:
        raise UsageError(f"--robots must be at most {MAX_ROBOTS} (the poses a Truth message holds), got {args.robots}")
    try:
        m = launch(args)
    except RunFailed as err:
        print(f"fovguard launch: {err}", file=sys.stderr)
        return 1
    pairs = [{"follower": p["follower"], "fov_violation_steps": p["fov_violation_steps"]} for p in m["pairs"]]
    print(json.dumps({"out": args.out, "completed": m["completed"], "pairs": pairs, "links": m["links"],
                      "e2e_ms": m["e2e_ms"], "realtime_factor": m["realtime_factor"],
                      "skipped_frames": m["skipped_frames"]}))
    if m["interrupted"]:
        return 130
    return 0 if m["completed"] else 1
