"""Both worlds load and render; the night world is dark yet the leader stands out in it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fovguard.common.config import load_config
from fovguard.common.geometry import Pose
from fovguard.common.labels import BearingClasses
from fovguard.common.mission import start_poses
from fovguard.sim.truth import frame_truth
from fovguard.sim.world import World, min_visible_px

CFG = load_config()
CLASSES = BearingClasses.from_config(CFG.camera, CFG.estimator)


@pytest.fixture(scope="module")
def worlds():
    ws = {env: World(env, CFG, 3, CFG.camera.mlp_width_px, CFG.camera.mlp_height_px) for env in ("oval", "outdoor")}
    yield ws
    for w in ws.values():
        w.close()


def _chain_along_route(world: World, s: float) -> list[Pose]:
    """The initial chain shifted to arc length s (all robots on the route, behind each other)."""
    poses = [world.route.pose_at(s)]
    back = CFG.scenario.initial_spacing_m + CFG.controller.d_m
    for _ in range(world.n_robots - 1):
        poses.append(world.route.pose_at(world.route.project(poses[-1].x, poses[-1].y) - back))
    return poses


def test_both_worlds_render_frames_with_the_leader_in_view(worlds):
    for env, world in worlds.items():
        world.set_poses(start_poses(CFG, world.route, 3), stamp=1.5)
        for i in (1, 2):
            f = world.render(i)
            assert f.rgb.shape == (world.height, world.width, 3) and f.rgb.dtype == np.uint8
            assert f.depth.shape == (world.height, world.width) and f.depth.dtype == np.float32
            assert f.stamp == 1.5
            assert f.rgb.std() > 10, f"{env}: frame is nearly uniform"
            assert np.isfinite(f.depth).mean() > 0.15, f"{env}: too few depth returns"  # sky and ground < D_min: NaN
        truth = frame_truth(world, CLASSES)
        for i in (1, 2):
            assert truth.boxes[i] is not None, f"{env}: leader of robot {i} not visible at the start"
            assert truth.labels[i] == CLASSES.label(0.0), f"{env}: straight behind must be the middle class"
            assert math.isclose(truth.pairs[i].L, CFG.scenario.initial_spacing_m, abs_tol=1e-9)
        assert truth.pairs[0] is None and truth.boxes[0] is None


def test_night_world_is_far_darker_but_the_leader_stands_out(worlds):
    means = {}
    contrast = []
    for env, world in worlds.items():
        vals = []
        for s in np.linspace(0.0, world.route.length_m, 8, endpoint=False):
            world.set_poses(_chain_along_route(world, s + 3.0))
            raw = world.render_raw(1)
            vals.append(raw.rgb.mean())
            if env == "outdoor":
                mask = raw.seg == world.bodies[0]
                assert mask.sum() >= min_visible_px(world.width, world.height)
                contrast.append(raw.rgb[mask].max(axis=1).mean() / raw.rgb[~mask].max(axis=1).mean())
        means[env] = float(np.mean(vals))
    assert means["outdoor"] < 0.4 * means["oval"], means
    assert min(contrast) > 2.0, contrast  # leader pixels (max channel) vs the rest of the night frame


def test_truth_boxes_are_stale_until_rendered_and_bad_input_is_rejected(worlds):
    world = worlds["oval"]
    world.set_poses(start_poses(CFG, world.route, 3))
    world.render(1)
    assert world.rendered(1) and not world.rendered(2)
    assert frame_truth(world, CLASSES).boxes[2] is None
    with pytest.raises(ValueError, match="expected 3 poses"):
        world.set_poses(world.poses()[:2])
    with pytest.raises(ValueError, match="not finite"):
        world.set_poses([Pose(math.nan, 0.0, 0.0)] + world.poses()[1:])
    with pytest.raises(IndexError):
        world.render(3)
    assert world.leader_box(0) is None


def test_unknown_world_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown world 'moon'"):
        World("moon", CFG, 2)


def test_step_drives_robots_kinematically_within_actuator_limits(worlds):
    world = worlds["oval"]
    world.set_poses([Pose(0.0, 0.0, 0.0), Pose(-2.0, 0.0, 0.0), Pose(-4.0, 0.0, math.pi / 2)], stamp=0.0)
    applied = world.step([np.array([5.0, 0.0]), np.array([0.5, 0.0]), np.array([0.0, -20.0])], 0.1)
    assert applied[0][0] == CFG.actuator.v_max_mps and applied[2][1] == -CFG.actuator.w_max_rps
    ps = world.poses()
    assert math.isclose(ps[0].x, 0.1 * CFG.actuator.v_max_mps) and math.isclose(ps[1].x, -1.95)
    assert math.isclose(ps[2].theta, math.pi / 2 - 0.1 * CFG.actuator.w_max_rps)
    assert math.isclose(world.stamp, 0.1) and world.render(1).stamp == world.stamp


@pytest.mark.parametrize("env", ["oval", "outdoor"])
def test_every_scenery_shape_is_in_the_world(env):
    """pybullet silently keeps only 16 shapes per createVisualShapeArray: none may be lost."""
    import pybullet as p

    from fovguard.sim.worlds.scene import Builder

    requested = []
    real_array = Builder._array

    def counting(self, kinds, items, rgba, texture):
        requested.append(len(items))
        return real_array(self, kinds, items, rgba, texture)

    Builder._array = counting
    try:
        world = World(env, load_config(), 1)
    finally:
        Builder._array = real_array
    try:
        n_bodies = p.getNumBodies(physicsClientId=world.client)
        ids = [p.getBodyUniqueId(k, physicsClientId=world.client) for k in range(n_bodies)]
        held = sum(len(p.getVisualShapeData(b, physicsClientId=world.client)) for b in ids if b not in world.bodies)
        assert sum(requested) > 16 * 2  # the worlds do build arrays larger than one body holds
        assert held >= sum(requested)
    finally:
        world.close()
