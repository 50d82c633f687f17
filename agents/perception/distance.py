"""Distance L from the RGB-D frame: the paper's double bounding box, with track management.

Camera model: a pinhole at the follower's front point, horizontal FOV hfov, square pixels,
level optical axis mount_height_m above the ground (the same intrinsics the simulator and
the Rosbot's Astra use). Column k's centre is at u = k + 0.5; bearing atan((W/2 - u) / f),
positive to the left.

Double box: a CSRT tracker on the RGB frame gives the outer box; the inner box has half its
width and height and the same centre. Its valid depth pixels are turned into ranges, sigma
clipped (median centre, standard deviation, `sigma_clip` std, up to `sigma_iters` passes,
which removes the background seen past the leader's edges) and averaged. Pixels whose
point lies on the ground (height from depth and row below ground_clearance_m) are dropped
before clipping: a box that lags a receding leader would otherwise average the ground.
Corrections from the depth image to L:
  1. depth is z along the optical axis; the horizontal range of the point seen at column u
     is z * sqrt(1 + ((W/2 - u) / f)^2) (the camera is level, so the row does not enter);
  2. the inner box sees the leader's near face, not its centre: `leader_face_offset_m`
     (0.10 m, half the simulated Rosbot's 0.20 m length; seen at up to 60 degrees off its
     back the mean visible-face offset stays within 0.09..0.105 m) is added along the ray.
Initialisation and re-initialisation use no ground truth: the MLP's bearing picks a column
strip, depth pixels that stand above the ground (height from depth and row) and are not
taller than a robot form candidate clusters in range, and the cluster near that bearing
whose pixel size fits a robot at its range becomes the box (within redetect_memory_frames of
the last measurement, the one whose range continues it is preferred; while the MLP has seen the leader
in every frame since the last range, a candidate further from it than max_jump_m + max_range_rate_mps x
the time since is refused: the leader cannot have got there, and a leader closer than the camera's
minimum depth otherwise gave way to the scenery behind it). Nor may a box be one seen past something
closer than the minimum depth (seen_through: no depth on the ground in front of it), and while such a
thing stands at the MLP's bearing only a box holding that bearing may be the leader: a leader too
close to range otherwise gave way to the robot ahead of it, beside it or between its wheels. A track
is dropped, and reported,
when CSRT fails, the box leaves the frame, the inner box has too few depth pixels, the range
leaves [D_min, D_max] or jumps by more than max_jump_m, the box's size does not fit a robot
at that range, the box disagrees with the MLP bearing, or the MLP has seen no leader for
lost_after_frames frames. A dropped track never yields a number.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

from fovguard.common.config import CameraConfig, PerceptionConfig

Box = tuple[int, int, int, int]  # x0, y0, x1, y1 pixels, x1/y1 exclusive


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a W x H frame with the configured horizontal FOV."""

    width: int
    height: int
    f: float  # focal length [px], fx = fy
    mount_height_m: float

    @classmethod
    def for_frame(cls, cam: CameraConfig, width: int, height: int) -> "Intrinsics":
        return cls(width, height, (width / 2.0) / math.tan(cam.hfov_rad / 2.0), cam.mount_height_m)

    def column_of_bearing(self, phi: float) -> float:
        """Continuous column [px] of bearing phi [rad] (positive left)."""
        return self.width / 2.0 - self.f * math.tan(phi)

    def bearing_of_column(self, u: float) -> float:
        """Bearing [rad] of continuous column u [px]."""
        return math.atan((self.width / 2.0 - u) / self.f)


def sigma_clipped_mean(values: np.ndarray, sigma: float, iters: int) -> tuple[float, int]:
    """Mean of the values within sigma standard deviations of their median, iterated; (mean, kept)."""
    keep = values
    for _ in range(iters):
        if len(keep) < 3:
            break
        centre, std = float(np.median(keep)), float(keep.std())
        nxt = keep[np.abs(keep - centre) <= sigma * std] if std > 0 else keep
        if len(nxt) == len(keep):
            break
        keep = nxt
    return (float(keep.mean()) if len(keep) else math.nan), int(len(keep))


def inner_box(box: Box) -> Box:
    """The box of half the width and height with the same centre."""
    x0, y0, x1, y1 = box
    cx, cy, hw, hh = (x0 + x1) / 2.0, (y0 + y1) / 2.0, (x1 - x0) / 4.0, (y1 - y0) / 4.0
    return int(math.floor(cx - hw)), int(math.floor(cy - hh)), int(math.ceil(cx + hw)), int(math.ceil(cy + hh))


def box_range(depth: np.ndarray, box: Box, cam: Intrinsics, pc: PerceptionConfig) -> tuple[float, int]:
    """Double-box distance [m] from the front point to the leader's centre and the number of
    depth pixels it used; NaN when fewer than min_depth_px valid pixels remain."""
    x0, y0, x1, y1 = inner_box(box)
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, cam.width), min(y1, cam.height)
    if x1 <= x0 or y1 <= y0:
        return math.nan, 0
    z = depth[y0:y1, x0:x1]
    lateral = (cam.width / 2.0 - (np.arange(x0, x1) + 0.5)) / cam.f
    rows = (np.arange(y0, y1) + 0.5 - cam.height / 2.0)[:, None]
    with np.errstate(invalid="ignore"):
        above_ground = cam.mount_height_m - rows * z / cam.f > pc.ground_clearance_m
    r = (z * np.sqrt(1.0 + lateral**2)[None, :])[np.isfinite(z) & above_ground]
    if len(r) < pc.min_depth_px:
        return math.nan, int(len(r))
    mean, kept = sigma_clipped_mean(r.astype(np.float64), pc.sigma_clip, pc.sigma_iters)
    if kept < pc.min_depth_px:
        return math.nan, kept
    return mean + pc.leader_face_offset_m, kept


def _size_fits(box: Box, range_m: float, cam: Intrinsics, pc: PerceptionConfig) -> bool:
    """Does the box's pixel size fit a robot seen at range_m (loose bounds: partial views, turns)?"""
    w, h = box[2] - box[0], box[3] - box[1]
    z = max(range_m, 1e-3)
    w_lo, w_hi = 0.5 * cam.f * 0.7 * pc.leader_width_m / z, 1.6 * cam.f * 1.6 * pc.leader_width_m / z
    h_lo, h_hi = 0.5 * cam.f * pc.leader_height_m / z, 1.6 * cam.f * pc.leader_height_m / z
    return w_lo - 2 <= w <= w_hi + 3 and h_lo - 2 <= h <= h_hi + 3


def seen_through(depth: np.ndarray, cols: tuple[int, int], top_row: int, cam: Intrinsics, depth_min_m: float,
                 share: float) -> bool:
    """Does something closer than the camera's minimum depth [m] stand in columns cols = (u0, u1),
    below top_row? The ground in front of the camera, out to depth_min_m, has valid depth, and so has
    anything standing on it within range; when more than `share` of the pixels from top_row down to
    the row of the ground at depth_min_m have none, an object nearer than the camera can measure
    covers them. In a chain that is a leader too close to range, with the robot ahead of it beside
    it or showing through between its wheels: that robot must not be taken for it."""
    row_min = math.floor(cam.height / 2.0 + cam.f * cam.mount_height_m / depth_min_m)  # ground at depth_min_m
    band = depth[max(top_row, 0):min(row_min, cam.height), max(cols[0], 0):min(cols[1], cam.width)]
    return band.size > 0 and float(np.mean(np.isnan(band))) > share


def too_near_at(depth: np.ndarray, phi: float, cam: Intrinsics, depth_min_m: float, share: float) -> bool:
    """Does something closer than the camera's minimum depth [m] stand at bearing phi [rad]: seen_through
    of the three columns at phi from the horizon down?"""
    u = round(cam.column_of_bearing(phi))
    return seen_through(depth, (u - 1, u + 2), math.ceil(cam.height / 2.0), cam, depth_min_m, share)


def too_near_bound(phi: float, depth_min_m: float, face_offset_m: float) -> float:
    """The largest L [m] a leader at bearing phi [rad] can have when its face is nearer than depth_min_m
    along the optical axis: L < depth_min_m / cos(phi) + face_offset_m."""
    return depth_min_m / math.cos(phi) + face_offset_m


def detect_leader(depth: np.ndarray, phi_hint: float, cam: Intrinsics, pc: PerceptionConfig,
                  depth_range: tuple[float, float], strip_rad: float, expect_range_m: float = math.nan) -> Box | None:
    """Box of the robot-sized object standing near bearing phi_hint [rad], from depth alone.
    With expect_range_m (the range [m] the last track measured, face offset removed) a candidate
    is also scored by how far its range is from it, one unit per max_jump_m: in a chain the
    robot ahead of the leader stands in the same strip, 1.6 m further, and looks the same."""
    rows = (np.arange(cam.height) + 0.5 - cam.height / 2.0)[:, None]
    with np.errstate(invalid="ignore"):
        height = cam.mount_height_m - rows * depth / cam.f  # height of each point above ground [m]
        mask = (height > pc.ground_clearance_m) & (height < 1.3 * pc.leader_height_m)
        mask &= (depth >= depth_range[0]) & (depth <= depth_range[1])
    u = cam.column_of_bearing(phi_hint)
    u0 = int(max(0, math.floor(cam.column_of_bearing(min(phi_hint + strip_rad, 1.55)))))
    u1 = int(min(cam.width, math.ceil(cam.column_of_bearing(max(phi_hint - strip_rad, -1.55)))))
    if u1 <= u0:
        return None
    strip = np.zeros_like(mask)
    strip[:, u0:u1] = mask[:, u0:u1]
    z = depth[strip]
    if len(z) < pc.min_depth_px:
        return None
    best, best_score = None, math.inf
    # candidate clusters: depth slices of 0.3 m around each occupied 0.15 m bin, nearest first
    edges = np.arange(depth_range[0], depth_range[1] + 0.15, 0.15)
    counts, _ = np.histogram(z, edges)
    tried: list[float] = []
    for k in np.flatnonzero(counts >= pc.min_depth_px):
        zc = float(np.median(z[(z >= edges[k]) & (z < edges[k + 1])]))
        if any(abs(zc - t) < 0.3 for t in tried):
            continue
        tried.append(zc)
        sl = (mask & (np.abs(depth - zc) < 0.3)).astype(np.uint8)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(sl, connectivity=8)
        in_strip = lab[:, u0:u1]
        for c in np.unique(in_strip[sl[:, u0:u1] > 0]):
            x, y, w, h, area = stats[c]
            if area < pc.min_depth_px:
                continue
            box = (int(x), int(y), int(x + w), int(y + h))
            # range of the box, as the depth step will measure it (face offset removed)
            rng_m = float(np.median(depth[lab == c])) * math.sqrt(1 + ((cam.width / 2 - (x + w / 2)) / cam.f) ** 2)
            if not _size_fits(box, rng_m, cam, pc) \
                    or seen_through(depth, (box[0], box[2]), box[3], cam, depth_range[0], pc.seen_through_share):
                continue
            score = abs((x + w / 2.0) - u) / max(w, 1.0) + pc.nearer_per_m * rng_m
            if math.isfinite(expect_range_m):
                score += abs(rng_m - expect_range_m) / pc.max_jump_m
            if score < best_score:
                best, best_score = box, score
    return best


def make_tracker(pc: PerceptionConfig) -> cv2.Tracker:
    """CSRT tracker with the project's speed settings (48 px template, 5 scales, HOG and grey
    features without colour names, no segmentation mask, two ADMM iterations instead of four):
    a fraction of the time of OpenCV's defaults for about the same distance error on a rendered
    drive (the leader is a small rigid box, the scale changes slowly). The measurements behind
    each setting are in docs/results.md."""
    params = cv2.TrackerCSRT_Params()
    params.template_size = float(pc.tracker_template_px)
    params.number_of_scales = int(pc.tracker_scales)
    params.admm_iterations = int(pc.tracker_admm_iterations)
    params.use_color_names = bool(pc.tracker_color_names)
    params.use_segmentation = False
    return cv2.TrackerCSRT.create(params)


class ScaledTracker:
    """CSRT on the frame enlarged k times (k = ceil(tracker_width_px / frame width)), boxes in
    the frame's own pixels.

    CSRT picks its HOG cell size from the initial box's area, ceil(area / 400 px^2) capped at 4,
    so in a small frame the leader's box gets small cells and many more features, at several
    times the cost of the same drive at 320x240 (docs/results.md). Enlarged to 320 px (linear
    interpolation) it tracks as it does at 320x240."""

    def __init__(self, pc: PerceptionConfig, rgb: np.ndarray, box: Box) -> None:
        self.k = max(1, math.ceil(pc.tracker_width_px / rgb.shape[1]))
        self._csrt = make_tracker(pc)
        k = self.k
        self._csrt.init(self._scaled(rgb), (k * box[0], k * box[1], k * (box[2] - box[0]), k * (box[3] - box[1])))

    def _scaled(self, rgb: np.ndarray) -> np.ndarray:
        if self.k == 1:
            return rgb
        return cv2.resize(rgb, (self.k * rgb.shape[1], self.k * rgb.shape[0]), interpolation=cv2.INTER_LINEAR)

    def update(self, rgb: np.ndarray) -> tuple[bool, tuple[float, float, float, float]]:
        """(found, (x, y, w, h)) in the frame's pixels."""
        ok, xywh = self._csrt.update(self._scaled(rgb))
        return ok, tuple(v / self.k for v in xywh)


@dataclass(frozen=True)
class TrackStep:
    """One CSRT update: found, box (x, y, w, h) in frame pixels, seconds it took."""

    found: bool
    xywh: tuple[float, float, float, float]
    seconds: float


@dataclass(frozen=True)
class DistanceReading:
    """One frame's distance step: L [m] (NaN when not measured), box, status, timings [ms]."""

    L: float
    box: Box | None
    status: str  # ok | reinit | too_near | track_lost | not_in_view | no_detection | no_depth | implausible
    tracker_ms: float
    depth_ms: float


class DistanceEstimator:
    """CSRT-tracked double bounding box with loss detection and depth-based re-initialisation."""

    def __init__(self, cam: CameraConfig, pc: PerceptionConfig, strip_rad: float) -> None:
        self.cam_cfg, self.pc, self.strip_rad = cam, pc, strip_rad
        self.depth_range = (cam.depth_min_m, cam.depth_max_m)
        self.reset()

    def reset(self) -> None:
        self.tracker: ScaledTracker | None = None
        self.misses = 0
        self.recent_L, self.recent_age = math.nan, 0  # last measured L [m], frames since (kept across a drop)
        self.seen_since = False  # the MLP has seen the leader in every frame since recent_L

    def _measured(self, L: float) -> None:
        self.recent_L, self.recent_age, self.seen_since = L, 0, True

    def _unreachable(self, L: float) -> bool:
        """Is L [m] further from the last range than the leader, seen all along, can have moved since?"""
        if not (self.seen_since and math.isfinite(self.recent_L)):
            return False
        reach = self.pc.max_jump_m + self.pc.max_range_rate_mps * self.recent_age / self.cam_cfg.rate_hz
        return abs(L - self.recent_L) > reach

    def _expected_range(self) -> float:
        """Range [m] a re-detection should continue from, NaN when the last L is too old."""
        if self.recent_age > self.pc.redetect_memory_frames:
            return math.nan
        return self.recent_L - self.pc.leader_face_offset_m

    @property
    def tracking(self) -> bool:
        return self.tracker is not None

    def _drop(self) -> None:
        self.tracker, self.misses = None, 0

    def _check(self, box: Box, L: float, cam: Intrinsics, phi_hint: float, depth: np.ndarray) -> str:
        """'ok' or why the measurement is not believable."""
        if not math.isfinite(L):
            return "no_depth"
        if not self.depth_range[0] <= L - self.pc.leader_face_offset_m <= self.depth_range[1]:
            return "implausible"
        if self.tracker is not None and abs(L - self.recent_L) > self.pc.max_jump_m:  # a held track jumped
            return "implausible"
        if not _size_fits(box, L - self.pc.leader_face_offset_m, cam, self.pc):
            return "implausible"
        if seen_through(depth, (box[0], box[2]), box[3], cam, self.depth_range[0], self.pc.seen_through_share):
            return "implausible"
        if math.isfinite(phi_hint):
            b0, b1 = cam.bearing_of_column(box[2]), cam.bearing_of_column(box[0])
            if not b0 - self.strip_rad <= phi_hint <= b1 + self.strip_rad:
                return "implausible"
        return "ok"

    def warm_up(self, rgb: np.ndarray, depth: np.ndarray) -> None:
        """Initialise and update a CSRT track on the frame's central box and measure its depth
        once, keeping nothing: the first call of each pays lazy set-up that would otherwise
        land on the first camera frame."""
        h, w = depth.shape
        box = (w // 2 - w // 8, h // 2 - h // 8, w // 2 + w // 8, h // 2 + h // 8)
        ScaledTracker(self.pc, rgb, box).update(rgb)
        box_range(depth, box, Intrinsics.for_frame(self.cam_cfg, w, h), self.pc)

    def track(self, rgb: np.ndarray) -> TrackStep | None:
        """The CSRT step of the held track on this frame (None without a track). It needs no
        bearing, so it can run while the MLP classifies the same frame (LearnedEstimator);
        pass the result to update()."""
        if self.tracker is None:
            return None
        t0 = time.perf_counter()
        ok, xywh = self.tracker.update(rgb)
        return TrackStep(ok, xywh, time.perf_counter() - t0)

    def update(self, rgb: np.ndarray, depth: np.ndarray, phi_hint: float,
               step: TrackStep | None = None) -> DistanceReading:
        """Track and measure in one frame; phi_hint is the MLP bearing [rad], NaN = not in view.
        step: this frame's track(rgb) when it was already run, else update runs it."""
        h, w = depth.shape
        cam = Intrinsics.for_frame(self.cam_cfg, w, h)
        self.recent_age += 1
        self.seen_since &= math.isfinite(phi_hint)
        t_track = t_depth = 0.0
        failure = None
        if math.isfinite(phi_hint) and too_near_at(depth, phi_hint, cam, self.depth_range[0],
                                                   self.pc.seen_through_share):
            # the MLP sees the leader where the camera cannot range: its face is nearer than D_min, and the depth
            # left on its box is that of its farther parts (or of the robot ahead), so read the bound instead
            self._drop()
            L = too_near_bound(phi_hint, self.depth_range[0], self.pc.leader_face_offset_m)
            self._measured(L)
            return DistanceReading(L, None, "too_near", 0.0, 0.0)
        if step is None:
            step = self.track(rgb)
        if step is not None:
            ok, xywh = step.found, step.xywh
            t_track += step.seconds
            self.misses = 0 if math.isfinite(phi_hint) else self.misses + 1
            box = (round(xywh[0]), round(xywh[1]), round(xywh[0] + xywh[2]), round(xywh[1] + xywh[3]))
            visible = (min(box[2], w) - max(box[0], 0)) * (min(box[3], h) - max(box[1], 0))
            if not ok or visible < 0.5 * max(xywh[2] * xywh[3], 1) or box[2] <= box[0] or box[3] <= box[1]:
                failure = "track_lost"
            elif self.misses >= self.pc.lost_after_frames:
                failure = "not_in_view"
            else:
                t0 = time.perf_counter()
                L, _ = box_range(depth, box, cam, self.pc)
                t_depth += time.perf_counter() - t0
                verdict = self._check(box, L, cam, phi_hint, depth)
                if verdict == "ok":
                    self._measured(L)
                    return DistanceReading(L, box, "ok", 1e3 * t_track, 1e3 * t_depth)
                failure = "track_lost"  # no depth on the box or implausible: the track no longer holds the leader
            self._drop()
        if not math.isfinite(phi_hint):
            return DistanceReading(math.nan, None, failure or "not_in_view", 1e3 * t_track, 1e3 * t_depth)
        t0 = time.perf_counter()
        box = detect_leader(depth, phi_hint, cam, self.pc, self.depth_range, self.strip_rad, self._expected_range())
        t_track += time.perf_counter() - t0
        if box is None:
            return DistanceReading(math.nan, None, failure or "no_detection", 1e3 * t_track, 1e3 * t_depth)
        t0 = time.perf_counter()
        L, _ = box_range(depth, box, cam, self.pc)
        t_depth += time.perf_counter() - t0
        verdict = self._check(box, L, cam, phi_hint, depth)
        if verdict == "ok" and self._unreachable(L):
            verdict = "implausible"
        if verdict != "ok":  # no_depth | implausible
            return DistanceReading(math.nan, box, failure or verdict, 1e3 * t_track, 1e3 * t_depth)
        t0 = time.perf_counter()
        self.tracker = ScaledTracker(self.pc, rgb, box)
        t_track += time.perf_counter() - t0
        self.misses = 0
        self._measured(L)
        return DistanceReading(L, box, "reinit", 1e3 * t_track, 1e3 * t_depth)
