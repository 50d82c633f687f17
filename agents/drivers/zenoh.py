"""The robot's sensors and actuator on the run's Zenoh bus: the simulator's robots.

Frames come from robot/<i>/camera, odometry from robot/<i>/odom, commands go to robot/<i>/cmd_vel
(common/keys.py); the bus has validated every payload (common/messages.py). A message that names
another robot is counted (`foreign`) and dropped.
"""

from __future__ import annotations

import threading
from typing import Callable

from fovguard.agents.io import Frame
from fovguard.common.bus import Bus
from fovguard.common.messages import Camera, CmdVel, Odom


class ZenohIO:
    """Robot `robot`'s camera, odometry and command keys on `bus`."""

    def __init__(self, bus: Bus, robot: int) -> None:
        self.bus, self.i = bus, robot
        self._lock = threading.Lock()
        self.foreign = 0

    def _own(self, robot: int) -> bool:
        if robot != self.i:
            with self._lock:
                self.foreign += 1
        return robot == self.i

    def start(self, on_odom: Callable[[Odom], None], on_frame: Callable[[Frame], None] | None) -> None:
        keys = self.bus.keys
        self.bus.subscribe(keys.odom(self.i), Odom, lambda m: self._own(m.robot) and on_odom(m))
        if on_frame is not None:
            self.bus.subscribe(keys.camera(self.i), Camera, lambda m: self._own(m.robot) and on_frame(m))

    def command(self, stamp: float, seq: int, v: float, omega: float) -> None:
        self.bus.publish(self.bus.keys.cmd_vel(self.i), CmdVel(robot=self.i, seq=seq, stamp=stamp, v=v, omega=omega))

    def counters(self) -> dict[str, float]:
        with self._lock:
            return {"foreign": self.foreign}

    def close(self) -> None:
        """Nothing of its own: the bus is the process's and closes with it."""
