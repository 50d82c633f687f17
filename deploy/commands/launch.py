"""`fovguard launch`: a local distributed run (one simulator and N robot processes over Zenoh)."""

from __future__ import annotations

import argparse
import json

from fovguard.deploy.launch import add_launch_arguments, launch

NAME = "launch"
HELP = "run the simulator and N robot processes locally; write DIR/metrics.json, pairs.png, run.rrd"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_launch_arguments(p)


def run(args: argparse.Namespace) -> int:
    m = launch(args)
    pairs = [{"follower": p["follower"], "fov_violation_steps": p["fov_violation_steps"]} for p in m["pairs"]]
    print(json.dumps({"out": args.out, "completed": m["completed"], "pairs": pairs, "links": m["links"],
                      "e2e_ms": m["e2e_ms"], "realtime_factor": m["realtime_factor"],
                      "skipped_frames": m["skipped_frames"]}))
    if m["interrupted"]:
        return 130
    return 0 if m["completed"] else 1
