"""Keep faces out of a robot camera's image plane, where pybullet's tiny renderer never returns.

The tiny renderer (pybullet 3.2.7, ER_TINY_RENDERER) clips a triangle at the near plane only
when a vertex is behind the camera (clip w < 0). A triangle whose three vertices all lie within
float rounding of the camera plane (w ~ 1e-7 m: a vertical face whose plane holds the optical
centre while the heading is along its normal, e.g. the pit building's end face x = -7 m seen
from x = -7.0000005 m at heading 0) reaches the rasteriser with projected coordinates past
2^31 px; the float-to-int conversion of its bounding box then yields INT_MIN and the pixel loop
(TinyRender::triangle) runs ~2^31 x 2^31 times.

Robot cameras look horizontally with image up = world z, so their image plane is vertical and
only vertical planar faces can lie in it: box side faces and roof gable ends, each given by its
footprint, a ground segment [m, world frame]. (pybullet's cylinders and spheres are hulls of
support points pushed out by the 1 mm shape margin along the sampling directions: their facets
are not exactly vertical.) When both ends of some face are within BAND_M of the camera plane,
the optical centre is moved along the optical axis by the first of SHIFTS_M that leaves every
face outside the band: forward by 2 BAND_M, the face falls behind the camera and is culled like
any face behind it (as edge-on at zero depth it is invisible anyway). Outside the band every
triangle has a vertex with |w| > BAND_M: if its w < 0 the renderer clips the triangle properly;
if w > BAND_M its projection stays below fx * 120 m / BAND_M < 2^31 px for fx <= 1663 px
(1920 px wide, 60 deg FOV) and scenery within the 120 m far plane. The 0.2 mm shift moves image
points at depth >= 0.6 m by < 0.06 px per 320 px of image width; depths are corrected for it.
"""

from __future__ import annotations

import math

import numpy as np

BAND_M = 1e-4  # a face this close to the camera plane (both ends) is a hazard [m]
SHIFTS_M = (2 * BAND_M, -2 * BAND_M, 4 * BAND_M, -4 * BAND_M, 6 * BAND_M, -6 * BAND_M)


def box_faces(centre_xy: tuple[float, float], half_xy: tuple[float, float], yaw: float) -> np.ndarray:
    """(4, 2, 2) ground segments [m] of the four vertical faces of a box yawed by `yaw` [rad]."""
    c, s = math.cos(yaw), math.sin(yaw)
    hx, hy = half_xy
    local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    corners = local @ np.array([[c, s], [-s, c]]) + np.asarray(centre_xy, float)
    return np.stack([corners, np.roll(corners, -1, axis=0)], axis=1)


def hazard(faces: np.ndarray, eye_xy: tuple[float, float], heading: float) -> bool:
    """True when a face of `faces` (N, 2, 2) has both ends within BAND_M of the vertical camera
    plane through eye_xy [m] with normal along `heading` [rad]."""
    if len(faces) == 0:
        return False
    w = (faces[..., 0] - eye_xy[0]) * math.cos(heading) + (faces[..., 1] - eye_xy[1]) * math.sin(heading)
    return bool((np.abs(w) <= BAND_M).all(axis=1).any())


def eye_shift(faces: np.ndarray, eye_xy: tuple[float, float], heading: float) -> float:
    """Distance [m] to move the optical centre along the heading so that no face lies in the
    camera plane: 0.0 unless one does (see the module docstring)."""
    if not hazard(faces, eye_xy, heading):
        return 0.0
    c, s = math.cos(heading), math.sin(heading)
    for shift in SHIFTS_M:
        if not hazard(faces, (eye_xy[0] + shift * c, eye_xy[1] + shift * s), heading):
            return shift
    raise RuntimeError(f"camera at {eye_xy}, heading {heading} rad: faces in every shifted camera plane")
