"""Procedural textures (numpy, generated at run time; nothing is downloaded).

Ground textures are painted as seen from above: texel (row r, column c) of an N x N texture
covering the square [-E, E]^2 [m] (world frame) lies at x = -E + 2E (c + 0.5) / N,
y = E - 2E (r + 0.5) / N, i.e. row 0 is the +y edge, as pybullet maps v = 1 to image row 0.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from fovguard.common.mission import OvalRoute


def ground_grid(extent_m: float, px: int) -> tuple[np.ndarray, np.ndarray]:
    """World coordinates (X, Y) [m] (float32) of the texel centres of a px x px ground texture."""
    c = (-extent_m + 2.0 * extent_m * (np.arange(px) + 0.5) / px).astype(np.float32)
    return np.meshgrid(c, -c)


def oval_coords(route: OvalRoute, X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lateral offset from the route (positive = outside the oval) [m] and route arc length [m]."""
    S, R = route.straight_m, route.radius_m
    px, py = X - route.cx, Y - route.cy
    lat = np.abs(py) - R
    s = np.where(py < 0, px + S / 2, S + math.pi * R + (S / 2 - px))
    for side in (1.0, -1.0):  # right (+x) and left (-x) half-circles
        m = px * side > S / 2
        qx, qy = px[m] - side * S / 2, py[m]
        lat[m] = np.hypot(qx, qy) - R
        if side > 0:
            s[m] = S + (np.arctan2(qy, qx) + math.pi / 2) * R
        else:
            s[m] = 2 * S + math.pi * R + (np.mod(np.arctan2(qy, qx), 2 * math.pi) - math.pi / 2) * R
    return lat, s


def noise(shape: tuple[int, int], rng: np.random.Generator, blur_px: float, amplitude: float) -> np.ndarray:
    """Smooth zero-mean noise field with values roughly in [-amplitude, amplitude]."""
    n = rng.standard_normal(shape).astype(np.float32)
    if blur_px > 0:
        n = cv2.GaussianBlur(n, (0, 0), blur_px)
    n /= max(float(np.abs(n).max()), 1e-6)
    return amplitude * n


def paint(img: np.ndarray, mask: np.ndarray, rgb: tuple[float, float, float], shade: np.ndarray | None = None) -> None:
    """Fill img (float32 RGB in [0, 1]) where mask holds with rgb, modulated by 1 + shade."""
    col = np.asarray(rgb, np.float32)
    if shade is None:
        img[mask] = col
    else:
        img[mask] = col[None, :] * (1.0 + shade[mask][:, None])


def to_uint8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)


def sky(day: bool, seed: int, width: int = 1024, height: int = 180) -> np.ndarray:
    """Sky panorama (see sim.camera: azimuth 0-2 pi across, 45 degrees elevation down to the
    horizon); the bottom rows hold distant hills (day) or roof lines (night)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, height, dtype=np.float32)[:, None, None]  # 0 top, 1 horizon
    if day:
        top, horizon = np.array([0.25, 0.5, 0.9]), np.array([0.75, 0.87, 1.0])
        img = (1 - t) * top + t * horizon + np.zeros((1, width, 3))
        clouds = noise((height, width), rng, 6.0, 1.0)
        m = (clouds > 0.35) & (t[:, :, 0] < 0.8)
        img[m] = 0.5 * img[m] + 0.5
        hills = 0.88 + 0.04 * np.sin(np.linspace(0, 12 * math.pi, width)) + noise((1, width), rng, 8, 0.02)[0]
    else:
        top, horizon = np.array([0.01, 0.01, 0.04]), np.array([0.06, 0.07, 0.14])
        img = (1 - t) * top + t * horizon + np.zeros((1, width, 3))
        stars = rng.random((height, width)) > 0.995
        img[stars & (t[:, :, 0] < 0.7)] = 0.7
        hills = 0.9 + 0.05 * (rng.random(width // 16).repeat(16) > 0.5)  # distant roof lines
    rows = np.arange(height)[:, None] / height
    img[rows > hills[None, :]] = (0.2, 0.4, 0.2) if day else (0.02, 0.02, 0.03)
    return to_uint8(img.astype(np.float32))


def house_wall(seed: int, wall: tuple[float, float, float], px: int = 64) -> np.ndarray:
    """Wall texture with a row of windows, some lit (warm yellow) and some dark."""
    rng = np.random.default_rng(seed)
    img = np.empty((px, px, 3), np.float32)
    img[:] = wall
    img *= 1.0 + noise((px, px), rng, 1.0, 0.08)[:, :, None]
    for c0 in range(6, px - 12, 20):
        lit = rng.random() < 0.5
        img[20:38, c0 : c0 + 12] = (0.95, 0.8, 0.35) if lit else (0.05, 0.06, 0.1)
    img[px - 26 :, px // 2 - 6 : px // 2 + 6] = (0.25, 0.15, 0.08)  # door
    return to_uint8(img)


def billboard(seed: int, px: int = 64) -> np.ndarray:
    """Track-side advertising board: coloured blocks and stripes."""
    rng = np.random.default_rng(seed)
    palette = np.array([[0.9, 0.1, 0.1], [0.1, 0.3, 0.9], [0.95, 0.95, 0.95], [0.1, 0.6, 0.2], [1.0, 0.8, 0.1]])
    img = np.empty((px, px, 3), np.float32)
    img[:] = palette[rng.integers(len(palette))]
    for _ in range(3):
        r0, c0 = rng.integers(0, px - 16, 2)
        img[r0 : r0 + 16, c0 : c0 + rng.integers(8, 40)] = palette[rng.integers(len(palette))]
    return to_uint8(img)
