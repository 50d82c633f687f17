"""A pybullet world with a chain of camera-equipped robots, rendered headless on the CPU.

Robot 0 leads robot 1, robot i-1 leads robot i. Robots are moved kinematically: set_poses
(world-frame poses) or step (commands through common.unicycle's actuator clip and exact arc);
there is no physics stepping. Each World owns its own pybullet DIRECT client, so several can
live in one process. Robots feed the bearing MLP with frames rendered at
cfg.camera.mlp_width_px x mlp_height_px (render(i, w, h)), the resolution datasets use.
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterator

import numpy as np
import pybullet as p

from fovguard.common.config import FovguardConfig
from fovguard.common.geometry import Pose
from fovguard.common.mission import OvalRoute, start_poses
from fovguard.common.unicycle import clip_command, integrate_unicycle
from fovguard.sim import plane_guard
from fovguard.sim.camera import Backdrop, Lighting, PinholeCamera, RawImage
from fovguard.sim.robot import build_robot, faces_at, hide, place
from fovguard.sim.worlds import build_world
from fovguard.sim.worlds.scene import Builder, WorldSpec

REFERENCE_PX = 320 * 240
REFERENCE_MIN_PX = 20


def min_visible_px(width: int, height: int) -> int:
    """Visibility rule: the leader is "in view" only with at least this many pixels in the
    segmentation mask: 20 px at 320x240, scaled with the pixel count, never below 3
    (5 px at 160x120, 3 px at 88x88)."""
    return max(3, round(REFERENCE_MIN_PX * width * height / REFERENCE_PX))


def lit_texture(builder: Builder, texture: np.ndarray, light: Lighting) -> np.ndarray:
    """A horizontal texture as the tiny renderer lights it: with one directional light and a
    flat ground every texel gets the same gain per channel, measured once by rendering a
    uniform grey quad (value 200) seen from straight above."""
    grey = 200
    quad = builder.mesh([[-1, -1, -100], [1, -1, -100], [1, 1, -100], [-1, 1, -100]], [0, 1, 2, 0, 2, 3],
                        [[0, 0], [1, 0], [1, 1], [0, 1]], [[0.0, 0.0, 1.0]] * 4,
                        builder.texture(np.full((4, 4, 3), grey, np.uint8)))
    view = p.computeViewMatrix((0.0, 0.0, -99.5), (0.0, 0.0, -100.0), (0.0, 1.0, 0.0))
    proj = p.computeProjectionMatrixFOV(30.0, 1.0, 0.1, 2.0)
    _, _, rgba, _, seg = p.getCameraImage(
        8, 8, view, proj, lightDirection=light.direction, lightColor=light.colour,
        lightAmbientCoeff=light.ambient, lightDiffuseCoeff=light.diffuse, lightSpecularCoeff=light.specular,
        shadow=0, renderer=p.ER_TINY_RENDERER, physicsClientId=builder.client,
    )
    p.removeBody(quad, physicsClientId=builder.client)
    seg = np.asarray(seg).reshape(8, 8)
    if not (seg == quad).all():
        raise RuntimeError("ground lighting calibration: the calibration quad does not fill the view")
    gain = np.asarray(rgba, np.float32).reshape(8, 8, 4)[:, :, :3].reshape(-1, 3).mean(axis=0) / grey
    return np.minimum(np.floor(texture.astype(np.float32) * gain + 1e-3), 255).astype(np.uint8)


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
        self._static_faces = self._builder.vertical_faces()  # for sim.plane_guard
        self.plane_shifts = 0  # renders whose eye sim.plane_guard moved off a face's plane
        ground = lit_texture(self._builder, self.spec.ground, self.spec.light)
        self.backdrop = Backdrop(ground=ground, extent_m=self.spec.extent_m, sky=self.spec.sky)
        self.width = width or cfg.camera.width_px
        self.height = height or cfg.camera.height_px
        self._cameras: dict[tuple[int, int], PinholeCamera] = {}
        self.camera = self.camera_at(self.width, self.height)
        self.bodies = [build_robot(self.client) for _ in range(n_robots)]
        self.rng = np.random.default_rng(seed)
        self.stamp = 0.0
        self._last: list[RawImage | None] = [None] * n_robots
        self._fresh = [False] * n_robots  # last frame of robot i shows the current poses
        self._poses: list[Pose] = []
        self.set_poses(start_poses(cfg, self.route, n_robots))

    def reseed(self, seed: int) -> None:
        """Restart the camera noise stream from `seed` (a drive then renders alike wherever it runs)."""
        self.rng = np.random.default_rng(seed)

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
        self._fresh = [False] * self.n_robots
        if stamp is not None:
            self.stamp = float(stamp)

    def poses(self) -> list[Pose]:
        return list(self._poses)

    def step(self, commands: list[np.ndarray], dt: float) -> list[np.ndarray]:
        """Drive every robot for dt [s] with its body-frame command [v m/s, omega rad/s], clipped
        to the actuator box; advances the stamp. Returns the commands actually executed."""
        if len(commands) != self.n_robots:
            raise ValueError(f"expected {self.n_robots} commands, got {len(commands)}")
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        applied = [clip_command(np.asarray(u, float), self.cfg.actuator) for u in commands]
        if not all(np.isfinite(u).all() for u in applied):
            raise ValueError("commands must be finite")
        self.set_poses([integrate_unicycle(ps, u, dt) for ps, u in zip(self._poses, applied)], self.stamp + dt)
        return applied

    def _check(self, i: int) -> None:
        if not 0 <= i < self.n_robots:
            raise IndexError(f"robot index {i} outside 0..{self.n_robots - 1}")

    def render_raw(self, i: int, width: int | None = None, height: int | None = None,
                   noise: bool = True) -> RawImage:
        """RGB, depth and segmentation mask of robot i's camera (truth: the mask is not a sensor)."""
        self._check(i)
        cam = self.camera_at(width or self.width, height or self.height)
        pose = self._poses[i]
        # A face in the camera plane makes the tiny renderer loop for ever (sim.plane_guard):
        # the robot's own body (its front face holds the camera) is moved behind the camera
        # while rendering, and the eye is moved off the plane of any other face lying in it.
        faces = np.concatenate([self._static_faces, faces_at(self._poses[:i] + self._poses[i + 1:])])
        ox, oy, _ = cam.optical_centre(pose)
        shift = plane_guard.eye_shift(faces, (ox, oy), pose.theta)
        self.plane_shifts += int(shift != 0.0)
        hide(self.client, self.bodies[i], pose)
        try:
            raw = cam.render(self.client, pose, self.spec.light, self.backdrop, self.rng if noise else None, shift)
        finally:
            place(self.client, self.bodies[i], self._poses[i])
        self._last[i] = raw
        self._fresh[i] = True
        return raw

    def rendered(self, i: int) -> bool:
        """True when robot i's last rendered frame was taken at the current poses."""
        self._check(i)
        return self._fresh[i]

    def render(self, i: int, width: int | None = None, height: int | None = None) -> CameraFrame:
        """Camera frame of robot i (body-fixed, at its front point, facing theta)."""
        raw = self.render_raw(i, width, height)
        return CameraFrame(rgb=raw.rgb, depth=raw.depth, stamp=self.stamp)

    @contextmanager
    def rasterised_ground(self) -> Iterator[int]:
        """Temporarily add the ground as pybullet geometry (body id yielded): for views other
        than the robot cameras, and to check the composited ground against the rasteriser."""
        body = self._builder.ground(self.spec.extent_m, self.spec.ground)
        try:
            yield body
        finally:
            p.removeBody(body, physicsClientId=self.client)

    def render_birdseye(self, width: int, height: int, half_width_m: float,
                        centre: tuple[float, float] | None = None) -> np.ndarray:
        """(H, W, 3) uint8 top-down view centred on `centre` (default: the route's centre), image
        up = world +y, spanning 2 * half_width_m metres across (a perspective camera high above;
        for figures)."""
        cx, cy = centre if centre is not None else (self.route.cx, self.route.cy)
        z = min(30.0, 0.9 * self.spec.extent_m, 4.0 * half_width_m)
        fov_h = 2.0 * math.atan(half_width_m / z)
        fov_v = 2.0 * math.atan(math.tan(fov_h / 2) * height / width)
        view = p.computeViewMatrix((cx, cy, z), (cx, cy, 0.0), (0.0, 1.0, 0.0))
        proj = p.computeProjectionMatrixFOV(math.degrees(fov_v), width / height, 1.0, 2.0 * z)
        lt = self.spec.light
        with self.rasterised_ground():
            _, _, rgba, _, _ = p.getCameraImage(
                width, height, view, proj, lightDirection=lt.direction, lightColor=lt.colour,
                lightAmbientCoeff=lt.ambient, lightDiffuseCoeff=lt.diffuse, lightSpecularCoeff=lt.specular,
                shadow=0, renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=self.client,
            )
        return np.ascontiguousarray(np.asarray(rgba, np.uint8).reshape(height, width, 4)[:, :, :3])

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
