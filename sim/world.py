"""A pybullet world with a chain of camera-equipped robots, rendered headless on the CPU.

Robot 0 leads robot 1, robot i-1 leads robot i. Robots are moved kinematically with set_poses
(world frame poses, e.g. from sim.unicycle.integrate_unicycle); there is no physics stepping.
Each World owns its own pybullet DIRECT client, so several can live in one process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from common.config import FovguardConfig
from common.geometry import Pose
from sim.camera import PinholeCamera, RawImage
from sim.robot import build_robot, place
from sim.scenario import OvalRoute, initial_chain
from sim.worlds import build_world
from sim.worlds.scene import Builder, WorldSpec

REFERENCE_PX = 320 * 240
REFERENCE_MIN_PX = 20


def min_visible_px(width: int, height: int) -> int:
    """Visibility rule: the leader is "in view" only with at least this many pixels in the
    segmentation mask: 20 px at 320x240, scaled with the pixel count, never below 3
    (5 px at 160x120, 3 px at 88x88)."""
    return max(3, round(REFERENCE_MIN_PX * width * height / REFERENCE_PX))


@dataclass
class CameraFrame:
    rgb: np.ndarray  # (H, W, 3) uint8, row 0 top, column 0 = image left = positive bearing side
    depth: np.ndarray  # (H, W) float32 z-depth along the optical axis [m], NaN outside [D_min, D_max]
    stamp: float  # simulation time [s]


class World:
    """World `env` ("oval" or "outdoor") with n_robots Rosbot-like robots.

    width x height is the default camera resolution (cfg.camera.width_px x height_px when None);
    render can ask for another one. seed drives the camera noise only (the scenery is fixed).
    """

    def __init__(self, env: str, cfg: FovguardConfig, n_robots: int, width: int | None = None,
                 height: int | None = None, seed: int = 0) -> None:
        if n_robots < 1:
            raise ValueError(f"n_robots must be at least 1, got {n_robots}")
        self.cfg = cfg
        self.client = p.connect(p.DIRECT)
        self._builder = Builder(self.client)
        try:
            self.spec: WorldSpec = build_world(env, self._builder, cfg)
        except Exception:
            self.close()
            raise
        self.env = env
        self.route: OvalRoute = self.spec.route
        self.width = width or cfg.camera.width_px
        self.height = height or cfg.camera.height_px
        self._cameras: dict[tuple[int, int], PinholeCamera] = {}
        self.camera = self.camera_at(self.width, self.height)
        self.bodies = [build_robot(self.client) for _ in range(n_robots)]
        self.rng = np.random.default_rng(seed)
        self.stamp = 0.0
        self._last: list[RawImage | None] = [None] * n_robots
        self._poses: list[Pose] = []
        self.set_poses(initial_chain(self.route, n_robots, cfg.scenario.initial_spacing_m, cfg.controller.d_m))

    @property
    def n_robots(self) -> int:
        return len(self.bodies)

    def camera_at(self, width: int, height: int) -> PinholeCamera:
        """The robots' camera model at a given resolution (cached)."""
        key = (width, height)
        if key not in self._cameras:
            self._cameras[key] = PinholeCamera(self.cfg.camera, self.cfg.controller.d_m, width, height)
        return self._cameras[key]

    def set_poses(self, poses: list[Pose], stamp: float | None = None) -> None:
        """Move every robot to its world-frame pose; optionally set the simulation time [s]."""
        if len(poses) != self.n_robots:
            raise ValueError(f"expected {self.n_robots} poses, got {len(poses)}")
        for k, ps in enumerate(poses):
            if not all(math.isfinite(v) for v in ps):
                raise ValueError(f"pose of robot {k} is not finite: {tuple(ps)}")
        self._poses = [Pose(float(ps.x), float(ps.y), float(ps.theta)) for ps in poses]
        for body, ps in zip(self.bodies, self._poses):
            place(self.client, body, ps)
        if stamp is not None:
            self.stamp = float(stamp)

    def poses(self) -> list[Pose]:
        return list(self._poses)

    def _check(self, i: int) -> None:
        if not 0 <= i < self.n_robots:
            raise IndexError(f"robot index {i} outside 0..{self.n_robots - 1}")

    def render_raw(self, i: int, width: int | None = None, height: int | None = None,
                   noise: bool = True) -> RawImage:
        """RGB, depth and segmentation mask of robot i's camera (truth: the mask is not a sensor)."""
        self._check(i)
        cam = self.camera_at(width or self.width, height or self.height)
        raw = cam.render(self.client, self._poses[i], self.spec.light, self.rng if noise else None)
        self._last[i] = raw
        return raw

    def render(self, i: int, width: int | None = None, height: int | None = None) -> CameraFrame:
        """Camera frame of robot i (body-fixed, at its front point, facing theta)."""
        raw = self.render_raw(i, width, height)
        return CameraFrame(rgb=raw.rgb, depth=raw.depth, stamp=self.stamp)

    def leader_pixels(self, i: int) -> int:
        """Number of pixels of robot i-1 in robot i's last rendered frame (0 for robot 0)."""
        self._check(i)
        raw = self._last[i]
        if i == 0 or raw is None:
            return 0
        return int(np.count_nonzero(raw.seg == self.bodies[i - 1]))

    def leader_box(self, i: int) -> tuple[int, int, int, int] | None:
        """(x0, y0, x1, y1) pixel box (inclusive-exclusive) of robot i-1 in robot i's last
        rendered frame, from the segmentation mask; None when it has fewer pixels than the
        visibility rule (min_visible_px). Ground truth only."""
        self._check(i)
        raw = self._last[i]
        if i == 0 or raw is None:
            return None
        mask = raw.seg == self.bodies[i - 1]
        if np.count_nonzero(mask) < min_visible_px(raw.seg.shape[1], raw.seg.shape[0]):
            return None
        cols = np.flatnonzero(mask.any(axis=0))
        rows = np.flatnonzero(mask.any(axis=1))
        return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1

    def close(self) -> None:
        if self.client is not None and self.client >= 0:
            try:
                p.disconnect(physicsClientId=self.client)
            except p.error:
                pass
            self.client = -1
        self._builder.close()

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
