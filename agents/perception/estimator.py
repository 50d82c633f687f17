"""The learned estimator a follower runs on each RGB-D frame: phi from the MLP, L from the
double bounding box, both through the temporal filter (paper Section V).

Per frame: the MLP classifies the frame (phi_raw = its sub-class bearing, NaN when not in view); the
distance step tracks the leader with CSRT, (re)initialised from phi_raw and the depth image,
and measures L_raw (NaN when lost). Each filter takes its own measurement when there is one
and otherwise holds its last value (paper.md decision); in_view is True only when both were
measured. No ground truth is used.

Concurrency (perception.concurrent_tracker): the CSRT update of a held track needs no bearing,
so it runs on one worker thread while the MLP classifies the frame on the caller's; both
release the GIL, and with a free core a frame costs max(MLP, tracker) instead of their sum.
The results are those of the sequential order (the track step comes first in both).

Threads: with torch_threads=1 (the default) the constructor calls torch.set_num_threads(1)
and cv2.setNumThreads(1): process-wide settings, meant for the robot process (one follower
per process). Pass torch_threads=None to leave both untouched (tests, several estimators in
one process that manages its own threads).
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import torch

from fovguard.agents.perception.bearing import BearingEstimator
from fovguard.agents.perception.distance import DistanceEstimator
from fovguard.agents.perception.estimate import PerceptionEstimate
from fovguard.agents.perception.model_io import load_model, settings_from_config
from fovguard.agents.perception.temporal import TemporalFilter
from fovguard.common.config import FovguardConfig
from fovguard.common.labels import BearingClasses


class LearnedEstimator:
    """MLP bearing + CSRT double-box distance + temporal filters for one follower."""

    def __init__(self, model_path: str | Path, cfg: FovguardConfig, torch_threads: int | None = 1) -> None:
        model, self.info = load_model(model_path, settings_from_config(cfg))  # ModelError on mismatch
        self.bearing_model = model  # float32 weights (bench compares precisions on them)
        if torch_threads is not None:
            torch.set_num_threads(torch_threads)
            cv2.setNumThreads(torch_threads)
        self.cfg = cfg
        self.classes = BearingClasses.from_config(cfg.camera, cfg.estimator)
        self.bearing = BearingEstimator(model, self.classes, precision=cfg.perception.mlp_precision,
                                        mlp_size=(cfg.camera.mlp_width_px, cfg.camera.mlp_height_px))
        strip = cfg.perception.bearing_tol_classes * self.classes.width_rad
        self.distance = DistanceEstimator(cfg.camera, cfg.perception, strip)
        self.phi_filter = TemporalFilter(cfg.estimator.k_f)
        self.L_filter = TemporalFilter(cfg.estimator.k_f)
        self.bad_frames = 0  # frames refused as malformed
        self._worker = (ThreadPoolExecutor(1, thread_name_prefix="csrt")
                        if cfg.perception.concurrent_tracker else None)

    def close(self) -> None:
        """Stop the tracker thread (idempotent)."""
        if self._worker is not None:
            self._worker.shutdown(wait=True)
            self._worker = None

    def warm_up(self) -> None:
        """Run the MLP, a CSRT track and the depth step once on a synthetic frame, changing no
        state: their first calls take lazy set-up (torch kernels, OpenCV buffers) that made a
        robot's first frame cost twice a later one, so its next frames queued and one was skipped."""
        cam = self.cfg.camera
        rgb = np.random.default_rng(0).integers(0, 256, (cam.height_px, cam.width_px, 3), dtype=np.uint8)
        self.bearing.read(rgb)
        self.distance.warm_up(rgb, np.full((cam.height_px, cam.width_px), 2.0, np.float32))

    def reset(self) -> None:
        """Forget the track and the filter states (e.g. a new run)."""
        self.distance.reset()
        self.phi_filter.reset()
        self.L_filter.reset()
        self.bad_frames = 0

    def _frame_error(self, rgb: np.ndarray, depth: np.ndarray) -> str | None:
        cam = self.cfg.camera
        if not (isinstance(rgb, np.ndarray) and rgb.ndim == 3 and rgb.shape[2] == 3 and rgb.dtype == np.uint8):
            return "rgb must be an HxWx3 uint8 array"
        if not (isinstance(depth, np.ndarray) and depth.shape == rgb.shape[:2] and depth.dtype.kind == "f"):
            return "depth must be a float HxW array the size of the rgb frame"
        if rgb.shape[:2] != (cam.height_px, cam.width_px):
            return f"frame is {rgb.shape[1]}x{rgb.shape[0]}, the camera config says {cam.width_px}x{cam.height_px}"
        return None

    def estimate(self, rgb: np.ndarray, depth: np.ndarray) -> PerceptionEstimate:
        """One frame: rgb (H, W, 3) uint8, depth (H, W) float metres along the optical axis (NaN =
        no return). A malformed frame is counted in bad_frames and gives status 'bad_frame'."""
        t0 = time.perf_counter()
        err = self._frame_error(rgb, depth)
        if err is not None:
            self.bad_frames += 1
            return PerceptionEstimate(self.phi_filter.value, self.L_filter.value, math.nan, math.nan, False,
                                      0.0, None, "bad_frame", {"mlp": 0.0, "tracker": 0.0, "depth": 0.0, "total": 0.0})
        pending = (self._worker.submit(self.distance.track, rgb)
                   if self._worker is not None and self.distance.tracking else None)
        reading = self.bearing.read(rgb)
        t1 = time.perf_counter()
        dist = self.distance.update(rgb, depth, reading.phi, pending.result() if pending is not None else None)
        phi = self.phi_filter.update(reading.phi)
        L = self.L_filter.update(dist.L)
        in_view = math.isfinite(reading.phi) and math.isfinite(dist.L)
        status = dist.status
        if not math.isfinite(reading.phi) and status in ("ok", "no_detection"):
            status = "not_in_view"  # the track may still measure L for a few frames
        total = 1e3 * (time.perf_counter() - t0)
        timings = {"mlp": 1e3 * (t1 - t0), "tracker": dist.tracker_ms, "depth": dist.depth_ms, "total": total}
        return PerceptionEstimate(phi, L, reading.phi, dist.L, in_view, reading.confidence, dist.box, status, timings)
