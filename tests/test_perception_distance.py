"""Double-bounding-box distance estimator on frames rendered by the simulator.

The distance step takes the MLP's bearing as its hint for (re)initialisation. To test the
distance step alone, the hint here comes from a perfect classifier (the class centre of the
true label, computed from the poses); everything else (tracker, detection, depth) sees only
the rendered RGB-D frames.
"""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from fovguard.agents.perception.distance import (
    DistanceEstimator,
    Intrinsics,
    ScaledTracker,
    box_range,
    detect_leader,
    inner_box,
    make_tracker,
    seen_through,
    sigma_clipped_mean,
    too_near_bound,
)
from fovguard.agents.perception.temporal import TemporalFilter
from fovguard.common.config import load_config
from fovguard.common.geometry import PairState, Pose, follower_pose_for, pair_state
from fovguard.common.labels import BearingClasses
from fovguard.deploy.experiments.drive import DriveSpec, drive, drive_scores
from fovguard.sim.world import World

CFG = load_config()
CLASSES = BearingClasses.from_config(CFG.camera, CFG.estimator)
STRIP = CFG.perception.bearing_tol_classes * CLASSES.width_rad


def test_inner_box_is_half_size_and_centred():
    assert inner_box((100, 40, 140, 80)) == (110, 50, 130, 70)


def test_sigma_clipping_removes_background():
    rng = np.random.default_rng(0)
    fg = rng.normal(2.0, 0.01, 700)
    bg = rng.normal(6.0, 0.05, 300)
    mean, kept = sigma_clipped_mean(np.concatenate([fg, bg]), 2.0, 5)
    assert mean == pytest.approx(2.0, abs=0.01) and kept <= 700
    assert np.concatenate([fg, bg]).mean() > 3.0  # the plain mean would be far off


def test_depth_to_range_correction_off_axis():
    """A flat wall at z = 2 m seen off-axis: range = z / cos(bearing), plus the face offset."""
    cam = Intrinsics.for_frame(CFG.camera, 320, 240)
    depth = np.full((240, 320), 2.0, np.float32)
    box = (10, 100, 30, 140)
    L, n = box_range(depth, box, cam, CFG.perception)
    phi = cam.bearing_of_column(20.0)
    assert n == 10 * 20
    assert L == pytest.approx(2.0 / math.cos(phi) + CFG.perception.leader_face_offset_m, abs=2e-3)


def test_too_few_depth_pixels_is_no_number():
    cam = Intrinsics.for_frame(CFG.camera, 320, 240)
    depth = np.full((240, 320), np.nan, np.float32)
    L, n = box_range(depth, (100, 100, 140, 140), cam, CFG.perception)
    assert math.isnan(L) and n == 0


@pytest.fixture(scope="module")
def oval_world():
    with World("oval", CFG, 2, seed=0) as w:
        yield w


def _oracle_hint_estimator(world):
    de = DistanceEstimator(CFG.camera, CFG.perception, STRIP)
    filt = TemporalFilter(CFG.estimator.k_f)

    def estimate(rgb, depth):
        leader, follower = world.poses()
        st = pair_state(leader, follower, CFG.controller.d_m)
        hint = CLASSES.centre(CLASSES.label(st.phi, st.L, world.leader_box(1) is not None))
        r = de.update(rgb, depth, hint)
        return SimpleNamespace(L_raw=r.L, phi_raw=hint, L=filt.update(r.L), phi=hint, status=r.status,
                               in_view=math.isfinite(r.L) and math.isfinite(hint), timings_ms={"total": 0.0})
    return estimate


def test_tracks_leader_and_reports_loss(oval_world):
    spec = DriveSpec(n_frames=210, seed=2, alpha_amp_rad=0.3, leave_view=(90, 140))
    r = drive(oval_world, _oracle_hint_estimator(oval_world), spec, CFG, progress=False)
    assert r["skipped"] == 0
    s = drive_scores(r, CFG)
    assert s["truly_in_view"] > 100
    assert s["measured_fraction"] > 0.95, s
    assert s["L_mae_raw_m"] < 0.05, s
    inside = r["visible"] & r["in_view"]
    assert np.max(np.abs(r["L_raw"][inside] - r["L"][inside])) < 0.25
    # the leader leaves the view: never a number, and the loss is reported
    gone = ~r["visible"]
    assert gone.sum() > 20
    assert np.all(np.isnan(r["L_raw"][gone]))
    assert set(r["status"][gone]) <= {"not_in_view", "track_lost"}
    first_gone = int(np.flatnonzero(gone)[0])
    assert r["status"][first_gone] in ("not_in_view", "track_lost")
    # and comes back: re-initialised from the bearing hint and the depth image, then tracked
    after = np.arange(len(gone)) > np.flatnonzero(gone)[-1]
    assert "reinit" in set(r["status"][after])
    assert np.mean(np.isin(r["status"][after], ("ok", "too_near"))) > 0.8
    near = r["status"] == "too_near"  # the drive ends at 0.70 m, the leader's face at the camera's minimum depth
    assert np.all(np.abs(r["L_raw"][near] - r["L"][near]) < 0.05)


def test_scaled_tracker_is_csrt_on_the_enlarged_frame_in_frame_pixels(oval_world):
    """A 160 px frame is tracked as CSRT tracks it enlarged to 320 px; boxes come back halved."""
    import cv2

    route, frames, box = oval_world.route, [], None
    for j in range(15):
        leader = route.pose_at(0.01 * j + 1.6)
        oval_world.set_poses([leader, follower_pose_for(leader, PairState(1.5, 0.1 * math.sin(0.05 * j), 0.0),
                                                        CFG.controller.d_m)])
        frames.append(oval_world.render(1, 160, 120).rgb)
        box = box or oval_world.leader_box(1)
    scaled = ScaledTracker(CFG.perception, frames[0], box)
    assert scaled.k == 2
    plain = make_tracker(CFG.perception)
    big = [cv2.resize(f, (320, 240), interpolation=cv2.INTER_LINEAR) for f in frames]
    plain.init(big[0], tuple(2 * v for v in (box[0], box[1], box[2] - box[0], box[3] - box[1])))
    for f, b in zip(frames[1:], big[1:]):
        ok_s, xywh_s = scaled.update(f)
        ok_p, xywh_p = plain.update(b)
        assert ok_s == ok_p
        np.testing.assert_allclose(xywh_s, np.asarray(xywh_p) / 2.0)
    one = ScaledTracker(CFG.perception, cv2.resize(frames[0], (320, 240)), tuple(2 * v for v in box))
    assert one.k == 1


@pytest.mark.parametrize("env", ["oval", "outdoor"])
def test_detection_at_fixed_geometries(env):
    """Initialisation from depth alone finds the leader across distances and bearings."""
    cam = Intrinsics.for_frame(CFG.camera, CFG.camera.width_px, CFG.camera.height_px)
    errors = []
    with World(env, CFG, 2) as w:
        leader = w.route.pose_at(5.0)
        for L in (0.8, 1.5, 2.5, 3.9):  # below ~0.7 m the near face is closer than D_min: no depth
            for phi in (-0.4, 0.0, 0.3):
                f = follower_pose_for(leader, PairState(L, 0.2, phi), CFG.controller.d_m)
                w.set_poses([leader, f])
                frame = w.render(1)
                de = DistanceEstimator(CFG.camera, CFG.perception, STRIP)
                reading = de.update(frame.rgb, frame.depth, CLASSES.centre(CLASSES.label(phi)))
                assert reading.status == "reinit", (L, phi, reading)
                truth = w.leader_box(1)
                # detected box overlaps the true one
                ix = min(reading.box[2], truth[2]) - max(reading.box[0], truth[0])
                assert ix > 0.6 * (truth[2] - truth[0])
                errors.append(abs(reading.L - L))
    assert np.mean(errors) < 0.05 and max(errors) < 0.12, errors
    assert cam.width == CFG.camera.width_px


def test_redetection_continues_the_last_range_when_two_robots_stand_in_line():
    """In a chain the robot ahead of the leader stands in the same strip, 1.6 m further, and
    looks the same: re-detection must pick the one whose range continues the lost track."""
    with World("oval", CFG, 3) as w:
        follower = w.route.pose_at(2.0)
        # leader (robot 1) 1.6 m ahead and a little left, robot 0 3.2 m ahead and a little right
        fx, fy = follower.x + CFG.controller.d_m, follower.y
        lead = Pose(fx + 1.6 + 0.1, fy + 0.10, 0.0)
        ahead = Pose(fx + 3.2 + 0.1, fy - 0.15, 0.0)
        w.set_poses([ahead, lead, follower])
        frame = w.render(2)
        cam = Intrinsics.for_frame(CFG.camera, CFG.camera.width_px, CFG.camera.height_px)
        hint = 0.0  # the MLP's class centre can sit between the two
        ranges = {}
        for expect in (1.6, 3.2):
            box = detect_leader(frame.depth, hint, cam, CFG.perception,
                                (CFG.camera.depth_min_m, CFG.camera.depth_max_m), STRIP, expect_range_m=expect)
            assert box is not None
            ranges[expect] = box_range(frame.depth, box, cam, CFG.perception)[0]
        assert abs(ranges[1.6] - 1.6) < 0.15 and abs(ranges[3.2] - 3.2) < 0.2, ranges


def ground_depth(cam: Intrinsics) -> np.ndarray:
    """A frame of the flat ground alone: its depth per row, NaN outside [D_min, D_max] and for the sky."""
    rows = np.arange(cam.height) + 0.5 - cam.height / 2
    with np.errstate(divide="ignore"):
        z = np.where(rows > 0, cam.f * cam.mount_height_m / rows, np.nan)
    z[(z < CFG.camera.depth_min_m) | (z > CFG.camera.depth_max_m)] = np.nan
    return np.repeat(z[:, None], cam.width, axis=1).astype(np.float32)


def robot_block(depth: np.ndarray, cam: Intrinsics, z: float, u: float) -> None:
    """Paint a robot-sized object standing on the ground z [m] ahead, centred on column u, into depth."""
    bw, bh = cam.f * CFG.perception.leader_width_m / z, cam.f * CFG.perception.leader_height_m / z
    foot = int(cam.height / 2 + cam.f * cam.mount_height_m / z)
    depth[int(foot - bh):foot, int(u - bw / 2):int(u + bw / 2)] = z


def test_detection_takes_the_nearer_of_two_far_robots_when_the_bearing_sits_between_them():
    """At long range the leader and the robot ahead of it are a few pixels wide and the MLP's class centre
    can sit nearer the robot ahead. The leader always stands in front of the robot it follows: with no range
    to continue, the nearer box is taken (with a preference of 0.05 per metre a drive tracked the robot ahead
    at 4-8 m)."""
    cam = Intrinsics.for_frame(CFG.camera, CFG.camera.width_px, CFG.camera.height_px)
    depth = ground_depth(cam)
    robot_block(depth, cam, 5.0, 70.0)  # the leader
    robot_block(depth, cam, 6.6, 86.0)  # the robot ahead, 1.6 m further
    u_hint = 80.0  # 1.6 leader widths from the leader, 1.3 widths of the robot ahead from it
    box = detect_leader(depth, cam.bearing_of_column(u_hint), cam, CFG.perception,
                        (CFG.camera.depth_min_m, CFG.camera.depth_max_m), STRIP)
    assert box is not None and box[0] <= 70 < box[2], box
    assert box_range(depth, box, cam, CFG.perception)[0] < 5.5  # the leader's L, not the robot ahead's 6.7 m


def test_a_leader_closer_than_the_minimum_depth_reads_the_bound_not_the_scenery_behind_it():
    """The leader at 1 m is measured; the next frames it stands inside the camera's minimum depth (its pixels
    have no depth, nor has the ground it hides) and a robot-sized object 5 m further stands beside it, inside
    the strip. While the MLP sees the leader at a bearing where the camera cannot range, the reading is the
    largest L such a leader can have (its face at D_min: 0.7 m ahead), status too_near, never the object
    (the old re-detection gave ~6 m: a calibration drive scored a 5.5 m error over 6 s; a chain drive took the
    robot ahead for a leader at 0.7 m), also when the MLP lost the leader in between; once the ground shows
    at the bearing, the object is taken, but not a frame after a reading of 0.7 m."""
    cam_cfg = CFG.camera
    w, h = cam_cfg.width_px, cam_cfg.height_px
    cam = Intrinsics.for_frame(cam_cfg, w, h)
    rgb = np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8)
    near = ground_depth(cam)
    robot_block(near, cam, 1.0, w / 2)
    behind = ground_depth(cam)
    beside = w / 2 + 0.3 * w + 4
    robot_block(behind, cam, 6.0, beside)  # the object shows beside the leader, inside the strip
    behind[int(h / 2) - 30:, np.abs(np.arange(w) - w / 2) < 0.3 * w] = np.nan  # the leader, too close to measure
    est = DistanceEstimator(cam_cfg, CFG.perception, strip_rad=1.0)
    first = est.update(rgb, near, 0.0)
    assert first.status == "reinit" and abs(first.L - 1.1) < 0.05
    bound = cam_cfg.depth_min_m + CFG.perception.leader_face_offset_m
    later = [est.update(rgb, behind, 0.0) for _ in range(10)]
    assert all(r.status == "too_near" and r.L == pytest.approx(bound) for r in later), [(r.status, r.L) for r in later]
    est.seen_since = False  # the MLP lost the leader in between: the object could be it...
    assert est.update(rgb, behind, 0.0).status == "too_near"  # ...but not while something too near stands there
    clear = ground_depth(cam)
    robot_block(clear, cam, 6.0, beside)
    assert est.update(rgb, clear, 0.0).status == "implausible"  # the leader at 0.7 m cannot be 6 m away a frame on
    est.seen_since = False
    assert est.update(rgb, clear, 0.0).L > 5.5


def test_the_too_near_bound_grows_off_axis():
    """Depth is along the optical axis: a face at D_min off axis by phi is D_min / cos(phi) away."""
    assert too_near_bound(0.0, 0.6, 0.1) == pytest.approx(0.7)
    assert too_near_bound(0.5, 0.6, 0.1) == pytest.approx(0.6 / math.cos(0.5) + 0.1)
    assert too_near_bound(-0.5, 0.6, 0.1) == too_near_bound(0.5, 0.6, 0.1)


def test_a_box_seen_between_the_wheels_of_a_too_near_leader_is_not_the_leader():
    """seen_through: a robot-sized box with ground in front of it is an object on the ground; the same box
    with no depth below it (a leader closer than D_min covers that ground) is seen past something nearer."""
    cam_cfg = CFG.camera
    w, h = cam_cfg.width_px, cam_cfg.height_px
    cam = Intrinsics.for_frame(cam_cfg, w, h)
    depth = ground_depth(cam)
    foot = int(h / 2 + cam.f * cam.mount_height_m / 2.3)
    box = (70, foot - 9, 76, foot)
    depth[box[1]:box[3], box[0]:box[2]] = 2.3
    args = (depth, (box[0], box[2]), box[3], cam, cam_cfg.depth_min_m, CFG.perception.seen_through_share)
    assert not seen_through(*args)
    depth[box[3]:, 60:90] = np.nan  # a leader at 0.5 m between the camera and that ground
    assert seen_through(*args)
