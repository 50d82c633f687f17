"""Robot cameras never hang pybullet's tiny renderer on a face lying in the camera plane
(sim.plane_guard). Renders run in a subprocess (this file run as a script) with a timeout, so a
regression fails instead of hanging the suite."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run_script(*args: str, timeout: float) -> dict:
    res = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True, timeout=timeout,
                         cwd=ROOT)
    assert res.returncode == 0, res.stderr[-1500:]
    return json.loads(res.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------- the guard itself (no rendering)

def test_guard_flags_exactly_the_faces_lying_in_the_camera_plane():
    from fovguard.sim import plane_guard as pg

    faces = pg.box_faces((0.0, -10.5), (7.0, 1.2), 0.0)  # the oval pit building's footprint
    eye = (-7.0000005, -5.0)  # the reproducer's optical centre: on the end face's plane x = -7
    assert pg.hazard(faces, eye, 0.0) and pg.hazard(faces, eye, math.pi)
    assert not pg.hazard(faces, eye, 1e-3)  # turned: the face's far end is 5 mm off the plane
    assert not pg.hazard(faces, (-7.001, -5.0), 0.0)  # 1 mm off the plane
    assert not pg.hazard(faces, (-3.0, -5.0), 0.0)
    shift = pg.eye_shift(faces, eye, 0.0)
    assert shift == 2 * pg.BAND_M and not pg.hazard(faces, (eye[0] + shift, eye[1]), 0.0)
    assert pg.eye_shift(faces, (-3.0, -5.0), 0.0) == 0.0
    # A second face just ahead of the first one's plane: the forward shift would put it in the
    # plane, so the guard shifts backwards.
    both = np.concatenate([faces, pg.box_faces((-7.0 + 2 * pg.BAND_M - 0.5, -12.0), (0.5, 0.2), 0.0)])
    assert pg.eye_shift(both, eye, 0.0) == -2 * pg.BAND_M


@pytest.mark.parametrize("env", ["oval", "outdoor"])
def test_every_rendered_box_side_and_gable_end_of_the_scenery_is_guarded(env):
    """Each box pybullet holds (its reported size and pose) has its four sides in the guard's
    face list, and each roof mesh its two gable ends."""
    from fovguard.common.config import load_config
    from fovguard.sim import plane_guard as pg
    from fovguard.sim.world import World

    with World(env, load_config(), 2, 88, 88) as w:
        shapes = [v for b in range(p.getNumBodies(physicsClientId=w.client))
                  if (uid := p.getBodyUniqueId(b, physicsClientId=w.client)) not in w.bodies
                  for v in p.getVisualShapeData(uid, physicsClientId=w.client)]
        faces = w._static_faces
    keys = {tuple(np.round(np.sort(f, axis=0).ravel(), 4)) for f in faces}
    boxes = [v for v in shapes if v[2] == p.GEOM_BOX]
    assert len(boxes) > 20
    for v in boxes:
        yaw = p.getEulerFromQuaternion(v[6])[2]
        for f in pg.box_faces(v[5][:2], (v[3][0] / 2, v[3][1] / 2), yaw):
            assert tuple(np.round(np.sort(f, axis=0).ravel(), 4)) in keys, (v, f)
    roofs = sum(v[2] == p.GEOM_MESH for v in shapes)
    assert (roofs > 0) == (env == "outdoor")
    assert len(faces) >= 4 * len(boxes) + 2 * roofs


# ---------------------------------------------------------------- renders (subprocess + timeout)

def test_reproducer_pose_renders_and_the_guard_engages():
    """The pose of the 3-robot lockstep launch at t = 10.3 s: robot 2's eye on the plane of the
    oval pit building's end face (x = -7 m, heading 0) looped for ever in TinyRender::triangle."""
    out = _run_script("reproducer", timeout=120)
    assert out["rendered"] == [1, 2]
    assert out["plane_shifts"] == 1  # robot 2's render only
    assert out["leader_box_2"] is not None  # robot 1 is seen 1.6 m ahead
    assert out["pit_building_px"] > 0  # and the hazardous building is still drawn
    assert abs(out["depth_at_leader_2"] - out["expected_depth_2"]) < 0.02


def test_randomised_sweep_over_both_worlds_routes_and_resolutions_completes():
    """Random follower poses along the whole route of both worlds at 320x240 and 160x120, plus
    the structured poses that hit faces exactly: eyes on scenery face planes with the heading
    along the face normal, and lockstep poses on 1 cm steps with heading exactly 0 or pi."""
    out = _run_script("sweep", "--seed", "7", "--random", "120", "--on-plane", "60", "--lockstep", "40",
                      timeout=240)
    for key, rec in out.items():
        assert rec["renders"] == 120 + 2 * 60 + 2 * 40, key
        assert rec["plane_shifts"] >= rec["on_plane"] == 2 * 60, key  # the guard caught every on-plane pose


@pytest.mark.slow
def test_exhaustive_sweep_over_every_face_plane_and_a_1cm_lockstep_grid():
    out = _run_script("sweep", "--seed", "1", "--random", "1500", "--on-plane", "-1", "--lockstep", "1400",
                      timeout=3000)
    for key, rec in out.items():
        assert rec["plane_shifts"] >= rec["on_plane"], key


# ---------------------------------------------------------------- script side

def _reproducer() -> dict:
    from fovguard.common.config import FovguardConfig
    from fovguard.common.geometry import Pose, pair_state
    from fovguard.common.unicycle import integrate_unicycle
    from fovguard.sim.robot import LENGTH_M
    from fovguard.sim.world import World

    cfg = FovguardConfig()
    w = World("oval", cfg, 3)
    last = [Pose(-3.91, -5.0, 0.0), Pose(-5.51000029, -5.0, 0.0), Pose(-7.1100005, -5.0, 0.0)]
    w.set_poses([integrate_unicycle(ps, np.array([0.3, 0.0]), 1 / 30) for ps in last])
    rendered = []
    for i in (1, 2):
        frame = w.render(i)
        rendered.append(i)
    raw = w._last[2]
    box = w.leader_box(2)
    x0, y0, x1, y1 = box
    ps = w.poses()
    L = pair_state(ps[1], ps[2], cfg.controller.d_m).L
    mask = raw.seg[y0:y1, x0:x1] == w.bodies[1]
    # The pit building: the body whose box is 14 x 2.4 x 2.4 m (the oval world's only one).
    ids = [p.getBodyUniqueId(k, physicsClientId=w.client) for k in range(p.getNumBodies(physicsClientId=w.client))]
    pit = next(b for b in ids if any(tuple(round(x, 3) for x in sh[3]) == (14.0, 2.4, 2.4)
                                     for sh in p.getVisualShapeData(b, physicsClientId=w.client)))
    return {"rendered": rendered, "plane_shifts": w.plane_shifts, "leader_box_2": box,
            "pit_building_px": int(np.count_nonzero(raw.seg == pit)),
            "depth_at_leader_2": float(np.nanmedian(frame.depth[y0:y1, x0:x1][mask])),
            "expected_depth_2": L - LENGTH_M / 2}  # the leader's back face, straight ahead


def _sweep(seed: int, n_random: int, n_on_plane: int, n_lockstep: int) -> dict:
    """Render robot 1 of a 3-robot chain at many poses; n_on_plane < 0 takes every face plane."""
    from tqdm import tqdm

    from fovguard.common.config import FovguardConfig
    from fovguard.common.geometry import Pose
    from fovguard.sim.world import World

    cfg = FovguardConfig()
    d = cfg.controller.d_m
    out = {}
    for env in ("oval", "outdoor"):
        w = World(env, cfg, 3)
        rng = np.random.default_rng(seed)
        route, lat_max = w.route, w.spec.drive_lateral_m

        def chain(follower: Pose) -> list[Pose]:
            """Leader 0.6-4 m ahead at a random bearing, its leader beyond it; robot 1 = follower."""
            ps = [follower]
            for _ in range(2):
                r, b = rng.uniform(0.6, 4.0), rng.normal(0.0, 0.5)
                f = ps[-1]
                ps.append(Pose(f.x + r * math.cos(f.theta + b), f.y + r * math.sin(f.theta + b),
                               f.theta + rng.normal(0.0, 0.5)))
            return [ps[1], ps[0], ps[2]]  # robot 0 = the leader of robot 1; robot 2 elsewhere

        poses: list[Pose] = []
        for _ in range(n_random):  # anywhere along the route, exact route heading 30 % of the time
            s = rng.uniform(0.0, route.length_m)
            base = route.pose_at(s)
            lat = rng.uniform(-lat_max, lat_max)
            th = base.theta + (0.0 if rng.random() < 0.3 else rng.normal(0.0, 0.6))
            poses.append(Pose(base.x + lat * math.sin(base.theta), base.y - lat * math.cos(base.theta), th))
        faces = w._static_faces
        picks = range(len(faces)) if n_on_plane < 0 else rng.choice(len(faces), n_on_plane, replace=False)
        on_plane = 0
        for k in picks:  # eye on a face's plane, >= 3 m beside the face, looking along its normal
            a, b = faces[k]
            span = float(np.linalg.norm(b - a))
            u = (b - a) / span
            for _ in range(50):
                off = rng.uniform(3.0, 12.0)
                e = a - u * off if rng.random() < 0.5 else b + u * off
                q = route.pose_at(route.project(float(e[0]), float(e[1])))
                if math.hypot(e[0] - q.x, e[1] - q.y) < lat_max:
                    break
            for side in (1.0, -1.0):  # either side of the plane, by 0-4e-7 m (float32 rounding)
                n = side * np.array([u[1], -u[0]])
                eye = e + n * rng.uniform(0.0, 4e-7)
                th = math.atan2(-n[1], -n[0])
                poses.append(Pose(float(eye[0]) - d * math.cos(th), float(eye[1]) - d * math.sin(th), th))
                on_plane += 1
        S = cfg.scenario.route_straight_m
        for k in range(n_lockstep):  # 1 cm lockstep steps on both straights, heading exactly 0 / pi
            x = -S / 2 + (k * 0.01 + 0.01 * rng.integers(0, 100)) % S
            poses += [Pose(x - d, -cfg.scenario.route_radius_m, 0.0), Pose(x + d, cfg.scenario.route_radius_m, math.pi)]
        for wh in ((320, 240), (160, 120)):
            shifts0, t0 = w.plane_shifts, time.perf_counter()
            for ps in tqdm(poses, desc=f"{env} {wh[0]}x{wh[1]}", file=sys.stderr, mininterval=2.0):
                w.set_poses(chain(ps))
                w.render(1, *wh)
            out[f"{env} {wh[0]}x{wh[1]}"] = {"renders": len(poses), "on_plane": on_plane,
                                             "plane_shifts": w.plane_shifts - shifts0,
                                             "seconds": round(time.perf_counter() - t0, 2)}
        w.close()
    return out


if __name__ == "__main__":
    import argparse

    sys.path.insert(0, str(ROOT))
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=["reproducer", "sweep"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--random", type=int, default=100)
    ap.add_argument("--on-plane", type=int, default=50)
    ap.add_argument("--lockstep", type=int, default=50)
    a = ap.parse_args()
    res = _reproducer() if a.what == "reproducer" else _sweep(a.seed, a.random, a.on_plane, a.lockstep)
    print(json.dumps(res))
