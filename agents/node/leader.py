"""Robot 0: each odometry reading -> the route-following command (LeaderCore), published with its state."""

from __future__ import annotations

from fovguard.agents.core import LeaderCore
from fovguard.agents.io import RobotIO
from fovguard.agents.node.base import RobotNode
from fovguard.common.bus import Bus
from fovguard.common.config import FovguardConfig
from fovguard.common.messages import Odom
from fovguard.common.mission import OvalRoute
from fovguard.common.recording import Recorder
from fovguard.common.unicycle import clip_command


class LeaderNode(RobotNode):
    """The chain's head: it steps on its own odometry and drives the world's route."""

    def __init__(self, cfg: FovguardConfig, bus: Bus, io: RobotIO, route: OvalRoute,
                 recorder: Recorder | None = None) -> None:
        super().__init__(cfg, 0, bus, io, recorder)
        self.core = LeaderCore(cfg, route)
        io.start(self._on_odom, None)

    def _took_odom(self, m: Odom) -> None:
        self.count["skipped"] += self._odom_new
        self._input_arrived()

    def _pending(self) -> bool:
        return self._odom_new

    def _take(self) -> Odom | None:
        if not self._odom_new:
            return None
        self._odom_new = False
        return self._odom

    def _step(self, m: Odom) -> float:
        v, w = clip_command(self.core.step(m.stamp, m), self.cfg.actuator)
        self._publish(m.stamp, float(v), float(w), m.theta)
        self.count["steps"] += 1
        return m.stamp
