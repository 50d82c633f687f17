"""The training world: an oval race track in daylight.

The leader's route (cfg.scenario oval, centred at the origin) is the track's centre line. Asphalt
with white edge lines and a dashed centre line, red and white kerbs, a gravel run-off, a low
wall of advertising boards, a grandstand, a pit building and trees on grass, blue sky.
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

TRACK_HALF_M = 1.6  # asphalt half-width
KERB_M = 0.3
WALL_LAT_M = 3.0  # lateral position of the outer wall
TEXTURE_PX = 2048

LIGHT = Lighting(direction=(0.4, 0.3, 1.0), colour=(1.0, 1.0, 0.95), ambient=0.6, diffuse=0.5, specular=0.05)


@lru_cache(maxsize=2)  # worlds rebuilt in one process reuse the painting
def ground_texture(route: OvalRoute, extent_m: float, px: int = TEXTURE_PX) -> np.ndarray:
    rng = np.random.default_rng(11)
    X, Y = tx.ground_grid(extent_m, px)
    lat, s = tx.oval_coords(route, X, Y)
    img = np.empty((px, px, 3), np.float32)
    grass = tx.noise((px, px), rng, 2.0, 0.12) + 0.06 * (np.floor((X + Y) / 2.0) % 2 == 0)  # mowing stripes
    tx.paint(img, np.ones_like(lat, bool), (0.27, 0.55, 0.2), grass)
    a = np.abs(lat)
    gravel = (lat > TRACK_HALF_M + KERB_M) & (lat < WALL_LAT_M)
    tx.paint(img, gravel, (0.72, 0.65, 0.5), tx.noise((px, px), rng, 0.7, 0.15))
    kerb = (a >= TRACK_HALF_M) & (a < TRACK_HALF_M + KERB_M)
    red = (np.floor(s / 0.5) % 2) == 0
    tx.paint(img, kerb & red, (0.85, 0.1, 0.1))
    tx.paint(img, kerb & ~red, (0.95, 0.95, 0.95))
    tx.paint(img, a < TRACK_HALF_M, (0.33, 0.33, 0.35), tx.noise((px, px), rng, 0.6, 0.1))
    tx.paint(img, (a > TRACK_HALF_M - 0.15) & (a < TRACK_HALF_M - 0.07), (0.95, 0.95, 0.95))
    tx.paint(img, (a < 0.04) & ((s % 2.0) < 1.0), (0.95, 0.95, 0.95))
    start = (a < TRACK_HALF_M) & (s > 2.0) & (s < 2.4)  # chequered start/finish line
    check = ((np.floor(s / 0.1) + np.floor(lat / 0.1)) % 2) == 0
    tx.paint(img, start & check, (0.05, 0.05, 0.05))
    tx.paint(img, start & ~check, (0.95, 0.95, 0.95))
    return tx.to_uint8(img)


def build(b: Builder, cfg: FovguardConfig) -> WorldSpec:
    route = OvalRoute.from_config(cfg.scenario)
    extent = route.straight_m / 2 + route.radius_m + 14.0
    fp = Footprints()

    # Outer wall of advertising boards, one segment per ~1.5 m of route.
    boards: list[list] = [[], [], []]
    n_seg = max(8, int(route.length_m * (1 + WALL_LAT_M / route.radius_m) / 1.5))
    for k in range(n_seg):
        s0, s1 = route.length_m * k / n_seg, route.length_m * (k + 1) / n_seg
        x0, y0, _ = route_frame(route, s0, WALL_LAT_M)
        x1, y1, _ = route_frame(route, s1, WALL_LAT_M)
        cx, cy, yaw = (x0 + x1) / 2, (y0 + y1) / 2, math.atan2(y1 - y0, x1 - x0)
        half = (math.hypot(x1 - x0, y1 - y0) / 2 + 0.02, 0.08, 0.25)
        boards[k % 3].append(((cx, cy, 0.25), half, yaw))
        fp.rects.append((cx, cy, yaw, half[0], half[1]))
    for k, items in enumerate(boards):
        b.boxes(items, (1.0, 1.0, 1.0, 1.0), b.texture(tx.billboard(20 + k)))

    # Grandstand behind the top straight (stepped), pit building behind the bottom straight.
    S, R = route.straight_m, route.radius_m
    steps = [((0.0, R + 4.5 + 0.8 * j, 0.3 + 0.3 * j), (S / 2 + 1.5, 0.4, 0.3 + 0.3 * j), 0.0) for j in range(4)]
    b.boxes(steps, (0.55, 0.57, 0.62, 1.0))
    b.boxes([((0.0, R + 8.2, 2.0), (S / 2 + 1.5, 0.2, 2.0), 0.0)], (0.2, 0.3, 0.6, 1.0))
    fp.rects.append((0.0, R + 5.9, 0.0, S / 2 + 1.5, 2.6))
    b.boxes([((0.0, -R - 5.5, 1.2), (S / 2, 1.2, 1.2), 0.0)], (1.0, 1.0, 1.0, 1.0), b.texture(tx.billboard(7, 128)))
    b.boxes([((0.0, -R - 5.5, 2.5), (S / 2 + 0.3, 1.5, 0.1), 0.0)], (0.8, 0.15, 0.1, 1.0))
    fp.rects.append((0.0, -R - 5.5, 0.0, S / 2 + 0.3, 1.5))

    # Trees around the track beyond the wall and the buildings.
    rng = np.random.default_rng(5)
    trunks, crowns = scatter_trees(route, rng, fp, TreeRow(
        n=18, jitter=0.5, lateral=WALL_LAT_M + 2.5, lateral_span=4.0, clearance=0.8, height=1.5, trunk_radius=0.15,
        crown_up=0.6, crown=0.9, crown_span=0.3, footprint=0.3))
    b.cylinders(trunks, (0.4, 0.26, 0.13, 1.0))
    b.spheres(crowns, (0.15, 0.45, 0.15, 1.0))
    return WorldSpec("oval", route, LIGHT, ground_texture(route, extent), tx.sky(day=True, seed=3), extent,
                     drive_lateral_m=WALL_LAT_M - 0.3, footprints=fp)
