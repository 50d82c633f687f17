"""`fovguard bench render`: camera frames per second and labelled dataset images per second.

Frame rates: robot 1's camera in world --env, the robots driving along the route, rendered in
interleaved blocks at 88x88, at the dataset (MLP) resolution and at the camera's native
resolution so that machine noise hits all alike; medians over blocks. The dataset rate is one
real `fovguard dataset` generation (all workers, start-up included) into a temporary folder;
on a shared machine its wall-clock rate depends on the other jobs, so the workers' CPU time is
reported too (images per CPU second, and the 28,000-image time it implies on idle cores).
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time

import numpy as np

from fovguard.common.config import WORLDS, ConfigError, load_config
from fovguard.common.geometry import Pose

HELP = "frames/s of one camera at 88x88 and native resolution, and labelled dataset images/s"
BLOCK = 20


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--env", choices=WORLDS, default="oval")
    p.add_argument("--frames", type=int, default=300, help="frames per resolution")
    p.add_argument("--dataset-n", type=int, default=4000, help="images of the dataset run (0 skips it)")
    p.add_argument("--workers", type=int, default=None, help="dataset workers (default: all cores)")
    p.add_argument("--config", help="TOML config file (defaults when omitted)")


def _frame_rates(env: str, cfg, frames: int, sizes: dict[str, tuple[int, int]]) -> dict[str, float]:
    from fovguard.sim.world import World

    rates: dict[str, list[float]] = {k: [] for k in sizes}
    with World(env, cfg, 2) as world:
        route, d = world.route, cfg.controller.d_m
        for b in range(max(1, frames // BLOCK)):
            for key, (w, h) in sizes.items():
                t0 = time.perf_counter()
                for k in range(BLOCK):
                    s = 0.05 * (b * BLOCK + k)
                    lead = route.pose_at(s + cfg.scenario.initial_spacing_m + d)
                    foll = route.pose_at(s)
                    world.set_poses([lead, Pose(foll.x, foll.y, foll.theta)])
                    world.render(1, w, h)
                rates[key].append(BLOCK / (time.perf_counter() - t0))
    return {k: float(np.median(v)) for k, v in rates.items()}


def run(args: argparse.Namespace) -> dict:
    from fovguard.sim.dataset import generate

    if args.frames < 1 or args.dataset_n < 0:
        raise ConfigError("--frames must be >= 1 and --dataset-n >= 0")
    cfg = load_config(args.config)
    cam = cfg.camera
    load_before = os.getloadavg()[0]
    sizes = {"88": (88, 88), "mlp": (cam.mlp_width_px, cam.mlp_height_px), "native": (cam.width_px, cam.height_px)}
    fps = _frame_rates(args.env, cfg, args.frames, sizes)
    out = {
        "env": args.env,
        "fps_88": round(fps["88"], 1),
        "fps_native": round(fps["native"], 1),
        "native_resolution": [cam.width_px, cam.height_px],
        "fps_dataset_resolution": round(fps["mlp"], 1),
        "dataset_resolution": [cam.mlp_width_px, cam.mlp_height_px],
        "frames_per_resolution": BLOCK * max(1, args.frames // BLOCK),
    }
    out["dataset_images_per_s"] = None  # null when skipped (--dataset-n 0)
    if args.dataset_n:
        with tempfile.TemporaryDirectory(prefix="fovguard-bench-") as tmp:
            ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            meta = generate(args.env, args.dataset_n, "train", 0, tmp, cfg, workers=args.workers)
            seconds = time.perf_counter() - t0
            ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
        out.update({
            "dataset_images_per_s": round(args.dataset_n / seconds, 1),
            "dataset_n": args.dataset_n,
            "dataset_seconds": round(seconds, 2),
            "dataset_workers": meta["workers"],
            "projected_28000_s": round(28000 / (args.dataset_n / seconds), 1),
            # Load-independent view: worker CPU seconds (start-up included); on W idle cores
            # 28,000 images need about 28000 * cpu_per_image / W seconds.
            "dataset_worker_cpu_s": round(cpu, 2),
            "dataset_images_per_cpu_s": round(args.dataset_n / cpu, 1),
            "projected_28000_s_on_idle_cores": round(28000 * cpu / args.dataset_n / meta["workers"], 1),
        })
    out["load_average_1min_before"] = round(load_before, 2)
    out["cpu_count"] = os.cpu_count()
    return out
