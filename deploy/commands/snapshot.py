"""`fovguard snapshot`: a bird's-eye PNG and a follower's-view PNG of a world (the paper's
environment figure). The robots stand in their initial chain on the world's route."""

from __future__ import annotations

import argparse
import math

import cv2
import numpy as np

from fovguard.common.config import WORLDS, ConfigError, load_config
from fovguard.common.image import to_model_input
from fovguard.common.labels import BearingClasses
from fovguard.deploy.outputs import out_dir

NAME = "snapshot"
HELP = "write a bird's-eye PNG and a follower's-view PNG of a world"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--env", required=True, choices=WORLDS)
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--robots", type=int, default=3, help="robots in the chain (default 3)")
    p.add_argument("--config", help="TOML config file (defaults when omitted)")


def _caption(img: np.ndarray, text: str) -> np.ndarray:
    bar = np.full((28, img.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, text, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([img, bar])


def run(args: argparse.Namespace) -> int:
    if args.robots < 2:
        raise ConfigError(f"--robots must be at least 2 (a leader and a follower), got {args.robots}")
    cfg = load_config(args.config)
    out = out_dir(args.out)
    from fovguard.sim.truth import frame_truth  # pybullet, which prints its banner on import: after the checks
    from fovguard.sim.world import World

    classes = BearingClasses.from_config(cfg.camera, cfg.estimator)
    cam = cfg.camera
    with World(args.env, cfg, args.robots) as world:
        r = world.route
        margin = 9.0 if args.env == "outdoor" else 4.5  # show the houses / the grandstand
        half = r.straight_m / 2 + r.radius_m + margin
        top = world.render_birdseye(1200, int(1200 * (r.radius_m + margin) / half), half)
        ps = world.poses()
        mid = ((ps[0].x + ps[-1].x) / 2, (ps[0].y + ps[-1].y) / 2)
        zoom = world.render_birdseye(360, 180, 0.5 * math.hypot(ps[0].x - ps[-1].x, ps[0].y - ps[-1].y) + 0.6, mid)
        top[8:188, 8:368] = zoom  # inset: the chain close up
        cv2.rectangle(top, (7, 7), (368, 188), (255, 255, 255), 2)
        native = world.render(1).rgb
        truth = frame_truth(world, classes)
        mlp_in = to_model_input(world.render(1, cam.mlp_width_px, cam.mlp_height_px).rgb, cfg.estimator.image_size_px)
    st, box = truth.pairs[1], truth.boxes[1]
    k = max(1, round(480 / native.shape[0]))  # pixels shown as k x k blocks, about 480 px tall
    view = cv2.resize(native, (k * native.shape[1], k * native.shape[0]), interpolation=cv2.INTER_NEAREST)
    if box is not None:
        x0, y0, x1, y1 = (k * v for v in box)
        cv2.rectangle(view, (x0, y0), (x1 - 1, y1 - 1), (0, 255, 0), 1)
    side = cv2.resize(mlp_in, (view.shape[0], view.shape[0]), interpolation=cv2.INTER_NEAREST)
    panel = np.hstack([view, np.full((view.shape[0], 8, 3), 255, np.uint8), side])
    panel = _caption(panel, f"{args.env}: robot 1 camera {native.shape[1]}x{native.shape[0]} (green: leader box, truth)"
                            f" | MLP input 88x88 | L={st.L:.2f} m phi={st.phi:+.3f} rad class {truth.labels[1]}")
    top = _caption(top, f"{args.env}: bird's-eye view, {args.robots} robots on the route "
                        "(robot 0 leads; inset: close-up)")
    paths = [out / f"{args.env}_birdseye.png", out / f"{args.env}_follower_view.png"]
    for path, img in zip(paths, (top, panel)):
        cv2.imwrite(str(path), img[:, :, ::-1])
        print(f"wrote {path}")
    return 0
