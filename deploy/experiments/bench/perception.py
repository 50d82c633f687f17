"""`fovguard bench perception`: per-frame latency of the learned estimator on one thread.

Frames of a rendered drive (oval world, leader in and out of view) are rendered first, then
the estimator runs over them twice (warm-up, timed); rendering is not timed. Prints median
and p99 milliseconds of the bearing MLP, the tracker (CSRT update, detection and
re-initialisation), the depth step and the whole estimate() call on one thread, back to back
at perception.mlp_precision. Side by side in the same run:
- `paced_total_ms`: the whole call with the frames spaced at the camera rate, as a robot gets
  them (between two frames the host's caches lose the MLP's weights, so this is the figure the
  loop sees);
- `paced_awake_total_ms`: the same while the process holds the CPU latency request a robot
  process makes on the real-time clock (deploy.cpu_latency; `cpu_latency` says whether it was held);
- `mlp_ms_by_precision`: the MLP alone at fp32, int8 and int4, back to back and paced;
- `total_concurrent_tracker_ms`: the tracker on its own thread (perception.concurrent_tracker,
  for a robot process with a spare core).
"""

from __future__ import annotations

import argparse
import time
from typing import get_args

from fovguard.common.config import WORLDS, ConfigError
from fovguard.common.stats import percentiles
from fovguard.deploy.cpu_latency import realtime_cpu_latency

HELP = "per-frame milliseconds of the learned estimator (MLP, tracker, depth, total) on one thread"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", default="models/oval.pt", help="model file from `fovguard train`")
    p.add_argument("--frames", type=int, default=300, help="rendered frames to time")
    p.add_argument("--env", default="oval", choices=WORLDS)
    p.add_argument("--config", default=None, help="TOML config (defaults: the paper's values)")


def _stats(ms: list[float]) -> dict:
    q = percentiles(ms, digits=3)
    return {"median": q["p50"], "p99": q["p99"]}


def _spaced(frames: list, period_s: float):
    """Yield the frames one every period_s seconds of wall time (0: back to back)."""
    due = time.perf_counter()
    for f in frames:
        due += period_s
        wait = due - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        yield f


def _timed_ms(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return 1e3 * (time.perf_counter() - t0)


def run(args: argparse.Namespace) -> dict:
    import torch

    from fovguard.agents.perception.bearing import BearingEstimator
    from fovguard.agents.perception.estimate import TIMED_PARTS
    from fovguard.agents.perception.estimator import LearnedEstimator
    from fovguard.common.config import MlpPrecision, load_config
    from fovguard.common.geometry import follower_pose_for
    from fovguard.deploy.experiments.drive import DriveSpec, drive_states
    from fovguard.sim.world import World

    if args.frames < 10:
        raise ConfigError("--frames must be at least 10")
    cfg = load_config(args.config)

    def estimator(concurrent: bool) -> LearnedEstimator:
        c = cfg.model_copy(update={"perception": cfg.perception.model_copy(update={"concurrent_tracker": concurrent})})
        return LearnedEstimator(args.model, c, torch_threads=1)  # one torch and one OpenCV thread

    def timed(est: LearnedEstimator, period_s: float = 0.0) -> list:
        for rgb, depth in frames[:20]:  # warm-up
            est.estimate(rgb, depth)
        est.reset()
        return [est.estimate(rgb, depth) for rgb, depth in _spaced(frames, period_s)]

    spec = DriveSpec(n_frames=args.frames, seed=3)
    frames = []
    with World(args.env, cfg, 2) as world:
        for k, state in enumerate(drive_states(spec)):
            leader = world.route.pose_at(spec.leader_speed_mps * k * spec.dt_s)
            world.set_poses([leader, follower_pose_for(leader, state, cfg.controller.d_m)])
            f = world.render(1)
            frames.append((f.rgb, f.depth))
    est = estimator(False)
    runs = timed(est)
    t = {k: [e.timings_ms[k] for e in runs] for k in TIMED_PARTS}
    in_view = sum(e.in_view for e in runs)
    concurrent = estimator(True)
    concurrent_ms = [e.timings_ms["total"] for e in timed(concurrent)]
    concurrent.close()
    paced_ms = [e.timings_ms["total"] for e in timed(est, 1.0 / cfg.camera.rate_hz)]
    with realtime_cpu_latency(cfg.runtime, "fovguard bench perception") as cpu_latency:
        awake_ms = [e.timings_ms["total"] for e in timed(est, 1.0 / cfg.camera.rate_hz)]
    by_precision = {}
    for precision in get_args(MlpPrecision):
        mlp = BearingEstimator(est.bearing_model, est.classes, precision=precision, mlp_size=est.bearing.mlp_size)
        for rgb, _ in frames[:20]:
            mlp.read(rgb)
        by_precision[precision] = {
            name: _stats([_timed_ms(mlp.read, rgb) for rgb, _ in _spaced(frames, period)])
            for name, period in (("back_to_back", 0.0), ("paced", 1.0 / cfg.camera.rate_hz))
        }
    return {
        "mlp_ms": _stats(t["mlp"]),
        "tracker_ms": _stats(t["tracker"]),
        "depth_ms": _stats(t["depth"]),
        "total_ms": _stats(t["total"]),
        "paced_total_ms": _stats(paced_ms),
        "paced_awake_total_ms": _stats(awake_ms),
        "cpu_latency": {"requested_us": cfg.runtime.cpu_latency_us, "status": cpu_latency},
        "mlp_ms_by_precision": by_precision,
        "total_concurrent_tracker_ms": _stats(concurrent_ms),
        "precision": cfg.perception.mlp_precision,
        "camera_rate_hz": cfg.camera.rate_hz,
        "frames": len(frames),
        "in_view_frames": int(in_view),
        "resolution": [cfg.camera.width_px, cfg.camera.height_px],
        "torch_threads": torch.get_num_threads(),
    }
