"""`fovguard bench perception`: per-frame latency of the learned estimator on one thread.

Frames of a rendered drive (oval world, leader in and out of view) are rendered first, then
the estimator runs over them twice (warm-up, timed); rendering is not timed. Prints median
and p99 milliseconds of the bearing MLP, the tracker (CSRT update, detection and
re-initialisation), the depth step and the whole estimate() call, and, side by side in the
same run, the MLP with float32 weights instead of int8.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from deploy.cli import UsageError

HELP = "per-frame milliseconds of the learned estimator (MLP, tracker, depth, total) on one thread"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", default="models/oval.pt", help="model file from `fovguard train`")
    p.add_argument("--frames", type=int, default=300, help="rendered frames to time")
    p.add_argument("--env", default="oval", choices=("oval", "outdoor"))
    p.add_argument("--config", default=None, help="TOML config (defaults: the paper's values)")


def _stats(ms: list[float]) -> dict:
    a = np.asarray(ms)
    return {"median": round(float(np.median(a)), 3), "p99": round(float(np.percentile(a, 99)), 3)}


def run(args: argparse.Namespace) -> dict:
    import torch

    from agents.perception.bearing import BearingEstimator
    from agents.perception.drive import DriveSpec, drive_states
    from agents.perception.estimator import LearnedEstimator
    from common.config import load_config
    from common.geometry import follower_pose_for
    from sim.world import World

    if args.frames < 10:
        raise UsageError("--frames must be at least 10")
    cfg = load_config(args.config)
    est = LearnedEstimator(args.model, cfg, torch_threads=1)  # one thread: torch and OpenCV
    spec = DriveSpec(n_frames=args.frames, seed=3)
    frames = []
    with World(args.env, cfg, 2) as world:
        for k, state in enumerate(drive_states(spec)):
            leader = world.route.pose_at(spec.leader_speed_mps * k * spec.dt_s)
            world.set_poses([leader, follower_pose_for(leader, state, cfg.controller.d_m)])
            f = world.render(1)
            frames.append((f.rgb, f.depth))
    for rgb, depth in frames[:20]:
        est.estimate(rgb, depth)
    est.reset()
    t = {"mlp": [], "tracker": [], "depth": [], "total": []}
    in_view = 0
    for rgb, depth in frames:
        e = est.estimate(rgb, depth)
        in_view += e.in_view
        for k in t:
            t[k].append(e.timings_ms[k])
    fp32 = BearingEstimator(est.bearing_model, est.classes, int8=False, mlp_size=est.bearing.mlp_size)
    fp32_ms = []
    for rgb, _ in frames:
        t0 = time.perf_counter()
        fp32.read(rgb)
        fp32_ms.append(1e3 * (time.perf_counter() - t0))
    return {
        "mlp_ms": _stats(t["mlp"]),
        "tracker_ms": _stats(t["tracker"]),
        "depth_ms": _stats(t["depth"]),
        "total_ms": _stats(t["total"]),
        "mlp_fp32_ms": _stats(fp32_ms),
        "int8": cfg.perception.int8_inference,
        "frames": len(frames),
        "in_view_frames": int(in_view),
        "resolution": [cfg.camera.width_px, cfg.camera.height_px],
        "torch_threads": torch.get_num_threads(),
    }
