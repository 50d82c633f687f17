"""What a robot node reads from and writes to its own robot, whatever carries it (agents/drivers): camera
frames and odometry in, the filtered command out. The run's own traffic (the clock, the leader's state,
diagnostics, counters) always travels on the run's bus (common/bus.py).

Stamps are the run clock [s] (simulation time in a simulated run). A driver checks what it receives (sizes,
encodings, finite numbers) and drops, counting by reason, what it cannot hand on as a Frame or an Odom.
"""

from __future__ import annotations

from typing import Callable, Protocol

import numpy as np

from fovguard.common.messages import Odom


class Frame(Protocol):
    """One RGB-D frame of the robot's body-fixed camera (common.messages.Camera is one)."""

    seq: int
    stamp: float  # run clock [s]

    def rgb_array(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB, row 0 at the top."""

    def depth_array(self) -> np.ndarray:
        """(H, W) float32 depth along the optical axis [m], NaN where there was no return (REP 118)."""


class RobotIO(Protocol):
    """A robot's sensors and actuator on one transport."""

    def start(self, on_odom: Callable[[Odom], None], on_frame: Callable[[Frame], None] | None) -> None:
        """Deliver odometry (and frames, when on_frame is given) from now on, on the transport's threads."""

    def command(self, stamp: float, seq: int, v: float, omega: float) -> None:
        """Send the body-frame command [m/s, rad/s] answering the input stamped `stamp` [s]."""

    def counters(self) -> dict[str, float]:
        """What the driver dropped, by reason, and anything else it counts."""

    def close(self) -> None: ...
