"""Pinhole RGB-D camera at a robot's front point, rendered by pybullet's CPU (tiny) renderer.

The optical centre is at the front point p + d (cos theta, sin theta), mount_height_m above the
ground, looking along the robot heading with the image up = world z. Image convention: row 0 at
the top, column 0 at the image left, which is the positive-bearing side (REP 103, y left). The
horizontal FOV is exactly hfov_rad; the vertical FOV follows from the aspect ratio (square
pixels). Depth is z-depth along the optical axis in metres, NaN outside [D_min, D_max].

The flat ground (z = 0) and the sky are not rasterised (they would cover most pixels and
cost most of the render time): pybullet renders the scenery and robots, and the pixels it leaves
empty are filled exactly: below the horizon by casting the pixel's ray onto the ground plane
(texel lookup in the world's lit ground texture, depth = the hit's z-depth), above it from the
sky panorama (columns: world azimuth 0 to 2 pi counter-clockwise from +x; rows: elevation
SKY_TOP_RAD down to the horizon). Scenery and robots stand on the ground, so nothing the
renderer draws can be behind it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from common.config import CameraConfig
from common.geometry import Pose, front_point

SKY_TOP_RAD = math.radians(45.0)  # elevation of row 0 of a sky panorama (last row: the horizon)
NEAR_M = 0.02  # near clip plane: well below D_min, so too-close leaders still render
FAR_M = 120.0  # far clip plane: beyond every world's sky


@dataclass(frozen=True)
class Lighting:
    """Arguments of the tiny renderer's single directional light."""

    direction: tuple[float, float, float]
    colour: tuple[float, float, float]
    ambient: float
    diffuse: float
    specular: float


@dataclass(frozen=True)
class Backdrop:
    """What fills the pixels the renderer leaves empty (see the module docstring)."""

    ground: np.ndarray  # (N, N, 3) uint8 lit ground texture over [-extent, extent]^2, row 0 at +y
    extent_m: float
    sky: np.ndarray  # (Hs, Ws, 3) uint8 sky panorama


@dataclass(frozen=True)
class RawImage:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 z-depth [m], NaN outside [D_min, D_max]
    seg: np.ndarray  # (H, W) int32 body unique id per pixel, -1 for ground or sky


class PinholeCamera:
    """Intrinsics and extrinsics of the body-fixed camera; width x height pixels."""

    def __init__(self, cam: CameraConfig, d_m: float, width: int, height: int) -> None:
        if width < 8 or height < 8:
            raise ValueError(f"camera resolution {width}x{height} is too small (min 8x8)")
        self.cfg = cam
        self.d = d_m
        self.width = width
        self.height = height
        self.fx = (width / 2.0) / math.tan(cam.hfov_rad / 2.0)  # focal length [px], = fy
        self.vfov_rad = 2.0 * math.atan((height / 2.0) / self.fx)
        left = width / 2.0 - (np.arange(width) + 0.5)  # ray components [px]: forward fx, left, up
        up = height / 2.0 - (np.arange(height) + 0.5)
        self._azimuth = np.broadcast_to(np.arctan2(left, self.fx)[None, :], (height, width))
        self._elevation = np.arctan2(up[:, None], np.hypot(self.fx, left)[None, :])
        # Ground hit of each downward ray, camera-aligned horizontal frame [m]: forward = z-depth.
        down = up < 0
        scale = np.zeros(height)
        scale[down] = cam.mount_height_m / -up[down]
        self._below = np.broadcast_to(down[:, None], (height, width))
        self._fwd = np.broadcast_to((self.fx * scale)[:, None], (height, width))
        self._left = left[None, :] * scale[:, None]
        proj = list(p.computeProjectionMatrixFOV(
            fov=math.degrees(self.vfov_rad), aspect=width / height, nearVal=NEAR_M, farVal=FAR_M
        ))
        # The tiny renderer samples pixel (k, r) at the pixel corner, not its centre: shift the
        # principal point by half a pixel so that pixel k's ray is the one through u = k + 0.5.
        proj[8] += 1.0 / width
        proj[9] += 1.0 / height
        self.projection = tuple(proj)

    def optical_centre(self, pose: Pose) -> tuple[float, float, float]:
        """World position [m] of the optical centre for a robot at `pose`."""
        fx, fy = front_point(pose, self.d)
        return fx, fy, self.cfg.mount_height_m

    def view_matrix(self, pose: Pose) -> tuple[float, ...]:
        eye = self.optical_centre(pose)
        target = (eye[0] + math.cos(pose.theta), eye[1] + math.sin(pose.theta), eye[2])
        return p.computeViewMatrix(eye, target, (0.0, 0.0, 1.0))

    def column_of_bearing(self, phi: float) -> float:
        """Continuous column coordinate (pixel k spans [k, k+1)) of bearing phi [rad], positive left."""
        return self.width / 2.0 - self.fx * math.tan(phi)

    def bearing_of_column(self, u: float) -> float:
        """Bearing [rad] of continuous column coordinate u; the centre of pixel k is u = k + 0.5."""
        return math.atan((self.width / 2.0 - u) / self.fx)

    def linearise(self, buf: np.ndarray) -> np.ndarray:
        """Depth buffer in [0, 1] -> z-depth [m] along the optical axis."""
        return (FAR_M * NEAR_M / (FAR_M - (FAR_M - NEAR_M) * buf)).astype(np.float32)

    def fill_backdrop(self, rgb: np.ndarray, depth: np.ndarray, empty: np.ndarray, pose: Pose,
                      backdrop: Backdrop) -> None:
        """Paint ground and sky into rgb (and the ground's z-depth into depth) where `empty`."""
        ground = empty & self._below
        if ground.any():
            ox, oy, _ = self.optical_centre(pose)
            c, s = math.cos(pose.theta), math.sin(pose.theta)
            fwd, lft = self._fwd[ground], self._left[ground]
            x, y = ox + c * fwd - s * lft, oy + s * fwd + c * lft
            n, e = backdrop.ground.shape[0], backdrop.extent_m
            col = np.clip(((x + e) * (n / (2 * e))).astype(np.int64), 0, n - 1)
            row = np.clip(((e - y) * (n / (2 * e))).astype(np.int64), 0, n - 1)
            rgb[ground] = backdrop.ground[row, col]
            depth[ground] = fwd
        sky = empty & ~self._below
        if sky.any():
            hs, ws = backdrop.sky.shape[:2]
            az = (pose.theta + self._azimuth[sky]) % (2.0 * math.pi)
            col = np.minimum((az * (ws / (2.0 * math.pi))).astype(np.int64), ws - 1)
            frac = np.clip(self._elevation[sky] / SKY_TOP_RAD, 0.0, 1.0)
            row = np.minimum(((1.0 - frac) * hs).astype(np.int64), hs - 1)
            rgb[sky] = backdrop.sky[row, col]
            depth[sky] = np.inf

    def render(self, client: int, pose: Pose, light: Lighting, backdrop: Backdrop,
               rng: np.random.Generator | None = None) -> RawImage:
        """Render RGB, depth and segmentation (-1 = ground or sky) from the camera of a robot at `pose`."""
        _, _, rgba, buf, seg = p.getCameraImage(
            self.width,
            self.height,
            self.view_matrix(pose),
            self.projection,
            lightDirection=light.direction,
            lightColor=light.colour,
            lightAmbientCoeff=light.ambient,
            lightDiffuseCoeff=light.diffuse,
            lightSpecularCoeff=light.specular,
            shadow=0,
            renderer=p.ER_TINY_RENDERER,
            physicsClientId=client,
        )
        rgb = np.asarray(rgba, np.uint8).reshape(self.height, self.width, 4)[:, :, :3]
        depth = self.linearise(np.asarray(buf, np.float32).reshape(self.height, self.width))
        seg = np.asarray(seg, np.int32).reshape(self.height, self.width)
        rgb = np.array(rgb)  # writable copy
        empty = seg < 0
        if empty.any():
            self.fill_backdrop(rgb, depth, empty, pose, backdrop)
        if rng is not None and self.cfg.rgb_noise_std > 0:
            noisy = rgb.astype(np.float32) + rng.normal(0.0, self.cfg.rgb_noise_std, rgb.shape)
            rgb = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        if rng is not None and self.cfg.depth_noise_std_m > 0:
            depth = depth + rng.normal(0.0, self.cfg.depth_noise_std_m, depth.shape).astype(np.float32)
        depth[(depth < self.cfg.depth_min_m) | (depth > self.cfg.depth_max_m)] = np.nan
        return RawImage(rgb=rgb, depth=depth, seg=seg)
