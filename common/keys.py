"""The key expressions of a run on the bus: one table, fovguard/<run>/..."""

from __future__ import annotations

PREFIX = "fovguard"


class Keys:
    """The one table of key expressions of a run: fovguard/<run>/..."""

    def __init__(self, run: str) -> None:
        self.run = run
        self.root = f"{PREFIX}/{run}"

    def robot(self, i: int, topic: str) -> str:
        return f"{self.root}/robot/{i}/{topic}"

    def camera(self, i: int) -> str:
        """Camera frames of robot i (sim -> robot i)."""
        return self.robot(i, "camera")

    def odom(self, i: int) -> str:
        """Odometry / IMU heading of robot i (sim -> robot i)."""
        return self.robot(i, "odom")

    def cmd_vel(self, i: int) -> str:
        """Commands of robot i (robot i -> sim)."""
        return self.robot(i, "cmd_vel")

    def state(self, i: int) -> str:
        """Robot i's state for its follower i+1 (the impaired leader-to-follower link)."""
        return self.robot(i, "state")

    def diag(self, i: int) -> str:
        """Follower i's per-step diagnostics (for metrics and the recording)."""
        return self.robot(i, "diag")

    def truth(self) -> str:
        """Ground truth of every simulator tick: logging, metrics and the explicit oracle only."""
        return f"{self.root}/truth"

    def clock(self) -> str:
        return f"{self.root}/clock"

    def stats(self, source: str) -> str:
        """Counters of one process: source 'sim' or 'robot/<i>'."""
        return f"{self.root}/stats/{source}"

    def all_stats(self) -> str:
        return f"{self.root}/stats/**"

    def alive(self, name: str) -> str:
        """Liveliness token of one process ('sim', 'robot/<i>')."""
        return f"{self.root}/alive/{name}"

    def all_alive(self) -> str:
        return f"{self.root}/alive/**"
