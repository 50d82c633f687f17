"""Rerun logging of the distributed runtime: every process logs its own streams into one recording.

All processes of a run share the recording id (the run name), so a live viewer merges them and
the launcher merges the per-process .rrd parts into one run.rrd (`merge_parts`). Time is the
`sim_time` timeline: simulation seconds, the stamps on the bus. Entities:

    map/route, map/robot/<i>, map/fov/<i>           top-down world frame (x east, y north) [m]
    truth/pair/<i>/{L,alpha,phi}                    ground truth (sim process)
    robot/<i>/camera/image, robot/<i>/camera/box    follower camera frame, tracker box
    robot/<i>/{L,alpha,phi}/{est,setpoint,bound_lo,bound_hi}, robot/<i>/h/h1..h4,
    robot/<i>/filter/{active,slack}, robot/<i>/cmd/{v,omega}/{nominal,filtered}, robot/<i>/link/*
    robot/<i>/status                                the follower's mode and filter status, when they change
"""

from __future__ import annotations

import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import rerun as rr

from fovguard.common.geometry import Pose
from fovguard.common.step import FILTER_STOPS, FOLLOWING

APP_ID = "fovguard"
_COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]


class Recorder:
    """One process's Rerun stream. sink: None (disabled), a .rrd path, or a viewer's gRPC URL."""

    def __init__(self, run: str, sink: str | None) -> None:
        self.enabled = sink is not None
        self._status: dict[int, tuple[str, str]] = {}  # the last status logged per follower
        if not self.enabled:
            return
        self.rec = rr.RecordingStream(APP_ID, recording_id=run, send_properties=False)
        if "://" in sink:
            self.rec.connect_grpc(sink)
        else:
            Path(sink).parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(sink)

    def time(self, t: float) -> None:
        """Set the sim_time [s] of what follows."""
        if self.enabled:
            self.rec.set_time("sim_time", duration=float(t))

    def scalars(self, values: dict[str, float]) -> None:
        """Log finite scalars by entity path."""
        if not self.enabled:
            return
        for path, v in values.items():
            if v is not None and math.isfinite(v):
                self.rec.log(path, rr.Scalars(float(v)))

    def text(self, path: str, text: str) -> None:
        if self.enabled:
            self.rec.log(path, rr.TextLog(text))

    def status(self, i: int, mode: str, filter_status: str) -> None:
        """Follower i's mode and filter status (common.step), logged when either changes: a warning when the
        robot is not following (stopping, stopped) or the filter could not certify a command."""
        if not self.enabled or self._status.get(i) == (mode, filter_status):
            return
        self._status[i] = (mode, filter_status)
        following = mode in FOLLOWING and filter_status not in FILTER_STOPS
        level = rr.TextLogLevel.INFO if following else rr.TextLogLevel.WARN
        self.rec.log(f"robot/{i}/status", rr.TextLog(f"mode {mode}, filter {filter_status}", level=level))

    def camera(self, i: int, rgb: np.ndarray, box: tuple | None, label: str) -> None:
        """Follower i's frame and the tracker box (x0, y0, x1, y1) [px] labelled with the bearing."""
        if not self.enabled:
            return
        self.rec.log(f"robot/{i}/camera/image", rr.Image(rgb))
        if box is not None and all(math.isfinite(b) for b in box):
            x0, y0, x1, y1 = box
            boxes = rr.Boxes2D(mins=[[x0, y0]], sizes=[[x1 - x0, y1 - y0]], labels=[label])
            self.rec.log(f"robot/{i}/camera/box", boxes)
        else:
            self.rec.log(f"robot/{i}/camera/box", rr.Clear(recursive=False))

    def route(self, points: np.ndarray) -> None:
        """The leader's route as a static closed line (N, 2) [m]."""
        if self.enabled:
            self.rec.log("map/route", rr.LineStrips2D([points], colors=[(120, 120, 120)]), static=True)

    def poses(self, poses: list[Pose], psi: float, depth_max: float, d: float) -> None:
        """Robots on the top-down map with their headings and camera FOV wedges (world frame)."""
        if not self.enabled:
            return
        for i, p in enumerate(poses):
            c = _COLORS[i % len(_COLORS)]
            self.rec.log(
                f"map/robot/{i}",
                rr.Points2D([[p.x, p.y]], radii=0.15, colors=[c], labels=[f"robot {i}"]),
                rr.Arrows2D(origins=[[p.x, p.y]], vectors=[[0.4 * math.cos(p.theta), 0.4 * math.sin(p.theta)]],
                            colors=[c]),
            )
            if i == 0:
                continue
            fx, fy = p.x + d * math.cos(p.theta), p.y + d * math.sin(p.theta)
            reach = min(depth_max, 3.0)
            wedge = [[fx + reach * math.cos(p.theta + a), fy + reach * math.sin(p.theta + a)]
                     for a in np.linspace(psi, -psi, 9)]
            self.rec.log(f"map/fov/{i}", rr.LineStrips2D([[[fx, fy], *wedge, [fx, fy]]], colors=[c], radii=0.02))

    def close(self) -> None:
        if self.enabled:
            self.rec.flush()
            self.rec.disconnect()
            self.enabled = False


def rerun_cli() -> str:
    """The `rerun` executable that ships with rerun-sdk (beside the interpreter, else on PATH)."""
    import sys

    here = Path(sys.executable).parent / "rerun"
    found = str(here) if here.exists() else shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("the rerun CLI (from rerun-sdk) is not installed")
    return found


def merge_parts(parts: list[Path], out: Path) -> Path:
    """Merge per-process .rrd files of one recording into `out` with `rerun rrd merge`."""
    parts = [p for p in parts if p.exists() and p.stat().st_size > 0]
    if not parts:
        raise FileNotFoundError("no Rerun parts to merge")
    res = subprocess.run([rerun_cli(), "rrd", "merge", *map(str, parts), "-o", str(out)],
                         capture_output=True, text=True, timeout=300)
    if res.returncode != 0:
        raise RuntimeError(f"rerun rrd merge failed: {res.stderr.strip().splitlines()[-1:]}")
    return out


def verify(path: Path) -> bool:
    """True when `rerun rrd verify` can load and interpret the file."""
    res = subprocess.run([rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=300)
    return res.returncode == 0
