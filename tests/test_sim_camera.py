"""Camera geometry against ground truth: bearing -> image column, depth -> L, FOV, depth range."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pybullet as p
import pytest

from fovguard.common.config import load_config
from fovguard.common.geometry import PairState, Pose, follower_pose_for, front_point
from fovguard.common.labels import BearingClasses
from fovguard.sim import robot
from fovguard.sim.world import World

CFG = load_config()
CLASSES = BearingClasses.from_config(CFG.camera, CFG.estimator)
D = CFG.controller.d_m


@pytest.fixture(scope="module")
def world():
    with World("oval", CFG, 2) as w:  # native camera resolution
        yield w


def _random_pairs(world: World, n: int, seed: int, L_range=(0.8, 8.0)):
    """Leader on the track at random distance, bearing well inside the FOV, random heading."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        s = rng.uniform(0, world.route.length_m)
        lead = world.route.pose_at(s)
        lead = Pose(lead.x, lead.y, rng.uniform(-math.pi, math.pi))
        L = rng.uniform(*L_range)
        margin = math.atan2(0.16, L) + 0.02  # the whole body stays inside the FOV
        phi = rng.uniform(-CLASSES.psi_max_rad + margin, CLASSES.psi_max_rad - margin)
        alpha = rng.uniform(-math.pi, math.pi)
        foll = follower_pose_for(lead, PairState(L, alpha, phi), D)
        if world.spec.footprints.blocked(foll.x, foll.y, 0.2):
            continue
        out.append((lead, foll, L, phi))
    return out


def test_box_centre_column_agrees_with_phi_within_one_class(world):
    cam = world.camera
    seen = 0
    pairs = _random_pairs(world, 40, seed=1)
    for lead, foll, L, phi in pairs:
        world.set_poses([lead, foll])
        world.render(1)
        box = world.leader_box(1)
        if box is None:  # hidden behind scenery: legitimate, but must stay rare on the track
            continue
        seen += 1
        phi_box = cam.bearing_of_column((box[0] + box[2]) / 2.0)
        assert abs(phi_box - phi) < CLASSES.width_rad, (L, phi, phi_box, box)
    assert seen >= 0.8 * len(pairs)  # the track-side walls and stands hide some random poses


def test_leader_left_of_heading_is_in_the_left_half_of_the_image(world):
    lead = world.route.pose_at(1.0)
    for phi, left in ((0.3, True), (-0.3, False)):
        world.set_poses([lead, follower_pose_for(lead, PairState(2.0, 0.0, phi), D)])
        world.render(1)
        x0, _, x1, _ = world.leader_box(1)
        assert ((x0 + x1) / 2 < world.width / 2) == left


def _ray_rectangle(origin, direction, centre: Pose, hx: float, hy: float) -> float:
    """Distance along a horizontal ray to an oriented rectangle (slab method)."""
    c, s = math.cos(centre.theta), math.sin(centre.theta)
    ox, oy = origin[0] - centre.x, origin[1] - centre.y
    o = (c * ox + s * oy, -s * ox + c * oy)
    d = (c * direction[0] + s * direction[1], -s * direction[0] + c * direction[1])
    t0, t1 = -math.inf, math.inf
    for oi, di, h in ((o[0], d[0], hx), (o[1], d[1], hy)):
        if abs(di) < 1e-12:
            assert abs(oi) <= h
            continue
        a, b = sorted(((-h - oi) / di, (h - oi) / di))
        t0, t1 = max(t0, a), min(t1, b)
    assert t0 <= t1, "ray misses the chassis"
    return t0


def test_depth_at_leader_agrees_with_L_once_geometry_is_accounted_for(world):
    """The depth camera does not measure L: L runs from the follower's front point (the optical
    centre) to the leader's *centre*, the camera returns z-depth (along the optical axis) of the
    leader's *visible face*. So for the pixel column whose ray passes next to the leader centre
    (within half a pixel), expected depth = (distance along that ray to the leader's chassis,
    an oriented 0.20 x 0.165 m rectangle at the camera height) * cos(ray bearing). For a leader
    straight ahead and aligned this is L - 0.10 m. We require agreement within 2 cm."""
    lo, hi = robot.SECTION_Z
    assert lo < CFG.camera.mount_height_m < hi, "the chassis rectangle is the section at camera height"
    cam = world.camera
    row = cam.height // 2  # the ray just below horizontal: it meets the body within SECTION_Z up to 8 m
    checked = 0
    for lead, foll, L, phi in _random_pairs(world, 40, seed=2, L_range=(0.8, 7.5)):
        world.set_poses([lead, foll])
        raw = world.render_raw(1)
        col = int(math.floor(cam.column_of_bearing(phi)))
        if raw.seg[row, col] != world.bodies[0]:
            continue  # hidden at that pixel
        ray = cam.bearing_of_column(col + 0.5)
        origin = front_point(foll, D)
        direction = (math.cos(foll.theta + ray), math.sin(foll.theta + ray))
        t = _ray_rectangle(origin, direction, lead, robot.CHASSIS_HALF[0], robot.CHASSIS_HALF[1])
        expected = t * math.cos(ray)
        assert abs(raw.depth[row, col] - expected) < 0.02, (L, phi, raw.depth[row, col], expected)
        assert t < L  # the visible face is nearer than the centre
        checked += 1
    assert checked >= 30
    # Aligned and straight ahead: depth = L - half the body length.
    lead = world.route.pose_at(2.0)
    for L in (0.7, 1.5, 4.0, 7.5):
        world.set_poses([lead, follower_pose_for(lead, PairState(L, 0.0, 0.0), D)])
        raw = world.render_raw(1)
        assert abs(raw.depth[row, cam.width // 2] - (L - robot.LENGTH_M / 2)) < 0.01


def test_depth_is_nan_outside_the_depth_range(world):
    cam = world.camera
    lead = world.route.pose_at(2.0)
    world.set_poses([lead, follower_pose_for(lead, PairState(0.5, 0.0, 0.0), D)])  # face at 0.4 m
    raw = world.render_raw(1)
    assert raw.seg[cam.height // 2, cam.width // 2] == world.bodies[0]
    assert np.isnan(raw.depth[cam.height // 2, cam.width // 2])
    assert np.isnan(raw.depth[0]).all()  # top row: sky, no return
    finite = raw.depth[np.isfinite(raw.depth)]
    assert finite.size > 0
    assert finite.min() >= CFG.camera.depth_min_m and finite.max() <= CFG.camera.depth_max_m


def test_horizontal_fov_is_exact(world):
    """Thin poles (0.4 px wide) on the rays through the centres of the first and last columns,
    +-(psi_max - half a pixel), land in exactly those columns."""
    cam = world.camera
    foll = Pose(0.0, -world.route.radius_m, 0.0)
    world.set_poses([Pose(50.0, 50.0, 0.0), foll])  # leader out of the way
    ox, oy, _ = cam.optical_centre(foll)
    half_px = 0.5 / cam.fx
    poles = []
    for phi in (CLASSES.psi_max_rad - half_px, -CLASSES.psi_max_rad + half_px):
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.002, 0.002, 1.0], physicsClientId=world.client)
        poles.append(p.createMultiBody(0, -1, vis, [ox + 3 * math.cos(phi), oy + 3 * math.sin(phi), 0.5],
                                       physicsClientId=world.client))
    try:
        raw = world.render_raw(1)
        cols = [np.flatnonzero((raw.seg == b).any(axis=0)) for b in poles]
        assert cols[0].tolist() == [0]  # the pixel centre on the ray at +psi_max - half a pixel
        assert cols[1].tolist() == [cam.width - 1]
        assert math.isclose(2 * math.atan(cam.width / 2 / cam.fx), CFG.camera.hfov_rad, rel_tol=1e-12)
    finally:
        for b in poles:
            p.removeBody(b, physicsClientId=world.client)


def test_composited_ground_matches_the_rasterised_ground(world):
    """The ground is filled in by ray casting (sim.camera); with the ground added as pybullet
    geometry instead, colours and depths must agree."""
    rng = np.random.default_rng(3)
    agree, depth_err = [], []
    for _ in range(6):
        s = rng.uniform(0, world.route.length_m)
        ps = world.route.pose_at(s)
        world.set_poses([Pose(60.0, 60.0, 0.0), Pose(ps.x, ps.y, ps.theta + rng.uniform(-1, 1))])
        comp = world.render_raw(1, noise=False)
        with world.rasterised_ground() as gid:
            ras = world.render_raw(1, noise=False)
        m = (ras.seg == gid) & np.isfinite(ras.depth)
        assert m.sum() > 0.1 * m.size  # ground within the depth range
        assert (comp.seg[m] == -1).all()  # nothing else was drawn there
        diff = np.abs(comp.rgb[m].astype(int) - ras.rgb[m].astype(int)).max(axis=1)
        agree.append(np.mean(diff <= 2))
        depth_err.append(np.median(np.abs(comp.depth[m] - ras.depth[m])))
    assert min(agree) > 0.99, agree
    assert max(depth_err) < 1e-3, depth_err


def test_render_terminates_where_the_own_front_face_is_on_the_camera_plane():
    """Regression: this pose made pybullet's tiny renderer loop for ever (the follower's own
    front face lies on its camera plane). Run in a subprocess so a regression fails, not hangs."""
    code = (
        "from common.config import load_config; from common.geometry import Pose; from sim.world import World\n"
        "w = World('oval', load_config(), 2, 88, 88)\n"
        "w.set_poses([Pose(7.5972067070054505, -2.377433618914814, 1.1586365253499569),"
        " Pose(0.01994602882363239, -3.714351558086178, -0.07426718856401404)])\n"
        "w.render(1); print('rendered')\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and "rendered" in res.stdout, res.stderr[-500:]
