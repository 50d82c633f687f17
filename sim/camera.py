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
from functools import cached_property

import numpy as np
import pybullet as p

from fovguard.common.config import CameraConfig
from fovguard.common.geometry import Pose, front_point

SKY_TOP_RAD = math.radians(45.0)  # elevation of row 0 of a sky panorama (last row: the horizon)
NEAR_M = 0.02  # near clip plane: well below D_min, so too-close leaders still render
FAR_M = 120.0  # far clip plane: beyond every world's scenery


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

    @cached_property
    def ground_rgba32(self) -> np.ndarray:
        """Ground texels packed as one uint32 RGBA word each, flattened (fast gathers)."""
        return _pack_rgba(self.ground).reshape(-1)

    @cached_property
    def sky_rgba32(self) -> np.ndarray:
        return _pack_rgba(self.sky)


def _pack_rgba(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 RGB -> (...) uint32 holding the bytes R, G, B, 255 (the renderer's RGBA)."""
    rgba = np.full(rgb.shape[:-1] + (4,), 255, np.uint8)
    rgba[..., :3] = rgb
    return rgba.view(np.uint32)[..., 0]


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
        # Rows [0, horizon) look up (sky), rows [horizon, H) down (ground).
        self._horizon = int(np.count_nonzero(up > 0))
        self._azimuth = np.arctan2(left, self.fx)  # per column, relative to the heading
        elevation = np.arctan2(up[: self._horizon, None], np.hypot(self.fx, left)[None, :])
        self._sky_frac = np.clip(1.0 - elevation / SKY_TOP_RAD, 0.0, 1.0)  # 0 at SKY_TOP_RAD, 1 at horizon
        # Ground hit of each downward ray in the camera-aligned horizontal frame [m]:
        # forward distance (= z-depth) and leftward offset.
        scale = cam.mount_height_m / -up[self._horizon :]
        self._fwd = np.ascontiguousarray(np.broadcast_to((self.fx * scale)[:, None], (len(scale), width)),
                                         dtype=np.float32)
        self._left = (left[None, :] * scale[:, None]).astype(np.float32)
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

    def view_matrix(self, pose: Pose, shift_m: float = 0.0) -> tuple[float, ...]:
        """pybullet view matrix; shift_m [m] moves the eye along the optical axis (sim.plane_guard)."""
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        ox, oy, oz = self.optical_centre(pose)
        eye = (ox + shift_m * c, oy + shift_m * s, oz)
        return p.computeViewMatrix(eye, (eye[0] + c, eye[1] + s, oz), (0.0, 0.0, 1.0))

    def column_of_bearing(self, phi: float) -> float:
        """Continuous column coordinate (pixel k spans [k, k+1)) of bearing phi [rad], positive left."""
        return self.width / 2.0 - self.fx * math.tan(phi)

    def bearing_of_column(self, u: float) -> float:
        """Bearing [rad] of continuous column coordinate u; the centre of pixel k is u = k + 0.5."""
        return math.atan((self.width / 2.0 - u) / self.fx)

    def linearise(self, buf: np.ndarray) -> np.ndarray:
        """Depth buffer in [0, 1] -> z-depth [m] along the optical axis."""
        return (FAR_M * NEAR_M / (FAR_M - (FAR_M - NEAR_M) * buf)).astype(np.float32)

    def fill_backdrop(self, rgba32: np.ndarray, depth: np.ndarray, empty: np.ndarray, pose: Pose,
                      backdrop: Backdrop) -> None:
        """Paint ground and sky into the (H, W) uint32 RGBA image (and the ground's z-depth into
        depth) where `empty`."""
        h0 = self._horizon
        if empty[h0:].any():
            ox, oy, _ = self.optical_centre(pose)
            c, s = math.cos(pose.theta), math.sin(pose.theta)
            n, e = backdrop.ground.shape[0], backdrop.extent_m
            k = n / (2.0 * e)
            col = ((ox + e + c * self._fwd - s * self._left) * k).astype(np.int32)
            row = ((e - oy - s * self._fwd - c * self._left) * k).astype(np.int32)
            np.clip(col, 0, n - 1, out=col)
            np.clip(row, 0, n - 1, out=row)
            texels = np.take(backdrop.ground_rgba32, row * n + col)
            np.copyto(rgba32[h0:], texels, where=empty[h0:])
            np.copyto(depth[h0:], self._fwd, where=empty[h0:])
        if h0 and empty[:h0].any():
            hs, ws = backdrop.sky.shape[:2]
            az = (pose.theta + self._azimuth) % (2.0 * math.pi)
            col = np.minimum((az * (ws / (2.0 * math.pi))).astype(np.int32), ws - 1)
            row = np.minimum((self._sky_frac * hs).astype(np.int32), hs - 1)
            np.copyto(rgba32[:h0], backdrop.sky_rgba32[row, col[None, :]], where=empty[:h0])
            np.copyto(depth[:h0], np.float32(np.inf), where=empty[:h0])

    def render(self, client: int, pose: Pose, light: Lighting, backdrop: Backdrop,
               rng: np.random.Generator | None = None, shift_m: float = 0.0) -> RawImage:
        """Render RGB, depth and segmentation (-1 = ground or sky) from the camera of a robot at `pose`.

        shift_m [m]: rasterise from the optical centre moved this far along the optical axis (to
        keep faces out of the camera plane, sim.plane_guard); depths stay measured from the true
        optical centre."""
        _, _, rgba, buf, seg = p.getCameraImage(
            self.width,
            self.height,
            self.view_matrix(pose, shift_m),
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
        rgba = np.array(rgba, np.uint8).reshape(self.height, self.width, 4)  # own writable copy
        depth = self.linearise(np.asarray(buf, np.float32).reshape(self.height, self.width))
        if shift_m:
            depth += np.float32(shift_m)
        seg = np.asarray(seg, np.int32).reshape(self.height, self.width)
        empty = seg < 0
        if empty.any():
            self.fill_backdrop(rgba.view(np.uint32)[:, :, 0], depth, empty, pose, backdrop)
        rgb = np.ascontiguousarray(rgba[:, :, :3])
        if rng is not None and self.cfg.rgb_noise_std > 0:
            noisy = rgb.astype(np.float32) + rng.normal(0.0, self.cfg.rgb_noise_std, rgb.shape)
            rgb = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        if rng is not None and self.cfg.depth_noise_std_m > 0:
            depth = depth + rng.normal(0.0, self.cfg.depth_noise_std_m, depth.shape).astype(np.float32)
        depth[(depth < self.cfg.depth_min_m) | (depth > self.cfg.depth_max_m)] = np.nan
        return RawImage(rgb=rgb, depth=depth, seg=seg)
