"""The test world (never used for training): a residential street at night.

The leader's route (cfg.scenario oval, centred at the origin) runs along a loop street: dark
asphalt with a dashed yellow centre line, kerbs, concrete sidewalks, dark lawns, fences,
houses with lit and dark windows, trees and street lamps under dim bluish moonlight.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from fovguard.common.config import FovguardConfig
from fovguard.common.mission import OvalRoute
from fovguard.sim.camera import Lighting
from fovguard.sim.worlds import textures as tx
from fovguard.sim.worlds.scene import Builder, Footprints, TreeRow, WorldSpec, route_frame, scatter_trees

STREET_HALF_M = 1.7
KERB_M = 0.15
SIDEWALK_OUT_M = 2.9  # outer edge of the outer sidewalk (lateral offset)
FENCE_LAT_M = 3.4
TEXTURE_PX = 2048

LIGHT = Lighting(direction=(-0.3, 0.5, 1.0), colour=(0.55, 0.6, 0.9), ambient=0.3, diffuse=0.3, specular=0.02)


@lru_cache(maxsize=2)  # worlds rebuilt in one process reuse the painting
def ground_texture(route: OvalRoute, extent_m: float, px: int = TEXTURE_PX) -> np.ndarray:
    rng = np.random.default_rng(12)
    X, Y = tx.ground_grid(extent_m, px)
    lat, s = tx.oval_coords(route, X, Y)
    a = np.abs(lat)
    img = np.empty((px, px, 3), np.float32)
    tx.paint(img, np.ones_like(lat, bool), (0.07, 0.14, 0.07), tx.noise((px, px), rng, 3.0, 0.25))  # lawns
    walk = (lat >= STREET_HALF_M + KERB_M) & (lat < SIDEWALK_OUT_M)
    joints = ((s % 1.0) < 0.03) | (np.abs(lat - (STREET_HALF_M + KERB_M + SIDEWALK_OUT_M) / 2) < 0.015)
    tx.paint(img, walk, (0.3, 0.3, 0.32), tx.noise((px, px), rng, 0.8, 0.1))
    tx.paint(img, walk & joints, (0.16, 0.16, 0.17))
    tx.paint(img, (a >= STREET_HALF_M) & (a < STREET_HALF_M + KERB_M), (0.42, 0.42, 0.44))
    tx.paint(img, a < STREET_HALF_M, (0.12, 0.12, 0.13), tx.noise((px, px), rng, 0.6, 0.2))
    tx.paint(img, (a < 0.05) & ((s % 3.0) < 1.5), (0.75, 0.6, 0.1))
    tx.paint(img, (a > STREET_HALF_M - 0.14) & (a < STREET_HALF_M - 0.08), (0.5, 0.5, 0.5))
    for k in range(0, int(route.length_m), 7):  # driveways crossing the sidewalk
        tx.paint(img, walk & (np.abs(s - k - 3.0) < 1.0), (0.22, 0.2, 0.19))
    return tx.to_uint8(img)


def build(b: Builder, cfg: FovguardConfig) -> WorldSpec:
    route = OvalRoute.from_config(cfg.scenario)
    extent = route.straight_m / 2 + route.radius_m + 16.0
    fp = Footprints()
    rng = np.random.default_rng(6)

    # Houses on lots outside the street, facing it, with gable roofs.
    walls = [b.texture(tx.house_wall(30 + k, col)) for k, col in
             enumerate([(0.45, 0.4, 0.35), (0.3, 0.33, 0.4), (0.5, 0.45, 0.42)])]
    roofs = [(0.25, 0.1, 0.08, 1.0), (0.12, 0.12, 0.14, 1.0), (0.2, 0.16, 0.12, 1.0)]
    n_houses = max(6, int(route.length_m * (1 + 7.0 / route.radius_m) / 9.0))
    houses: list[list] = [[], [], []]
    for k in range(n_houses):
        s = route.length_m * (k + 0.5) / n_houses
        hx, hy, hz = 2.0 + rng.random(), 1.8 + 0.6 * rng.random(), 1.4 + 0.4 * rng.random()
        x, y, th = route_frame(route, s, FENCE_LAT_M + 2.5 + hy)
        if fp.blocked(x, y, max(hx, hy) + 0.3):
            continue
        j = k % 3
        houses[j].append(((x, y, hz), (hx, hy, hz), th))
        b.roof((x, y), th, hx, hy, 2 * hz, 1.2, roofs[j])
        fp.rects.append((x, y, th, hx + 0.15, hy + 0.15))
    for j, items in enumerate(houses):
        if items:
            b.boxes(items, (1.0, 1.0, 1.0, 1.0), walls[j])

    # Fences along the lots (gaps at the driveways), trees on the lawns, street lamps.
    fence, posts, poles, lamps = [], [], [], []
    n_seg = max(8, int(route.length_m * (1 + FENCE_LAT_M / route.radius_m) / 1.4))
    for k in range(n_seg):
        if k % 5 == 2:
            continue  # gate
        s0, s1 = route.length_m * k / n_seg, route.length_m * (k + 1) / n_seg
        x0, y0, _ = route_frame(route, s0, FENCE_LAT_M)
        x1, y1, _ = route_frame(route, s1, FENCE_LAT_M)
        cx, cy, yaw = (x0 + x1) / 2, (y0 + y1) / 2, math.atan2(y1 - y0, x1 - x0)
        half = (math.hypot(x1 - x0, y1 - y0) / 2, 0.03, 0.4)
        fence.append(((cx, cy, 0.45), half, yaw))
        posts.append(((x0, y0, 0.5), 0.05, 1.0))
        fp.rects.append((cx, cy, yaw, half[0], half[1]))
    b.boxes(fence, (0.35, 0.3, 0.26, 1.0))
    b.cylinders(posts, (0.5, 0.48, 0.45, 1.0))
    trunks, crowns = scatter_trees(route, rng, fp, TreeRow(
        n=14, jitter=0.6, lateral=FENCE_LAT_M + 0.9, lateral_span=0.4, clearance=0.5, height=2.0, trunk_radius=0.14,
        crown_up=0.5, crown=0.8, crown_span=0.4, footprint=0.25))
    for k in range(0, int(route.length_m), 8):
        x, y, _ = route_frame(route, k + 1.0, SIDEWALK_OUT_M - 0.25)
        poles.append(((x, y, 1.6), 0.05, 3.2))
        lamps.append(((x, y, 3.25), 0.18))
        fp.circles.append((x, y, 0.1))
    b.cylinders(trunks, (0.18, 0.12, 0.08, 1.0))
    b.spheres(crowns, (0.05, 0.16, 0.07, 1.0))
    b.cylinders(poles, (0.25, 0.25, 0.27, 1.0))
    b.spheres(lamps, (1.0, 0.9, 0.6, 1.0))
    return WorldSpec("outdoor", route, LIGHT, ground_texture(route, extent), tx.sky(day=False, seed=4), extent,
                     drive_lateral_m=FENCE_LAT_M - 0.3, footprints=fp)
