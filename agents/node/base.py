"""What every robot process does, whatever its role and whatever carries its sensors: keep to its
simulator's clock, end when the run ends or a peer is lost for good, publish its command (through its
driver, agents/io.RobotIO) and its state for its follower, count what it rejects, report its counters.

The run's clock is the simulator's Clock on the run's bus: clocks of the simulator heard first only;
frames, odometry and states not implausibly ahead of it (agents/admission.SimClock). The run ends when
the simulator's clock says 'done' for the last tick heard: at once when that tick is the run's planned
last one (Clock.end), else (a simulator stopped early) once its liveliness token goes or no tick follows
within runtime.lockstep_timeout_s + 1 s (a 'done' contradicted by a later tick is rejected). A robot that
hears nothing from its simulator (or, a follower, from its leader while the simulator runs) for
runtime.peer_lost_s ends with `outcome` set to the one-line reason (the process then exits 1).

Only the newest input is stepped on; one replaced before it was stepped on is counted as skipped. The
loop (`run`) is the role's: `_pending`, `_take` and `_step` (agents/node/leader.py, follower.py).
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from typing import Any

from fovguard.agents.admission import SimClock
from fovguard.agents.io import RobotIO
from fovguard.common.bus import Bus
from fovguard.common.config import FovguardConfig
from fovguard.common.messages import Clock, Odom, State, Stats, new_incarnation
from fovguard.common.recording import Recorder

STATS_PERIOD_S = 0.5
WAKE_S = 0.1  # the loop looks at its clocks at least this often [s]
LAST_INPUT_WAIT_S = 1.0  # after the planned 'done', the longest wait for the last tick's input [s]


class RobotNode:
    """The state and loop every robot process shares; `run(stop)` returns its counters when the run ends."""

    def __init__(self, cfg: FovguardConfig, robot: int, bus: Bus, io: RobotIO, recorder: Recorder | None) -> None:
        self.cfg, self.i, self.bus, self.io = cfg, robot, bus, io
        self.keys = bus.keys
        self.rec = recorder or Recorder(cfg.bus.run, None)
        self.lockstep = cfg.runtime.clock == "lockstep"
        self._cv = threading.Condition()
        self._odom: Odom | None = None
        self._odom_new = False
        self.inc = new_incarnation()
        self._started = time.monotonic()
        self.clock = SimClock(cfg.runtime.stamp_lead_s, 100.0 if self.lockstep else 1.5, self._started)
        self._running_stamp = -math.inf  # newest 'running' tick heard [s]
        self._stepped = -math.inf  # stamp of the last input stepped on [s]
        self._end = math.nan  # the run's last tick, from the simulator's running clocks [s]
        self._done_at: tuple[float, float, bool] | None = None  # (wall time, stamp, planned end) of a 'done'
        self._input_at: float | None = None  # wall time of the last input the role steps on
        self.outcome: str | None = None  # why the robot gave up (None: the run ended, or a signal)
        self.rejected: Counter[str] = Counter()
        self._sim_gone = False  # the simulator's liveliness token was withdrawn
        self.count: dict[str, Any] = {"frames": 0, "processed": 0, "skipped": 0, "odom": 0, "steps": 0,
                                      "foreign": 0, "max_input_gap_ms": 0.0, "max_publish_ms": 0.0,
                                      "max_clock_gap_ms": 0.0}
        self.seq = 0
        bus.watch_alive("sim", self._on_sim_alive)
        bus.subscribe(self.keys.clock(), Clock, self._on_clock)

    # -- inputs (the transports' threads) --
    def _admit(self, stamp: float, kind: str) -> bool:
        """False (counted as future_<kind>) for a stamp implausibly ahead of the simulator's clock; holds _cv."""
        if self.clock.plausible(stamp, time.monotonic()):
            return True
        self.rejected[f"future_{kind}"] += 1
        return False

    def _input_arrived(self) -> None:
        """Note the wall time of an input the role steps on and the longest gap between two; holds _cv."""
        now = time.monotonic()
        if self._input_at is not None:
            self.count["max_input_gap_ms"] = max(self.count["max_input_gap_ms"], 1e3 * (now - self._input_at))
        self._input_at = now

    def _on_odom(self, m: Odom) -> None:
        with self._cv:
            if not self._admit(m.stamp, "odom"):
                return
            if self._odom is None or m.stamp >= self._odom.stamp:
                self._took_odom(m)
                self._odom, self._odom_new = m, True
                self.count["odom"] += 1
                self._cv.notify_all()

    def _took_odom(self, m: Odom) -> None:
        """A newer odometry is about to replace the last one (the role's bookkeeping); holds _cv."""

    def _on_clock(self, m: Clock) -> None:
        now = time.monotonic()
        with self._cv:
            heard = self.clock.heard_at
            reason = self.clock.offer(m.inc, m.stamp, now)
            if reason is not None:
                self.rejected[reason] += 1
                return
            if heard is not None:
                self.count["max_clock_gap_ms"] = max(self.count["max_clock_gap_ms"], 1e3 * (now - heard))
            if m.state == "running":
                self._end = m.end
                if self._running_stamp == -math.inf:
                    self._clock_started(now)
                self._running_stamp = max(self._running_stamp, m.stamp)
                if self._done_at is not None and m.stamp > self._done_at[1]:
                    self._done_at = None
                    self.rejected["contradicted_done"] += 1
            elif m.state == "done" and self._done_at is None:
                if abs(m.stamp - self._running_stamp) < 1e-6:  # the simulator's 'done' names its last tick
                    self._done_at = (now, m.stamp, abs(m.stamp - self._end) < 1e-6)
                else:
                    self.rejected["contradicted_done"] += 1
            self._cv.notify_all()

    def _clock_started(self, now: float) -> None:
        """The first 'running' tick was heard at wall time now; holds _cv."""

    def _on_sim_alive(self, alive: bool) -> None:
        with self._cv:
            self._sim_gone = not alive
            self._cv.notify_all()

    # -- outputs --
    def _publish(self, stamp: float, v: float, omega: float, theta: float) -> None:
        """The command through the driver and the state (command and IMU heading) for the follower."""
        self.seq += 1
        t0 = time.perf_counter()
        self.bus.publish(self.keys.state(self.i), State(robot=self.i, seq=self.seq, stamp=stamp, v=v, omega=omega,
                                                        theta=theta, inc=self.inc))
        self.io.command(stamp, self.seq, v, omega)
        self.count["max_publish_ms"] = max(self.count["max_publish_ms"], 1e3 * (time.perf_counter() - t0))

    def stats(self) -> dict:
        """Every counter of this process (the bus's, the driver's, the role's)."""
        c = dict(self.count)
        c["rejected_payloads"] = self.bus.rejected_total()
        c["rejected_oversize"] = self.bus.oversize_total()
        c["handler_errors"] = self.bus.handler_errors
        for k, v in self.io.counters().items():
            c[k] = c.get(k, 0) + v
        with self._cv:
            rejected = self.rejected + self._role_rejected()
        c.update({f"rejected_{k}": v for k, v in sorted(rejected.items())})
        return c

    def _role_rejected(self) -> Counter[str]:
        """The role's own rejections by reason; holds _cv."""
        return Counter()

    def publish_stats(self, stamp: float) -> None:
        source = f"robot/{self.i}"
        self.bus.publish(self.keys.stats(source), Stats(source=source, stamp=stamp, counters=self.stats()))

    # -- the loop --
    def _pending(self) -> bool:
        """Whether an input waits to be stepped on; holds _cv."""
        raise NotImplementedError

    def _take(self) -> Any:
        """The input to step on (None: nothing new), after any wait the role needs; holds _cv."""
        raise NotImplementedError

    def _step(self, work: Any) -> float:
        """Step on the input `_take` returned; returns its stamp [s]."""
        raise NotImplementedError

    def _peer_lost(self, now: float) -> str | None:
        """The role's own lost peer (a follower's leader), as the one-line reason; holds _cv."""
        return None

    def _ended(self) -> bool:
        """Whether the run is over for this robot: an uncontradicted 'done', or a peer lost for good
        (then `outcome` says which); holds _cv."""
        now, lost_s = time.monotonic(), self.cfg.runtime.peer_lost_s
        if self._done_at is not None:
            since, stamp, planned = self._done_at
            if planned:  # the last tick's input may arrive after the 'done' (another priority): answer it first
                return self._stepped >= stamp - 1e-9 or now - since > LAST_INPUT_WAIT_S
            return self._sim_gone or now - since > self.cfg.runtime.lockstep_timeout_s + 1.0
        heard = self.clock.heard_at
        if heard is None and now - self._started > self.cfg.runtime.start_timeout_s + lost_s:
            self.outcome = f"never heard the simulator of run {self.cfg.bus.run!r} ({now - self._started:.0f} s)"
        elif heard is not None and now - heard > lost_s:
            self.outcome = f"lost the simulator: no clock for {now - heard:.0f} s"
        else:
            self.outcome = self._peer_lost(now)
        return self.outcome is not None

    def run(self, stop: threading.Event) -> dict:
        """Step on inputs until the run ends (module docstring) or stop is set; returns the final counters."""
        last_stats = 0.0
        stamp = math.nan
        while not stop.is_set():
            with self._cv:
                if not self._pending():
                    self._cv.wait(WAKE_S)
                if not self._pending() and self._ended():
                    break
                work = self._take()
            if work is not None:
                stamp = self._step(work)
                with self._cv:
                    self._stepped = stamp
            if time.monotonic() - last_stats > STATS_PERIOD_S:
                self.publish_stats(stamp)
                last_stats = time.monotonic()
        final = self.stats()
        for _ in range(3):
            self.publish_stats(stamp)
            time.sleep(0.03)
        return final

    def close(self) -> None:
        self.io.close()
        self.rec.close()
