"""The simulator process: steps the pybullet world and serves the robots over the bus.

Each tick k (t = k dt, simulation seconds) the node publishes, in this order, every robot's
odometry (world-frame pose and the command it executed, on odometry ticks), the ground truth
(own key, for logging, metrics and the explicit oracle only), and the followers' camera frames
(RGB + depth stamped t, on camera ticks). Then it moves every robot over dt with the latest
command it received, clipped to the actuator box (common.unicycle); a robot whose latest command
answers a stamp older than cmd_timeout_s is stopped.

Clocks: realtime paces tick k to wall time start + k dt (a late tick is not skipped, it shows in
the real-time factor); lockstep publishes a tick and waits until every live robot has answered
it (or lockstep_timeout_s), so a run is reproducible and as fast as the CPU allows.

A command is executed only as the answer to a stamp the node published to that robot (odometry
for robot 0, which drives on it; camera frames for the followers) within the last second, and
never for a stamp ahead of its clock: every other command is dropped and counted by reason
(`rejected_future_cmd`, `rejected_unasked_cmd`). The node counts the stamps it asked robots to
answer and the answers it got, so a run's report can tell answered ticks from gaps. Its
publishers never block (common/bus.py), so a cut robot does not hold up the others' ticks.

End-to-end latency is measured here, on one clock: from a camera frame's publication to the
arrival of the command that answers it (CmdVel.stamp = the frame's stamp).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np
import zenoh

from fovguard.common.bus import Bus
from fovguard.common.config import FovguardConfig
from fovguard.common.geometry import Pose
from fovguard.common.messages import Camera, Clock, CmdVel, Odom, Stats, Truth, new_incarnation
from fovguard.common.mission import ticks_between
from fovguard.common.recording import Recorder
from fovguard.common.stats import percentiles
from fovguard.common.unicycle import clip_command, integrate_unicycle
from fovguard.sim.truth import pair_states
from fovguard.sim.world import World


@dataclass
class SimResult:
    ticks: int
    sim_time_s: float
    wall_s: float
    e2e_ms: list[float]
    lockstep_timeouts: int
    stopped_by_timeout: int
    planned_ticks: int
    max_tick_late_ms: float  # real time: the latest a tick was published after its wall-clock slot

    @property
    def realtime_factor(self) -> float:
        return self.sim_time_s / self.wall_s if self.wall_s > 0 else math.nan


LEAVE_TIMEOUT_S = 5.0  # after 'done', the longest wait for the robots to leave before the session closes


class SimNode:
    """The simulator process's state; `run()` runs the whole mission."""

    def __init__(self, cfg: FovguardConfig, env: str, n_robots: int, bus: Bus, duration_s: float,
                 recorder: Recorder | None = None, seed: int = 0) -> None:
        self.cfg, self.bus, self.n = cfg, bus, n_robots
        self.duration_s = duration_s
        self.end_s = int(round(duration_s / cfg.sim.dt_s)) * cfg.sim.dt_s  # the last tick's stamp [s]
        self.world = World(env, cfg, n_robots, seed=seed)
        self.rec = recorder or Recorder(cfg.bus.run, None)
        self.keys = bus.keys
        self.dt = cfg.sim.dt_s
        self.lockstep = cfg.runtime.clock == "lockstep"
        self._lock = threading.Condition()
        self._cmd: list[CmdVel | None] = [None] * n_robots
        self.inc = new_incarnation()
        self._t = 0.0  # the clock: the stamp of the tick being published [s]
        # (robot, stamp) a robot may answer -> wall time of the frame (None: odometry, no e2e sample)
        self._asked: dict[tuple[int, float], float | None] = {}
        self._final_t = math.inf  # stamps at or after it are not counted as asked (the run ends there)
        self.asked = self.answered = 0
        self.rejected = {"future_cmd": 0, "unasked_cmd": 0}
        self._e2e: list[float] = []
        self._alive: set[int] = set()
        self._foreign = 0  # commands on robot i's key that name another robot
        for i in range(n_robots):
            bus.subscribe(self.keys.cmd_vel(i), CmdVel, lambda m, i=i: self._on_cmd(i, m))
        self._liveliness = bus.session.liveliness().declare_subscriber(
            bus.keys.all_alive(), self._on_alive, history=True
        )
        self.cameras = [i for i in range(n_robots) if i > 0 or cfg.runtime.camera_robots == "all"]
        for i in self.cameras:  # a first render pays the renderer's set-up: not in tick 0
            self.world.render_raw(i, noise=False)

    # -- bus callbacks (Zenoh threads) --
    def _on_alive(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr)[len(self.keys.alive("")):]
        if not name.startswith("robot/"):
            return
        try:
            i = int(name.split("/")[1])
        except ValueError:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(i)
            else:
                self._alive.discard(i)
            self._lock.notify_all()

    def _on_cmd(self, i: int, msg: CmdVel) -> None:
        now = time.perf_counter()
        with self._lock:
            if msg.robot != i:
                self._foreign += 1
                return
            key = (i, msg.stamp)
            if key not in self._asked:
                self.rejected["future_cmd" if msg.stamp > self._t + 1e-9 else "unasked_cmd"] += 1
                return
            sent = self._asked.pop(key)
            self.answered += msg.stamp < self._final_t
            prev = self._cmd[i]
            if prev is None or msg.stamp > prev.stamp:
                self._cmd[i] = msg
            if sent is not None:
                self._e2e.append(1e3 * (now - sent))
            self._lock.notify_all()

    # -- the loop --
    def wait_for_robots(self, stop: threading.Event) -> set[int]:
        """Announce 'waiting' until every robot process is alive; returns the missing ones."""
        deadline = time.monotonic() + self.cfg.runtime.start_timeout_s
        while not stop.is_set() and time.monotonic() < deadline:
            self.bus.publish(self.keys.clock(), Clock(seq=0, stamp=0.0, state="waiting", clock=self.cfg.runtime.clock,
                                                      inc=self.inc, end=self.end_s))
            with self._lock:
                if len(self._alive & set(range(self.n))) == self.n:
                    return set()
                self._lock.wait(0.2)
        with self._lock:
            return set(range(self.n)) - self._alive

    def _ask(self, i: int, t: float, frame: bool) -> None:
        """Robot i may answer stamp t from now on (frame: its e2e latency is measured)."""
        with self._lock:
            self._asked[(i, t)] = time.perf_counter() if frame else None
            self.asked += t < self._final_t

    def _publish_tick(self, k: int, t: float, poses: list[Pose], u_applied: np.ndarray,
                      odom_every: int, cam_every: int) -> None:
        with self._lock:
            self._t = t
        if k % odom_every == 0:
            for i, p in enumerate(poses):
                if i == 0:
                    self._ask(0, t, frame=False)  # robot 0 drives on its odometry
                v, w = map(float, u_applied[i])
                self.bus.publish(self.keys.odom(i), Odom(robot=i, seq=k, stamp=t, x=p.x, y=p.y, theta=p.theta, v=v,
                                                         omega=w))
        frames = []
        if k % cam_every == 0:
            for i in self.cameras:
                f = self.world.render(i)
                frames.append((i, Camera.from_arrays(i, k, t, f.rgb, f.depth)))
        visible = [False] + [self.world.leader_box(i) is not None for i in range(1, self.n)]
        self.bus.publish(self.keys.truth(), Truth(seq=k, stamp=t, poses=tuple(tuple(p) for p in poses),
                                                  visible=tuple(visible)))
        for i, msg in frames:
            if i > 0:
                self._ask(i, t, frame=True)
            self.bus.publish(self.keys.camera(i), msg)
        self.bus.publish(self.keys.clock(), Clock(seq=k, stamp=t, state="running", clock=self.cfg.runtime.clock,
                                                  inc=self.inc, end=self.end_s))

    def _wait_commands(self, t: float) -> bool:
        """Lockstep: wait until every live robot answered stamp t; False on timeout."""
        deadline = time.monotonic() + self.cfg.runtime.lockstep_timeout_s
        with self._lock:
            while True:
                pending = [i for i in self._alive
                           if i < self.n and (self._cmd[i] is None or self._cmd[i].stamp < t - 1e-9)]
                if not pending:
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._lock.wait(left)

    def _log(self, t: float, poses: list[Pose]) -> None:
        if not self.rec.enabled:
            return
        self.rec.time(t)
        cam = self.cfg.camera
        self.rec.poses(poses, cam.psi_max_rad, cam.depth_max_m, self.cfg.controller.d_m)
        vals = {}
        for i, s in enumerate(pair_states(poses, self.cfg.controller.d_m)):
            if s is not None:
                vals.update({f"truth/pair/{i}/L": s.L, f"truth/pair/{i}/alpha": s.alpha, f"truth/pair/{i}/phi": s.phi})
        self.rec.scalars(vals)

    def run(self, stop: threading.Event) -> SimResult:
        route = self.world.route
        self.rec.route(np.array([[p.x, p.y] for p in map(route.pose_at, np.linspace(0, route.length_m, 200))]))
        dt, n_ticks = self.dt, int(round(self.duration_s / self.dt))
        odom_every = ticks_between(self.cfg.runtime.odom_rate_hz, dt)
        cam_every = ticks_between(self.cfg.camera.rate_hz, dt)
        poses = self.world.poses()
        u_applied = np.zeros((self.n, 2))
        timeouts = stopped = 0
        late = 0.0
        with self._lock:
            self._final_t = n_ticks * dt - 1e-9  # the last tick is published, never waited for
        start = time.perf_counter()
        k = 0
        for k in range(n_ticks + 1):
            if stop.is_set():
                break
            t = k * dt
            if k > 0:
                t_prev = t - dt
                if self.lockstep:
                    timeouts += not self._wait_commands(t_prev)
                else:
                    stop.wait(max(0.0, start + t - time.perf_counter()))
                    late = max(late, time.perf_counter() - start - t)
                with self._lock:
                    cmds = list(self._cmd)
                    self._asked = {key: w for key, w in self._asked.items() if key[1] > t - 1.0}
                for i, c in enumerate(cmds):
                    fresh = c is not None and t_prev - c.stamp <= self.cfg.runtime.cmd_timeout_s
                    stopped += c is not None and not fresh
                    u_applied[i] = clip_command(np.array([c.v, c.omega]), self.cfg.actuator) if fresh else 0.0
                poses = [integrate_unicycle(p, u_applied[i], dt) for i, p in enumerate(poses)]
                self.world.set_poses(poses, stamp=t)
            self._publish_tick(k, t, poses, u_applied, odom_every, cam_every)
            self._log(t, poses)
        wall = time.perf_counter() - start
        with self._lock:
            e2e = list(self._e2e)
        return SimResult(k, k * dt, wall, e2e, timeouts, stopped, n_ticks, 1e3 * late)

    def finish(self, result: SimResult) -> None:
        """Tell the robots the run is over and publish the final counters."""
        e2e = percentiles(result.e2e_ms)
        counters = {
            "ticks": result.ticks, "sim_time_s": result.sim_time_s, "wall_s": result.wall_s,
            "realtime_factor": result.realtime_factor, "e2e_p50_ms": e2e["p50"] or math.nan,
            "e2e_p99_ms": e2e["p99"] or math.nan, "e2e_n": e2e["n"], "lockstep_timeouts": result.lockstep_timeouts,
            "cmd_timeout_robot_ticks": result.stopped_by_timeout, "rejected_payloads": self.bus.rejected_total(),
            "rejected_oversize": self.bus.oversize_total(),
            "foreign_cmds": self._foreign, "planned_ticks": result.planned_ticks,
            "max_tick_late_ms": result.max_tick_late_ms, "asked": self.asked, "answered": self.answered,
            **{f"rejected_{k}": v for k, v in self.rejected.items()},
        }
        counters = {key: (v if v == v else -1.0) for key, v in counters.items()}  # NaN -> -1 (no sample)
        for _ in range(3):  # best effort: the clock and counters are what shut the run down
            self.bus.publish(self.keys.stats("sim"), Stats(source="sim", stamp=result.sim_time_s, counters=counters))
            self.bus.publish(self.keys.clock(), Clock(seq=result.ticks, stamp=result.sim_time_s, state="done",
                                                      clock=self.cfg.runtime.clock, inc=self.inc, end=self.end_s))
            time.sleep(0.05)
        # This session routes every other (hub mode): hold it until the robots' final counters are out.
        deadline = time.monotonic() + LEAVE_TIMEOUT_S
        with self._lock:
            while self._alive and time.monotonic() < deadline:
                self._lock.wait(0.05)

    def close(self) -> None:
        self._liveliness.undeclare()
        self.world.close()
        self.rec.close()
