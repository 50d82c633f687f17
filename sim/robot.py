"""A Rosbot 2 Pro-like robot body built from pybullet primitives, shared by every robot.

Body frame (REP 103): x forward, y left, z up, origin at the centre of the footprint on the
ground; the robot's pose (x, y, theta) is this origin in the world frame. Dimensions follow the
Husarion ROSbot 2 PRO (about 0.20 m long, 0.235 m wide, 0.22 m tall). The colour scheme (orange
chassis, white top cover, white headlights, red tail lights, cyan mast marker) is the same in
every world and stays readable under the night world's dim light.

Robots are visual-only bodies moved kinematically with `place`; there is no physics stepping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from fovguard.common.geometry import Pose
from fovguard.sim.plane_guard import box_faces

LENGTH_M = 0.20
WIDTH_M = 0.235
HEIGHT_M = 0.22

WHEEL_RADIUS_M = 0.0425
WHEEL_WIDTH_M = 0.035
WHEEL_X_M = 0.053  # wheel centres at x = +-WHEEL_X_M
WHEEL_Y_M = WIDTH_M / 2 - WHEEL_WIDTH_M / 2


@dataclass(frozen=True)
class Part:
    """One primitive of the body: a box (half extents) or a cylinder (radius, length) [m]."""

    kind: str  # "box" or "cylinder"
    size: tuple[float, ...]
    centre: tuple[float, float, float]  # body frame [m]
    rgba: tuple[float, float, float, float]
    axis_y: bool = False  # cylinder axis along body y (wheels) instead of z


ORANGE = (1.0, 0.45, 0.05, 1.0)
WHITE = (0.97, 0.97, 0.97, 1.0)
BLACK = (0.06, 0.06, 0.06, 1.0)
DARK = (0.18, 0.18, 0.2, 1.0)
RED = (1.0, 0.08, 0.08, 1.0)
CYAN = (0.2, 1.0, 1.0, 1.0)

# Between heights SECTION_Z (which holds the default camera mount height, 0.12 m) the body's
# horizontal cross-section is exactly the chassis rectangle (+-CHASSIS_HALF[0], +-CHASSIS_HALF[1]):
# wheels and lights are lower, the top cover higher. The depth tests rely on this.
CHASSIS_HALF = (LENGTH_M / 2, 0.0825, 0.055)
SECTION_Z = (0.09, 0.13)

PARTS: tuple[Part, ...] = (
    Part("box", CHASSIS_HALF, (0.0, 0.0, 0.075), ORANGE),
    Part("box", (LENGTH_M / 2, WIDTH_M / 2, 0.015), (0.0, 0.0, 0.145), WHITE),  # top cover
    *(
        Part("cylinder", (WHEEL_RADIUS_M, WHEEL_WIDTH_M), (sx * WHEEL_X_M, sy * WHEEL_Y_M, WHEEL_RADIUS_M), BLACK, True)
        for sx in (1, -1)
        for sy in (1, -1)
    ),
    Part("cylinder", (0.035, 0.035), (-0.01, 0.0, 0.1775), DARK),  # lidar
    Part("box", (0.012, 0.012, 0.012), (-0.01, 0.0, 0.207), CYAN),  # mast marker
    Part("box", (0.015, 0.08, 0.0125), (0.07, 0.0, 0.1725), DARK),  # depth camera bar
)
# Head lights (white, front) and tail lights (red, back), proud of the chassis faces by 4 mm.
LIGHTS: tuple[Part, ...] = tuple(
    Part("box", (0.004, 0.022, 0.012), (sx * (LENGTH_M / 2 + 0.004), sy * 0.05, 0.075), WHITE if sx > 0 else RED)
    for sx in (1, -1)
    for sy in (1, -1)
)
ALL_PARTS: tuple[Part, ...] = PARTS + LIGHTS
# Ground segments of the box parts' vertical faces, body frame [m] (for sim.plane_guard).
FACES_BODY: np.ndarray = np.concatenate(
    [box_faces(pt.centre[:2], pt.size[:2], 0.0) for pt in ALL_PARTS if pt.kind == "box"])


def build_robot(client: int) -> int:
    """Create one robot body in the pybullet client; returns its body unique id."""
    kinds = [p.GEOM_BOX if pt.kind == "box" else p.GEOM_CYLINDER for pt in ALL_PARTS]
    half = [list(pt.size) if pt.kind == "box" else [0.0, 0.0, 0.0] for pt in ALL_PARTS]
    radii = [pt.size[0] if pt.kind == "cylinder" else 0.0 for pt in ALL_PARTS]
    lengths = [pt.size[1] if pt.kind == "cylinder" else 0.0 for pt in ALL_PARTS]
    wheel_q = p.getQuaternionFromEuler([math.pi / 2, 0.0, 0.0])
    quats = [wheel_q if pt.axis_y else [0.0, 0.0, 0.0, 1.0] for pt in ALL_PARTS]
    vis = p.createVisualShapeArray(
        shapeTypes=kinds,
        halfExtents=half,
        radii=radii,
        lengths=lengths,
        visualFramePositions=[list(pt.centre) for pt in ALL_PARTS],
        visualFrameOrientations=quats,
        physicsClientId=client,
    )
    body = p.createMultiBody(0.0, -1, vis, [0.0, 0.0, 0.0], physicsClientId=client)
    for k, pt in enumerate(ALL_PARTS):
        p.changeVisualShape(body, -1, shapeIndex=k, rgbaColor=list(pt.rgba), physicsClientId=client)
    return body


def faces_at(poses: list[Pose]) -> np.ndarray:
    """(N, 2, 2) world-frame ground segments [m] of the vertical faces of robots at `poses`."""
    out = []
    for ps in poses:
        c, s = math.cos(ps.theta), math.sin(ps.theta)
        out.append(FACES_BODY @ np.array([[c, s], [-s, c]]) + np.array([ps.x, ps.y]))
    return np.concatenate(out) if out else np.zeros((0, 2, 2))


def hide(client: int, body: int, pose: Pose, behind_m: float = 20.0) -> None:
    """Move a robot body out of the view of a camera looking along pose.theta from near pose:
    behind_m metres straight behind it, where every vertex of the body is behind the camera
    plane and the renderer discards the whole body."""
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    q = p.getQuaternionFromEuler([0.0, 0.0, pose.theta])
    p.resetBasePositionAndOrientation(body, [pose.x - behind_m * c, pose.y - behind_m * s, 0.0], q,
                                      physicsClientId=client)


def place(client: int, body: int, pose: Pose) -> None:
    """Put a robot body at a world-frame pose (x [m], y [m], theta [rad])."""
    q = p.getQuaternionFromEuler([0.0, 0.0, pose.theta])
    p.resetBasePositionAndOrientation(body, [pose.x, pose.y, 0.0], q, physicsClientId=client)
