"""Labelled bearing datasets: sample pair geometries across a world, render, label, store.

Sampling (world frame, metres, radians):
- follower: 75 % near the route (any arc length, lateral offset within the drivable band),
  25 % anywhere in the inner 80 % of the world's ground square; heading along the route +-0.6 rad (either direction)
  half of the time, uniform otherwise; never inside scenery.
- target class: exactly balanced over the n + 1 classes (the chunk's running index mod n + 1).
  In-view class k: phi uniform in interval k, L in [D_min, D_max] (65 % in [D_min, 4 m]).
  Not-in-view: 50 % out of angle (|phi| > psi_max, half of them within 0.35 rad of the edge),
  25 % too close (L in [0.3, D_min)), 25 % too far (L in (D_max, 12 m]), phi in the FOV.
- leader heading: uniform (alpha uniform in [-pi, pi)); the leader is never inside scenery,
  so it can stand behind walls, fences or trees and be hidden.
- robot ahead: for AHEAD_SHARE of the in-view targets a third robot is placed where the leader's
  own leader would in a chain (pair state from the leader uniform in common.mission.CHAIN_AHEAD),
  on free ground and farther from the follower than the leader, so it never hides it (a leader
  facing its follower has no such place: about half of the in-view images get one); often in
  view beside or behind the leader, as robot 0 is in robot 2's camera. The label stays the
  leader's: the classifier learns to read the nearer robot of the two. Not-in-view targets get
  none, so that class never shows a robot that is not the leader as a stand-in for it.
The stored label is BearingClasses.label(phi, L, visible) with visible = the leader has at
least sim.world.min_visible_px pixels in the segmentation mask; a hidden leader is therefore
class n whatever its target was, and the meta records why each not-in-view image is one.

Images are rendered at cfg.camera.mlp_width_px x mlp_height_px (the resolution robots feed the
MLP at run time) and passed through common.image.to_model_input before storage. Chunk k draws
from SeedSequence(seed, spawn_key=(split index, k)), so a dataset depends only on (env, split,
seed, n, config), not on the number of workers, and train and test never share a stream.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fovguard.common.config import FovguardConfig
from fovguard.common.geometry import PairState, Pose, front_point, leader_pose_for, pair_state, wrap_angle
from fovguard.common.image import to_model_input
from fovguard.common.labels import BearingClasses
from fovguard.common.mission import CHAIN_AHEAD
from fovguard.common.shards import SPLITS, write_meta, write_shard
from fovguard.sim.camera import RawImage
from fovguard.sim.world import World, min_visible_px
from fovguard.sim.worlds.scene import WorldSpec, route_frame

CHUNK = 250  # images per shard
NEAR_SHARE = 0.65  # share of in-range distances in [D_min, NEAR_MAX_M]
NEAR_MAX_M = 4.0
TOO_CLOSE_M = 0.3
TOO_FAR_M = 12.0
REASONS = ("out_of_angle", "out_of_range", "hidden")
MAX_TRIES = 10_000  # rejection-sampling attempts before giving up on a world
AHEAD_SHARE = 0.75  # share of in-view targets a robot ahead is placed for (about 2/3 of them find a place)
AHEAD_TRIES = 20  # placements of the robot ahead tried before rendering without one
AHEAD, LEADER, FOLLOWER = 0, 1, 2  # robot indices in a dataset world
HIDDEN_BEHIND_M = 20.0  # an absent robot ahead stands this far behind the follower's camera


@dataclass(frozen=True)
class PairSample:
    follower: Pose
    leader: Pose
    phi: float  # [rad]
    L: float  # [m]
    alpha: float  # [rad]
    ahead: Pose | None = None  # the robot ahead of the leader, when there is one


def _distance(rng: np.random.Generator, classes: BearingClasses) -> float:
    if rng.random() < NEAR_SHARE:
        return float(rng.uniform(classes.depth_min_m, min(NEAR_MAX_M, classes.depth_max_m)))
    return float(rng.uniform(min(NEAR_MAX_M, classes.depth_max_m), classes.depth_max_m))


def target_geometry(rng: np.random.Generator, classes: BearingClasses, target: int) -> tuple[float, float]:
    """(phi [rad], L [m]) drawn for a target class (n = not in view)."""
    psi = classes.psi_max_rad
    if target < classes.n:
        c, w = classes.centre(target), classes.width_rad
        return float(rng.uniform(c - w / 2, c + w / 2)), _distance(rng, classes)
    r = rng.random()
    sign = 1.0 if rng.random() < 0.5 else -1.0
    if r < 0.5:
        hi = psi + 0.35 if rng.random() < 0.5 else math.pi
        phi = sign * float(rng.uniform(psi + 1e-4, hi))
        return phi, _distance(rng, classes)
    phi = float(rng.uniform(-psi, psi))
    if r < 0.75:
        return phi, float(rng.uniform(TOO_CLOSE_M, classes.depth_min_m - 1e-4))
    return phi, float(rng.uniform(classes.depth_max_m + 1e-4, TOO_FAR_M))


def follower_pose(rng: np.random.Generator, spec: WorldSpec) -> Pose:
    """A follower pose on free ground (see the module docstring for the distribution)."""
    route = spec.route
    for _ in range(MAX_TRIES):
        if rng.random() < 0.75:
            s = float(rng.uniform(0.0, route.length_m))
            inner = min(spec.drive_lateral_m, route.radius_m - 0.3)
            x, y, th = route_frame(route, s, float(rng.uniform(-inner, spec.drive_lateral_m)))
        else:
            x, y = (float(v) for v in rng.uniform(-0.8 * spec.extent_m, 0.8 * spec.extent_m, 2))
            th = route.pose_at(route.project(x, y)).theta
        if rng.random() < 0.5:
            th = th + float(rng.normal(0.0, 0.6)) + (math.pi if rng.random() < 0.5 else 0.0)
        else:
            th = float(rng.uniform(-math.pi, math.pi))
        if not spec.footprints.blocked(x, y, 0.2):
            return Pose(x, y, float(wrap_angle(th)))
    raise RuntimeError(f"world {spec.name}: no free follower position in {MAX_TRIES} tries")


def sample_pair(rng: np.random.Generator, spec: WorldSpec, classes: BearingClasses, d: float,
                target: int, ahead_share: float = AHEAD_SHARE) -> PairSample:
    """Follower and leader poses whose geometry aims at `target` (the label may still differ
    when the leader turns out hidden), and for ahead_share of in-view targets a robot ahead
    (ahead_share 0 draws nothing for it: the stream of a dataset without robots ahead)."""
    for _ in range(MAX_TRIES):
        f = follower_pose(rng, spec)
        phi, L = target_geometry(rng, classes, target)
        beta = f.theta + phi
        fx, fy = front_point(f, d)
        lx, ly = fx + L * math.cos(beta), fy + L * math.sin(beta)
        if math.hypot(lx, ly) > 0.85 * spec.extent_m or spec.footprints.blocked(lx, ly, 0.15):
            continue
        if math.hypot(lx - f.x, ly - f.y) < 0.3:
            continue
        leader = Pose(lx, ly, float(wrap_angle(rng.uniform(-math.pi, math.pi))))
        st = pair_state(leader, f, d)
        wanted = ahead_share > 0 and target < classes.n and rng.random() < ahead_share
        ahead = robot_ahead(rng, spec, f, leader, d) if wanted else None
        return PairSample(f, leader, st.phi, st.L, st.alpha, ahead)
    raise RuntimeError(f"world {spec.name}: no free leader position for class {target} in {MAX_TRIES} tries")


def robot_ahead(rng: np.random.Generator, spec: WorldSpec, follower: Pose, leader: Pose, d: float) -> Pose | None:
    """A pose for the leader's own leader (CHAIN_AHEAD from the leader) on free ground, inside
    the world and at least 0.3 m farther from the follower's front point than the leader; None
    when AHEAD_TRIES draws find none."""
    a = CHAIN_AHEAD
    fx, fy = front_point(follower, d)
    near = math.hypot(leader.x - fx, leader.y - fy)
    for _ in range(AHEAD_TRIES):
        st = PairState(float(rng.uniform(*a.L_range_m)), float(rng.uniform(-a.alpha_amp_rad, a.alpha_amp_rad)),
                       float(rng.uniform(-a.phi_amp_rad, a.phi_amp_rad)))
        q = leader_pose_for(leader, st, d)
        if (math.hypot(q.x, q.y) <= 0.85 * spec.extent_m and not spec.footprints.blocked(q.x, q.y, 0.15)
                and math.hypot(q.x - fx, q.y - fy) >= near + 0.3):
            return q
    return None


def absent_pose(follower: Pose) -> Pose:
    """Where a dataset world keeps the robot ahead when an image has none: behind the camera."""
    c, s = math.cos(follower.theta), math.sin(follower.theta)
    return Pose(follower.x - HIDDEN_BEHIND_M * c, follower.y - HIDDEN_BEHIND_M * s, follower.theta)


# ---- generation (one World per worker process) -------------------------------------------

_W: dict = {}


def dataset_world(env: str, cfg: FovguardConfig) -> World:
    """The world datasets are rendered in: robot ahead, leader and follower (AHEAD, LEADER,
    FOLLOWER), at the MLP's render resolution."""
    return World(env, cfg, 3, cfg.camera.mlp_width_px, cfg.camera.mlp_height_px)


def _init_worker(env: str, cfg: FovguardConfig, ahead_share: float) -> None:
    _W["world"] = dataset_world(env, cfg)
    _W["cfg"] = cfg
    _W["ahead_share"] = ahead_share
    _W["classes"] = BearingClasses.from_config(cfg.camera, cfg.estimator)


def labelled_renders(world: World, classes: BearingClasses, cfg: FovguardConfig, rng: np.random.Generator,
                     targets: np.ndarray,
                     ahead_share: float = AHEAD_SHARE) -> Iterator[tuple[PairSample, RawImage, int]]:
    """For each target class: the sampled pair, the follower's raw render (its mask is truth)
    and the label (sim.world.min_visible_px decides visibility)."""
    need = min_visible_px(world.width, world.height)
    d = cfg.controller.d_m
    for target in targets:
        smp = sample_pair(rng, world.spec, classes, d, int(target), ahead_share)
        world.set_poses([smp.ahead or absent_pose(smp.follower), smp.leader, smp.follower])
        raw = world.render_raw(FOLLOWER)
        visible = world.leader_pixels(FOLLOWER) >= need
        yield smp, raw, classes.label(smp.phi, smp.L, visible)


def render_chunk(world: World, classes: BearingClasses, cfg: FovguardConfig, rng: np.random.Generator,
                 targets: np.ndarray, ahead_share: float = AHEAD_SHARE) -> dict:
    """Render and label one image per target class; returns arrays and per-reason counts."""
    size = cfg.estimator.image_size_px
    n = len(targets)
    images = np.empty((n, size, size, 3), np.uint8)
    labels = np.empty(n, np.uint8)
    truth = {k: np.empty(n, np.float32) for k in ("phi", "L", "alpha")}
    reasons = dict.fromkeys(REASONS, 0)
    ahead = 0
    for j, (smp, raw, label) in enumerate(labelled_renders(world, classes, cfg, rng, targets, ahead_share)):
        labels[j] = label
        ahead += smp.ahead is not None
        if label == classes.not_in_view:
            if abs(smp.phi) > classes.psi_max_rad:
                reasons["out_of_angle"] += 1
            elif not classes.depth_min_m <= smp.L <= classes.depth_max_m:
                reasons["out_of_range"] += 1
            else:
                reasons["hidden"] += 1
        images[j] = to_model_input(raw.rgb, size)
        truth["phi"][j], truth["L"][j], truth["alpha"][j] = smp.phi, smp.L, smp.alpha
    return {"images": images, "labels": labels, "reasons": reasons, "robot_ahead": ahead, **truth}


def chunk_targets(start: int, n: int, n_outputs: int, rng: np.random.Generator) -> np.ndarray:
    """Target classes of images start..start+n-1: the running index mod n_outputs, shuffled."""
    return rng.permutation((start + np.arange(n)) % n_outputs)


def chunk_seed(seed: int, split: str, chunk: int) -> np.random.SeedSequence:
    return np.random.SeedSequence(seed, spawn_key=(SPLITS.index(split), chunk))


def chunk_plan(seed: int, split: str, chunk: int, start: int, n: int,
               n_outputs: int) -> tuple[np.random.Generator, np.ndarray]:
    """The generator chunk `chunk` (images start..start+n-1) renders from, and its targets."""
    rng = np.random.default_rng(chunk_seed(seed, split, chunk))
    return rng, chunk_targets(start, n, n_outputs, rng)


def _work(task: tuple[int, int, int, int, str, str]) -> tuple[int, int, str, list[int], dict, int]:
    index, start, n, seed, split, out = task
    world, classes, cfg = _W["world"], _W["classes"], _W["cfg"]
    rng, targets = chunk_plan(seed, split, index, start, n, classes.n_outputs)
    res = render_chunk(world, classes, cfg, rng, targets, _W["ahead_share"])
    name = write_shard(Path(out), index, res["images"], res["labels"], phi=res["phi"], L=res["L"], alpha=res["alpha"])
    counts = np.bincount(res["labels"], minlength=classes.n_outputs).tolist()
    return index, n, name, counts, res["reasons"], res["robot_ahead"]


def generate(env: str, n: int, split: str, seed: int, out: str | Path, cfg: FovguardConfig,
             workers: int | None = None, progress: bool = True, ahead_share: float | None = None) -> dict:
    """Generate n labelled images of world `env` into `out` (shards, then meta.json last), a robot
    ahead tried for ahead_share (default AHEAD_SHARE) of the in-view targets; returns the metadata. Output is identical
    whatever the number of workers."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    ahead_share = AHEAD_SHARE if ahead_share is None else ahead_share
    if not 0.0 <= ahead_share <= 1.0:
        raise ValueError(f"the robot-ahead share must be in [0, 1], got {ahead_share}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    classes = BearingClasses.from_config(cfg.camera, cfg.estimator)
    tasks = [(k, s, min(CHUNK, n - s), seed, split, str(out)) for k, s in enumerate(range(0, n, CHUNK))]
    workers = max(1, min(workers or os.cpu_count() or 1, len(tasks)))
    counts = np.zeros(classes.n_outputs, np.int64)
    reasons = dict.fromkeys(REASONS, 0)
    names: dict[int, str] = {}
    ahead = 0
    t0 = time.perf_counter()
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, initializer=_init_worker, initargs=(env, cfg, ahead_share)) as pool, \
            tqdm(total=n, unit="img", desc=f"dataset {env}/{split}", disable=not progress) as bar:
        for index, k_images, name, c, r, a in pool.imap_unordered(_work, tasks):
            names[index] = name
            ahead += a
            counts += np.asarray(c)
            for k in REASONS:
                reasons[k] += r[k]
            bar.update(k_images)
        pool.close()
        pool.join()  # workers exit cleanly (their CPU time is then accounted to this process)
    seconds = time.perf_counter() - t0
    cam = cfg.camera
    meta = {
        "env": env,
        "split": split,
        "seed": seed,
        "image_size": cfg.estimator.image_size_px,
        "n": n,
        "camera": {
            "width_px": cam.mlp_width_px,
            "height_px": cam.mlp_height_px,
            "hfov_rad": cam.hfov_rad,
            "mount_height_m": cam.mount_height_m,
            "depth_min_m": cam.depth_min_m,
            "depth_max_m": cam.depth_max_m,
            "front_offset_m": cfg.controller.d_m,
            "rgb_noise_std": cam.rgb_noise_std,
        },
        "classes": {
            "n": classes.n,
            "not_in_view": classes.not_in_view,
            "order": cfg.estimator.class_order,
            "psi_max_rad": classes.psi_max_rad,
            "width_rad": classes.width_rad,
        },
        "visibility_rule": f"leader visible when >= {min_visible_px(cam.mlp_width_px, cam.mlp_height_px)} "
                           f"pixels of it in the segmentation mask at {cam.mlp_width_px}x{cam.mlp_height_px}",
        "counts": counts.tolist(),
        "not_in_view_reasons": reasons,
        "robot_ahead": {"share": ahead_share, "images": ahead},
        "shards": [names[k] for k in sorted(names)],
        "workers": workers,
        "seconds": round(seconds, 2),
    }
    write_meta(out, meta)
    return meta
