"""Building blocks of the worlds: static visual bodies, textures, footprints and the world spec.

World frame, metres, radians. Static scenery is visual-only (no collision shapes): robots are
moved kinematically, and `Footprints` records where solid things stand so samplers can keep
robots out of them.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pybullet as p

from fovguard.common.mission import OvalRoute
from fovguard.sim.camera import Lighting
from fovguard.sim.plane_guard import box_faces

MAX_SHAPES_PER_BODY = 16  # pybullet keeps no more visual shapes in one createVisualShapeArray


@dataclass
class Footprints:
    """Ground footprints of solid scenery: oriented rectangles and circles [m]."""

    rects: list[tuple[float, float, float, float, float]] = field(default_factory=list)  # cx, cy, yaw, hx, hy
    circles: list[tuple[float, float, float]] = field(default_factory=list)  # cx, cy, r

    def blocked(self, x: float, y: float, margin: float = 0.0) -> bool:
        """True when (x, y) is within `margin` of a footprint."""
        for cx, cy, r in self.circles:
            if math.hypot(x - cx, y - cy) < r + margin:
                return True
        for cx, cy, yaw, hx, hy in self.rects:
            dx, dy = x - cx, y - cy
            c, s = math.cos(yaw), math.sin(yaw)
            if abs(c * dx + s * dy) < hx + margin and abs(-s * dx + c * dy) < hy + margin:
                return True
        return False


@dataclass(frozen=True)
class WorldSpec:
    """What a built world tells the rest of the simulator."""

    name: str
    route: OvalRoute
    light: Lighting
    ground: np.ndarray  # (N, N, 3) uint8 ground texture (unlit) over [-extent, extent]^2, see textures
    sky: np.ndarray  # (H, W, 3) uint8 panorama, see sim.camera
    extent_m: float  # half-size of the ground texture's square [m]
    drive_lateral_m: float  # robots drive within this lateral distance of the route
    footprints: Footprints


class Builder:
    """Adds static scenery to one pybullet client; textures go to a private temporary folder.

    Records the ground segments of every vertical planar face it builds (box sides, gable ends)
    for sim.plane_guard: `vertical_faces()`."""

    def __init__(self, client: int) -> None:
        self.client = client
        self._tmp = tempfile.TemporaryDirectory(prefix="fovguard-tex-")
        self._n_tex = 0
        self._faces: list[np.ndarray] = []

    def vertical_faces(self) -> np.ndarray:
        """(N, 2, 2) ground segments [m, world frame] of the vertical faces built so far."""
        return np.concatenate(self._faces) if self._faces else np.zeros((0, 2, 2))

    def close(self) -> None:
        self._tmp.cleanup()

    def texture(self, rgb: np.ndarray) -> int:
        """Load an (H, W, 3) uint8 RGB image as a pybullet texture; returns its id."""
        path = Path(self._tmp.name) / f"tex{self._n_tex}.png"
        self._n_tex += 1
        cv2.imwrite(str(path), np.ascontiguousarray(rgb[:, :, ::-1]))
        return p.loadTexture(str(path), physicsClientId=self.client)

    def mesh(self, verts: list, idx: list, uvs: list, normals: list, texture: int | None = None,
             rgba: tuple = (1.0, 1.0, 1.0, 1.0)) -> int:
        vis = p.createVisualShape(p.GEOM_MESH, vertices=verts, indices=idx, uvs=uvs, normals=normals,
                                  physicsClientId=self.client)
        body = p.createMultiBody(0.0, -1, vis, [0.0, 0.0, 0.0], physicsClientId=self.client)
        kw = {"textureUniqueId": texture} if texture is not None else {}
        p.changeVisualShape(body, -1, rgbaColor=list(rgba), physicsClientId=self.client, **kw)
        return body

    def ground(self, extent_m: float, rgb: np.ndarray, cells: int = 16) -> int:
        """Textured square [-E, E]^2 at z = 0 as geometry, split into cells x cells quads (the tiny
        renderer does not clip triangles at the near plane, so they must stay small). Robot
        cameras do not need it (they ray-cast the ground, sim.camera); top views do."""
        verts, uvs, idx = [], [], []
        for j in range(cells + 1):
            for i in range(cells + 1):
                verts.append([-extent_m + 2 * extent_m * i / cells, -extent_m + 2 * extent_m * j / cells, 0.0])
                uvs.append([i / cells, j / cells])
        for j in range(cells):
            for i in range(cells):
                a = j * (cells + 1) + i
                idx += [a, a + 1, a + cells + 2, a, a + cells + 2, a + cells + 1]
        return self.mesh(verts, idx, uvs, [[0.0, 0.0, 1.0]] * len(verts), self.texture(rgb))

    def boxes(self, items: list[tuple[tuple, tuple, float]], rgba: tuple, texture: int | None = None) -> list[int]:
        """One body made of boxes: items are (centre xyz, half extents, yaw)."""
        self._faces += [box_faces(c[:2], h[:2], yaw) for c, h, yaw in items]
        return self._array([p.GEOM_BOX] * len(items), items, rgba, texture)

    def cylinders(self, items: list[tuple[tuple, float, float]], rgba: tuple) -> list[int]:
        """One body made of vertical cylinders: items are (centre xyz, radius, length)."""
        shaped = [(c, (r, ln, 0.0), 0.0) for c, r, ln in items]
        return self._array([p.GEOM_CYLINDER] * len(items), shaped, rgba, None)

    def spheres(self, items: list[tuple[tuple, float]], rgba: tuple) -> list[int]:
        """One body made of spheres: items are (centre xyz, radius)."""
        shaped = [(c, (r, 0.0, 0.0), 0.0) for c, r in items]
        return self._array([p.GEOM_SPHERE] * len(items), shaped, rgba, None)

    def _array(self, kinds: list[int], items: list, rgba: tuple, texture: int | None) -> list[int]:
        """Bodies of up to MAX_SHAPES_PER_BODY shapes each: pybullet's createVisualShapeArray
        keeps only the first 16 shapes of a body and drops the rest without an error."""
        bodies = []
        for k0 in range(0, len(items), MAX_SHAPES_PER_BODY):
            chunk, chunk_kinds = items[k0 : k0 + MAX_SHAPES_PER_BODY], kinds[k0 : k0 + MAX_SHAPES_PER_BODY]
            box = [k == p.GEOM_BOX for k in chunk_kinds]
            vis = p.createVisualShapeArray(
                shapeTypes=chunk_kinds,
                halfExtents=[list(it[1]) if b else [0.0, 0.0, 0.0] for it, b in zip(chunk, box)],
                radii=[0.0 if b else it[1][0] for it, b in zip(chunk, box)],
                lengths=[0.0 if b else it[1][1] for it, b in zip(chunk, box)],
                visualFramePositions=[list(it[0]) for it in chunk],
                visualFrameOrientations=[p.getQuaternionFromEuler([0.0, 0.0, it[2]]) for it in chunk],
                physicsClientId=self.client,
            )
            body = p.createMultiBody(0.0, -1, vis, [0.0, 0.0, 0.0], physicsClientId=self.client)
            kw = {"textureUniqueId": texture} if texture is not None else {}
            for k in range(len(chunk)):
                p.changeVisualShape(body, -1, shapeIndex=k, rgbaColor=list(rgba), physicsClientId=self.client, **kw)
            bodies.append(body)
        return bodies

    def roof(self, centre: tuple, yaw: float, hx: float, hy: float, z0: float, rise: float, rgba: tuple) -> int:
        """Gable roof (triangular prism) over a hx x hy rectangle whose eaves are at height z0."""
        c, s = math.cos(yaw), math.sin(yaw)

        def w(x: float, y: float, z: float) -> list[float]:
            return [centre[0] + c * x - s * y, centre[1] + s * x + c * y, z]

        e = 0.15  # eave overhang
        A, B = w(-hx - e, -hy - e, z0), w(hx + e, -hy - e, z0)
        C, D = w(hx + e, hy + e, z0), w(-hx - e, hy + e, z0)
        R0, R1 = w(-hx - e, 0.0, z0 + rise), w(hx + e, 0.0, z0 + rise)
        n1 = [s * rise, -c * rise, hy]  # slope facing -y (body frame)
        n2 = [-s * rise, c * rise, hy]
        verts = [A, B, R1, R0, D, C, R1, R0, A, R0, D, B, R1, C]
        normals = [n1] * 4 + [n2] * 4 + [[-c, -s, 0.0]] * 3 + [[c, s, 0.0]] * 3
        idx = [0, 1, 2, 0, 2, 3, 4, 6, 5, 4, 7, 6, 8, 9, 10, 11, 12, 13]
        uvs = [[0.0, 0.0]] * len(verts)
        self._faces.append(np.array([[A[:2], D[:2]], [B[:2], C[:2]]], float))  # gable ends
        return self.mesh(verts, idx, uvs, normals, None, rgba)


def route_frame(route: OvalRoute, s: float, lateral: float) -> tuple[float, float, float]:
    """World point at arc length s [m] and lateral offset [m] (positive = outside), plus the
    route heading there [rad]. The route runs counter-clockwise, so outside is to the right."""
    ps = route.pose_at(s)
    return ps.x + lateral * math.sin(ps.theta), ps.y - lateral * math.cos(ps.theta), ps.theta


@dataclass(frozen=True)
class TreeRow:
    """Trees along the route [m]: n of them, each placed (k + jitter u) / n of a lap along it and
    lateral + lateral_span u outside it, none within clearance of solid scenery; heights
    height + u, crowns of radius crown + crown_span u, crown_up above the trunk (u uniform in [0, 1))."""

    n: int
    jitter: float
    lateral: float
    lateral_span: float
    clearance: float
    height: float
    trunk_radius: float
    crown_up: float
    crown: float
    crown_span: float
    footprint: float


def scatter_trees(route: OvalRoute, rng: np.random.Generator, fp: Footprints, row: TreeRow) -> tuple[list, list]:
    """Trunks (cylinders) and crowns (spheres) of a row of trees; their footprints go into fp."""
    trunks, crowns = [], []
    for k in range(row.n):
        s = route.length_m * (k + rng.random() * row.jitter) / row.n
        x, y, _ = route_frame(route, s, row.lateral + row.lateral_span * rng.random())
        if fp.blocked(x, y, row.clearance):
            continue
        h = row.height + rng.random()
        trunks.append(((x, y, h / 2), row.trunk_radius, h))
        crowns.append(((x, y, h + row.crown_up), row.crown + row.crown_span * rng.random()))
        fp.circles.append((x, y, row.footprint))
    return trunks, crowns
