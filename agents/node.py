"""The robot process: one robot of the chain on the bus.

Leader (robot 0, no --leader): each odometry message -> route-following command (LeaderCore).
Follower (robot i, leader j): each camera frame -> FollowerCore (estimate, alpha from headings,
formation controller, CBF filter or baseline) -> command. Both publish the command on their
cmd_vel key and their state (v, omega, IMU theta, stamp, seq) for their own follower.

The leader's state reaches a follower through a LinkImpairment in the run's clock: a State
stamped s enters the link at s and is usable once due at the frame's stamp (in lockstep, due
strictly before the current tick). The core propagates theta_{i-1} over the state's age and
stops the robot once it is stale. In lockstep a follower steps on the frame of tick k only once
the odometry of the last odometry tick <= k and its leader's state of the last one < k have
arrived (both were sent before the simulator published tick k; other keys, other priorities,
so they may come after the frame), waiting at most half runtime.lockstep_timeout_s (a step
without them is counted, `late_inputs`, and the leader's state is not waited for again until one
arrives: a dead leader costs one wait): what a step sees does not depend on thread timing, and
two runs of one configuration repeat exactly.

Only the newest frame is processed; one that is replaced before it was processed is counted as
skipped. Ground truth is read only by the explicit oracle estimator (--estimator oracle).

What is admitted (agents/admission.py), each rejection counted by reason (`rejected_<reason>`):
clocks of the simulator heard first only, frames, odometry and states not implausibly ahead of
its clock, frames newer than the last one taken, the leader's newest incarnation and within it a
newer seq. The run ends when the simulator's clock says 'done' for the last tick heard: at once
when that tick is the run's planned last one (Clock.end), else (a simulator stopped early) once
its liveliness token goes or no tick follows within runtime.lockstep_timeout_s + 1 s (a 'done'
contradicted by a later tick is rejected); a robot that hears nothing from
its simulator, or from its leader while the simulator runs, for runtime.peer_lost_s ends with
`outcome` set to the one-line reason (the process then exits 1).
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter, OrderedDict

import numpy as np

from agents.admission import LeaderGate, SimClock
from agents.control.margin import ConformalMargin
from agents.core import FollowerCore, LeaderCore, LeaderState, Odometry, StepOutput
from agents.perception.estimate import TIMED_PARTS
from common.bus import Bus
from common.config import ConfigError, FovguardConfig
from common.geometry import PairState, Pose, pair_state
from common.link import LinkImpairment
from common.messages import Camera, Clock, CmdVel, Diag, Odom, State, Stats, Truth, new_incarnation
from common.mission import OvalRoute, ticks_between
from common.recording import Recorder
from common.step import NAN4
from common.unicycle import clip_command

STATS_PERIOD_S = 0.5
WAKE_S = 0.1  # the loop looks at its clocks at least this often [s]
LAST_INPUT_WAIT_S = 1.0  # after the planned 'done', the longest wait for the last tick's input [s]


def require_model(estimator: str, model_path: str | None) -> None:
    """ConfigError (a one-line CLI error) when a follower's learned estimator has no model file."""
    if estimator == "learned" and not model_path:
        raise ConfigError("--estimator learned needs --model PATH")


def make_estimator(kind: str, cfg: FovguardConfig, model_path: str | None, seed: int):
    """'learned' (MLP + double box, needs model_path) or the explicit truth-fed 'oracle'."""
    if kind == "oracle":
        from agents.perception.oracle import OracleEstimator

        est = cfg.estimator
        return OracleEstimator(cfg, est.noise_L_std_m, est.noise_phi_std_rad, seed=seed)
    if kind == "learned":
        from agents.perception.estimator import LearnedEstimator

        require_model(kind, model_path)
        learned = LearnedEstimator(model_path, cfg)
        learned.warm_up()  # before the process announces itself: the first frame is then a usual one
        return learned
    raise ValueError(f"unknown estimator {kind!r}: expected 'learned' or 'oracle'")


class AgentNode:
    """State and loop of one robot process; `run(stop)` returns when the sim says 'done'."""

    def __init__(self, cfg: FovguardConfig, robot: int, leader: int | None, bus: Bus, route: OvalRoute,
                 controller: str = "cbf", estimator: str = "oracle", model_path: str | None = None,
                 recorder: Recorder | None = None, margin: ConformalMargin | None = None) -> None:
        if leader is not None and (leader == robot or leader < 0):
            raise ValueError(f"robot {robot} cannot follow robot {leader}")
        self.cfg, self.i, self.leader, self.bus = cfg, robot, leader, bus
        self.keys = bus.keys
        self.rec = recorder or Recorder(cfg.bus.run, None)
        self.lockstep = cfg.runtime.clock == "lockstep"
        self.estimator_kind = estimator
        self._cv = threading.Condition()
        self._odom: Odom | None = None
        self._odom_new = False
        self._frame: tuple[Camera, float] | None = None  # newest unprocessed frame, wall time received
        self._truth: OrderedDict[float, Truth] = OrderedDict()
        self.inc = new_incarnation()
        self._started = time.monotonic()
        self.clock = SimClock(cfg.runtime.stamp_lead_s, 100.0 if self.lockstep else 1.5, self._started)
        self._running_stamp = -math.inf  # newest 'running' tick heard [s]
        self._stepped = -math.inf  # stamp of the last input stepped on [s]
        self._end = math.nan  # the run's last tick, from the simulator's running clocks [s]
        self._done_at: tuple[float, float, bool] | None = None  # (wall time, stamp, planned end) of a 'done'
        self._frame_stamp = -math.inf  # newest frame taken [s]
        self._input_at: float | None = None  # wall time of the last frame (follower) or odometry (leader)
        self._state_at: float | None = None  # wall time of the last leader state, from the first tick on
        self._state_stamp = -math.inf  # the newest leader state's stamp admitted [s]
        self._leader_late = False  # a lockstep wait for the leader's state timed out; reset by its next state
        self._odom_every = ticks_between(cfg.runtime.odom_rate_hz, cfg.sim.dt_s)
        self.outcome: str | None = None  # why the robot gave up (None: the run ended, or a signal)
        self.rejected: Counter[str] = Counter()
        self._sim_gone = False  # the simulator's liveliness token was withdrawn
        bus.watch_alive("sim", self._on_sim_alive)
        self.count = {"frames": 0, "processed": 0, "skipped": 0, "odom": 0, "steps": 0, "late_truth": 0,
                      "late_inputs": 0, "foreign": 0, "max_input_gap_ms": 0.0, "max_publish_ms": 0.0,
                      "max_clock_gap_ms": 0.0}
        self._compute_ms: list[float] = []  # frame received -> command published [ms]
        # of which the estimator's estimate() call and its parts [ms] (PerceptionEstimate.timings_ms)
        self._estimate_ms: dict[str, list[float]] = {part: [] for part in TIMED_PARTS}
        self.seq = 0
        self.latest_leader: LeaderState | None = None
        bus.subscribe(self.keys.odom(robot), Odom, self._on_odom)
        bus.subscribe(self.keys.clock(), Clock, self._on_clock)
        if leader is None:
            self.core = LeaderCore(cfg, route)
            self.gate = None
        else:
            self.estimator = make_estimator(estimator, cfg, model_path, seed=cfg.estimator.oracle_seed + robot)
            self.core = FollowerCore(cfg, controller, self.estimator, margin)
            self.link = LinkImpairment.from_config(cfg.link, seed=cfg.link.seed + robot)
            self.gate = LeaderGate(silence_s=cfg.link.stale_after_s)
            self._link_lock = threading.Lock()
            bus.subscribe(self.keys.camera(robot), Camera, self._on_camera)
            bus.subscribe(self.keys.state(leader), State, self._on_state)
            if estimator == "oracle":
                bus.subscribe(self.keys.truth(), Truth, self._on_truth)

    # -- bus callbacks (Zenoh threads) --
    def _admit(self, stamp: float, kind: str) -> bool:
        """False (counted as future_<kind>) for a stamp implausibly ahead of the simulator's clock; holds _cv."""
        if self.clock.plausible(stamp, time.monotonic()):
            return True
        self.rejected[f"future_{kind}"] += 1
        return False

    def _input_arrived(self) -> None:
        """Note the wall time of a frame (follower) or odometry (leader) and the longest gap; holds _cv."""
        now = time.monotonic()
        if self._input_at is not None:
            self.count["max_input_gap_ms"] = max(self.count["max_input_gap_ms"], 1e3 * (now - self._input_at))
        self._input_at = now

    def _own(self, robot: int) -> bool:
        """Whether a message names this robot; one naming another is counted and dropped."""
        if robot != self.i:
            self.count["foreign"] += 1
        return robot == self.i

    def _on_odom(self, m: Odom) -> None:
        if not self._own(m.robot):
            return
        with self._cv:
            if not self._admit(m.stamp, "odom"):
                return
            if self._odom is None or m.stamp >= self._odom.stamp:
                if self.leader is None:
                    self.count["skipped"] += self._odom_new
                    self._input_arrived()
                self._odom, self._odom_new = m, True
                self.count["odom"] += 1
                self._cv.notify_all()

    def _on_camera(self, m: Camera) -> None:
        if not self._own(m.robot):
            return
        now = time.perf_counter()
        with self._cv:
            if not self._admit(m.stamp, "frame"):
                return
            if m.stamp <= self._frame_stamp:
                self.rejected["old_frame"] += 1
                return
            self._frame_stamp = m.stamp
            self.count["frames"] += 1
            self._input_arrived()
            if self._frame is not None:
                self.count["skipped"] += 1
            self._frame = (m, now)
            self._cv.notify_all()

    def _on_state(self, m: State) -> None:
        if m.robot != self.leader:
            self.count["foreign"] += 1
            return
        with self._cv:
            if not self._admit(m.stamp, "state"):
                return
            self._state_at = time.monotonic()
            self._state_stamp = max(self._state_stamp, m.stamp)
            self._leader_late = False
            self._cv.notify_all()
        with self._link_lock:
            self.link.send(m, m.stamp)  # enters the link when it was valid: the run's clock

    def _on_truth(self, m: Truth) -> None:
        with self._cv:
            self._truth[m.stamp] = m
            while len(self._truth) > 64:
                self._truth.popitem(last=False)
            self._cv.notify_all()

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
                if self._running_stamp == -math.inf and self._state_at is None:
                    self._state_at = now  # the leader's silence counts from the first tick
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

    def _on_sim_alive(self, alive: bool) -> None:
        with self._cv:
            self._sim_gone = not alive
            self._cv.notify_all()

    # -- publishing --
    def _publish(self, stamp: float, u: np.ndarray, theta: float) -> None:
        v, w = float(u[0]), float(u[1])
        self.seq += 1
        t0 = time.perf_counter()
        self.bus.publish(self.keys.state(self.i), State(self.i, self.seq, stamp, v, w, theta, self.inc))
        self.bus.publish(self.keys.cmd_vel(self.i), CmdVel(self.i, self.seq, stamp, v, w))
        self.count["max_publish_ms"] = max(self.count["max_publish_ms"], 1e3 * (time.perf_counter() - t0))

    def stats(self) -> dict:
        c = dict(self.count)
        c["rejected_payloads"] = self.bus.rejected_total()
        c["rejected_oversize"] = self.bus.oversize_total()
        c["handler_errors"] = self.bus.handler_errors
        with self._cv:
            rejected = self.rejected + (self.gate.rejected if self.gate is not None else Counter())
        c.update({f"rejected_{k}": v for k, v in sorted(rejected.items())})
        if self.leader is not None:
            with self._link_lock:
                link = self.link.counters()
            c.update({f"link_{k}": v for k, v in link.items()})
        if self._compute_ms:
            c["compute_p50_ms"] = float(np.percentile(self._compute_ms, 50))
            c["compute_p99_ms"] = float(np.percentile(self._compute_ms, 99))
            for part, xs in self._estimate_ms.items():
                est = np.asarray(xs)
                if np.isfinite(est).any():
                    name = "estimate" if part == "total" else f"estimate_{part}"
                    c[f"{name}_p50_ms"] = float(np.nanpercentile(est, 50))
                    c[f"{name}_p99_ms"] = float(np.nanpercentile(est, 99))
        return c

    def publish_stats(self, stamp: float) -> None:
        self.bus.publish(self.keys.stats(f"robot/{self.i}"), Stats(f"robot/{self.i}", stamp, self.stats()))

    # -- steps --
    def _leader_step(self, m: Odom) -> None:
        odom = Odometry(m.x, m.y, m.theta, m.v, m.omega, m.stamp)
        u = clip_command(self.core.step(m.stamp, odom), self.cfg.actuator)
        self._publish(m.stamp, u, m.theta)
        self.count["steps"] += 1

    def _leader_state(self, t: float) -> LeaderState | None:
        with self._link_lock:
            due = self.link.deliver(t - 0.5 * self.cfg.sim.dt_s if self.lockstep else t)
        for m in due:
            with self._cv:
                used = self.gate.offer(m.inc, m.seq, t)
            if used:
                self.latest_leader = LeaderState(m.v, m.omega, m.theta, m.stamp, m.seq)
        return self.latest_leader

    def _oracle_truth(self, t: float) -> bool:
        """Give the oracle the truth of the frame's tick (waits for it: 0.2 s, in lockstep as long as for
        the step's other inputs); False if none came."""
        deadline = time.monotonic() + (0.5 * self.cfg.runtime.lockstep_timeout_s if self.lockstep else 0.2)
        with self._cv:
            while t not in self._truth and time.monotonic() < deadline:  # also after a done: its last tick
                self._cv.wait(0.01)
            truth = self._truth.get(t)
        if truth is None or len(truth.poses) <= self.i:
            self.count["late_truth"] += 1
            return False
        lead, me = Pose(*truth.poses[self.leader]), Pose(*truth.poses[self.i])
        self.estimator.set_truth(pair_state(lead, me, self.cfg.controller.d_m), visible=truth.visible[self.i])
        return True

    def _follower_step(self, frame: Camera, received: float, odom_msg: Odom | None) -> None:
        t = frame.stamp
        if odom_msg is None:  # no own heading yet: nothing safe to compute, answer with a stop
            self.seq += 1
            self.bus.publish(self.keys.cmd_vel(self.i), CmdVel(self.i, self.seq, t, 0.0, 0.0))
            return
        odom = Odometry(odom_msg.x, odom_msg.y, odom_msg.theta, odom_msg.v, odom_msg.omega, odom_msg.stamp)
        leader = self._leader_state(t)
        rgb, depth = frame.rgb_array(), frame.depth_array()
        if self.estimator_kind == "oracle" and not self._oracle_truth(t):
            self.estimator.set_truth(PairState(math.nan, math.nan, math.nan), visible=False)  # no truth: no fix
        out = self.core.step(t, rgb, depth, odom, leader)
        u = clip_command(out.u, self.cfg.actuator)
        self._publish(t, u, odom.theta)
        compute_ms = 1e3 * (time.perf_counter() - received)
        self._compute_ms.append(compute_ms)
        timings = out.estimate.timings_ms if out.estimate else {}
        for part, xs in self._estimate_ms.items():
            xs.append(timings.get(part, math.nan))
        if len(self._compute_ms) > 20000:
            for xs in (self._compute_ms, *self._estimate_ms.values()):
                del xs[:10000]
        self._diag(frame, out, u, compute_ms)
        self.count["steps"] += 1
        self.count["processed"] += 1

    def _diag(self, frame: Camera, out: StepOutput, u: np.ndarray, compute_ms: float) -> None:
        e = out.estimate
        box = tuple(float(b) for b in e.box) if e is not None and e.box is not None else NAN4
        msg = Diag(
            robot=self.i, seq=self.seq, stamp=frame.stamp, u=(float(u[0]), float(u[1])), box=box,
            leader_age_s=float(out.diagnostics.get("leader_age_s", math.nan)), compute_ms=compute_ms,
            **vars(out.record()),
        )
        self.bus.publish(self.keys.diag(self.i), msg)
        self._log(frame, msg, out)

    def _log(self, frame: Camera, d: Diag, out: StepOutput) -> None:
        if not self.rec.enabled:
            return
        i, cam = self.i, self.cfg.camera
        self.rec.time(d.stamp)
        if frame.seq % self.cfg.runtime.rerun_image_every == 0:
            phi = d.est[2]
            label = f"phi {math.degrees(phi):+.1f} deg" if math.isfinite(phi) else "no fix"
            self.rec.camera(i, frame.rgb_array(), d.box if math.isfinite(d.box[0]) else None, label)
        psi, (L_d, a_d) = cam.psi_max_rad, d.setpoint
        vals = {
            f"robot/{i}/L/est": d.est[0], f"robot/{i}/L/setpoint": L_d, f"robot/{i}/L/bound_lo": cam.depth_min_m,
            f"robot/{i}/alpha/est": d.est[1], f"robot/{i}/alpha/setpoint": a_d,
            f"robot/{i}/phi/est": d.est[2], f"robot/{i}/phi/bound_lo": -psi, f"robot/{i}/phi/bound_hi": psi,
            f"robot/{i}/filter/active": float(d.modified), f"robot/{i}/filter/slack": d.slack,
            f"robot/{i}/cmd/v/nominal": d.u_nominal[0], f"robot/{i}/cmd/v/filtered": d.u[0],
            f"robot/{i}/cmd/omega/nominal": d.u_nominal[1], f"robot/{i}/cmd/omega/filtered": d.u[1],
            f"robot/{i}/leader_age_s": d.leader_age_s, f"robot/{i}/compute_ms": d.compute_ms,
        }
        vals.update({f"robot/{i}/h/h{j + 1}": h for j, h in enumerate(d.h)})
        with self._link_lock:
            vals.update({f"robot/{i}/link/{k}": float(v) for k, v in self.link.counters().items()})
        self.rec.scalars(vals)

    # -- loop --
    def _pending(self) -> bool:
        """Whether an input waits to be stepped on; holds _cv."""
        return self._frame is not None or (self.leader is None and self._odom_new)

    def _step_inputs_arrived(self, t: float) -> bool:
        """Lockstep: whether the odometry and the leader's state a step on the frame stamped t [s]
        reads have arrived (module docstring); holds _cv."""
        dt, every = self.cfg.sim.dt_s, self._odom_every
        k = round(t / dt)
        own = (k // every) * every * dt
        if self._odom is None or self._odom.stamp < own - 0.5 * dt:
            return False
        return k < 1 or self._leader_late or self._state_stamp >= ((k - 1) // every) * every * dt - 0.5 * dt

    def _await_step_inputs(self) -> None:
        """Lockstep: wait (holding _cv) until the pending frame's inputs have arrived, at most half
        runtime.lockstep_timeout_s; a newer frame replacing it is waited for instead."""
        deadline = time.monotonic() + 0.5 * self.cfg.runtime.lockstep_timeout_s
        while not self._step_inputs_arrived(self._frame[0].stamp):
            left = deadline - time.monotonic()
            if left <= 0.0:
                self.count["late_inputs"] += 1
                self._leader_late = True
                return
            self._cv.wait(min(left, WAKE_S))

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
        elif self.leader is not None and self._state_at is not None and now - self._state_at > lost_s:
            self.outcome = f"lost its leader robot {self.leader}: no state for {now - self._state_at:.0f} s"
        return self.outcome is not None

    def run(self, stop: threading.Event) -> dict:
        """Process inputs until the run ends (see the module docstring) or stop is set; returns the counters."""
        last_stats = 0.0
        stamp = math.nan
        while not stop.is_set():
            with self._cv:
                if not self._pending():
                    self._cv.wait(WAKE_S)
                if not self._pending() and self._ended():
                    break
                if self.lockstep and self.leader is not None and self._frame is not None:
                    self._await_step_inputs()
                frame, self._frame = self._frame, None
                odom, new_odom = self._odom, self._odom_new
                self._odom_new = False
            if self.leader is None and new_odom and odom is not None:
                self._leader_step(odom)
                stamp = odom.stamp
            elif frame is not None:
                self._follower_step(frame[0], frame[1], odom)
                stamp = frame[0].stamp
            if math.isfinite(stamp):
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
        if self.leader is not None:
            self.estimator.close()
        self.rec.close()
