"""Robot i > 0: each camera frame -> FollowerCore (estimate, alpha from headings, formation controller, CBF
filter or baseline) -> command, published with its state for its own follower and its step record (Diag).

Its leader is robot i - 1. The leader's state reaches it through a LinkImpairment in the run's clock: a
State stamped s enters the link at s and is usable once due at the frame's stamp (in lockstep, due strictly
before the current tick), and only the leader's newest incarnation, then a newer seq, is taken
(agents/admission.LeaderGate). The core propagates theta_{i-1} over the state's age and stops the robot
once it is stale. In lockstep a step on the frame of tick k waits, at most half runtime.lockstep_timeout_s,
for the odometry and the leader's state it reads (agents/admission.LockstepInputs; a step without them is
counted, `late_inputs`). Ground truth is read only by the explicit oracle estimator (run.estimator = oracle).
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter, OrderedDict

from fovguard.agents.admission import LeaderGate, LockstepInputs
from fovguard.agents.control.margin import ConformalMargin
from fovguard.agents.core import FollowerCore, StepOutput
from fovguard.agents.io import Frame, RobotIO
from fovguard.agents.node.base import RobotNode
from fovguard.agents.perception.estimate import TIMED_PARTS, Estimator
from fovguard.common.bus import Bus
from fovguard.common.config import FovguardConfig
from fovguard.common.geometry import PairState, Pose, pair_state
from fovguard.common.link import LinkImpairment
from fovguard.common.messages import Diag, Odom, State, Truth
from fovguard.common.mission import ticks_between
from fovguard.common.recording import Recorder
from fovguard.common.stats import percentiles
from fovguard.common.step import NAN4
from fovguard.common.unicycle import clip_command


def make_estimator(cfg: FovguardConfig, robot: int) -> Estimator:
    """run.estimator's estimator for robot `robot`: the learned one (its model warmed up) or the truth-fed oracle."""
    if cfg.run.estimator == "oracle":
        from fovguard.agents.perception.oracle import OracleEstimator

        est = cfg.estimator
        return OracleEstimator(cfg, est.noise_L_std_m, est.noise_phi_std_rad, seed=est.oracle_seed + robot)
    from fovguard.agents.perception.estimator import LearnedEstimator

    learned = LearnedEstimator(cfg.run.model, cfg)
    learned.warm_up()  # before the process announces itself: the first frame is then a usual one
    return learned


class FollowerNode(RobotNode):
    """Follower `robot` of robot - 1, stepping on its camera frames."""

    def __init__(self, cfg: FovguardConfig, robot: int, bus: Bus, io: RobotIO, estimator: Estimator,
                 margin: ConformalMargin | None = None, recorder: Recorder | None = None) -> None:
        if robot < 1:
            raise ValueError(f"robot {robot} has no leader to follow")
        super().__init__(cfg, robot, bus, io, recorder)
        self.leader = robot - 1
        self.oracle = cfg.run.estimator == "oracle"
        self.estimator = estimator
        self.core = FollowerCore(cfg, cfg.run.controller, estimator, margin)
        self.link = LinkImpairment.from_config(cfg.link, seed=cfg.link.seed + robot)
        self._link_lock = threading.Lock()
        self.gate = LeaderGate(silence_s=cfg.link.stale_after_s)
        self.inputs = LockstepInputs(cfg.sim.dt_s, ticks_between(cfg.runtime.odom_rate_hz, cfg.sim.dt_s))
        self._frame: tuple[Frame, float] | None = None  # newest unprocessed frame, wall time received
        self._frame_stamp = -math.inf  # newest frame taken [s]
        self._state_at: float | None = None  # wall time of the last leader state, from the first tick on
        self._truth: OrderedDict[float, Truth] = OrderedDict()
        self.latest_leader: State | None = None
        self.count.update({"late_truth": 0, "late_inputs": 0})
        self._compute_ms: list[float] = []  # frame received -> command published [ms]
        # of which the estimator's estimate() call and its parts [ms] (PerceptionEstimate.timings_ms)
        self._estimate_ms: dict[str, list[float]] = {part: [] for part in TIMED_PARTS}
        bus.subscribe(self.keys.state(self.leader), State, self._on_state)
        if self.oracle:
            bus.subscribe(self.keys.truth(), Truth, self._on_truth)
        io.start(self._on_odom, self._on_frame)

    # -- inputs (the transports' threads) --
    def _took_odom(self, m: Odom) -> None:
        self.inputs.odom(m.stamp)

    def _on_frame(self, m: Frame) -> None:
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
        with self._cv:
            if m.robot != self.leader:
                self.count["foreign"] += 1
                return
            if not self._admit(m.stamp, "state"):
                return
            self._state_at = time.monotonic()
            self.inputs.state(m.stamp)
            self._cv.notify_all()
        with self._link_lock:
            self.link.send(m, m.stamp)  # enters the link when it was valid: the run's clock

    def _on_truth(self, m: Truth) -> None:
        with self._cv:
            self._truth[m.stamp] = m
            while len(self._truth) > 64:
                self._truth.popitem(last=False)
            self._cv.notify_all()

    def _clock_started(self, now: float) -> None:
        if self._state_at is None:
            self._state_at = now  # the leader's silence counts from the first tick

    def _peer_lost(self, now: float) -> str | None:
        if self._state_at is not None and now - self._state_at > self.cfg.runtime.peer_lost_s:
            return f"lost its leader robot {self.leader}: no state for {now - self._state_at:.0f} s"
        return None

    # -- the loop --
    def _pending(self) -> bool:
        return self._frame is not None

    def _take(self) -> tuple[Frame, float, Odom | None] | None:
        if self._frame is None:
            return None
        if self.lockstep:
            self._await_step_inputs()
        (frame, received), self._frame = self._frame, None
        return frame, received, self._odom

    def _await_step_inputs(self) -> None:
        """Lockstep: wait (holding _cv) until the pending frame's inputs have arrived, at most half
        runtime.lockstep_timeout_s; a newer frame replacing it is waited for instead."""
        deadline = time.monotonic() + 0.5 * self.cfg.runtime.lockstep_timeout_s
        while not self.inputs.ready(self._frame[0].stamp):
            left = deadline - time.monotonic()
            if left <= 0.0:
                self.count["late_inputs"] += 1
                self.inputs.gave_up()
                return
            self._cv.wait(min(left, 0.1))

    def _step(self, work: tuple[Frame, float, Odom | None]) -> float:
        frame, received, odom = work
        t = frame.stamp
        if odom is None:  # no own heading yet: nothing safe to compute, answer with a stop
            self.seq += 1
            self.io.command(t, self.seq, 0.0, 0.0)
            return t
        leader = self._leader_state(t)
        if self.oracle and not self._oracle_truth(t):
            self.estimator.set_truth(PairState(math.nan, math.nan, math.nan), visible=False)  # no truth: no fix
        out = self.core.step(t, frame.rgb_array(), frame.depth_array(), odom, leader)
        v, w = clip_command(out.u, self.cfg.actuator)
        self._publish(t, float(v), float(w), odom.theta)
        compute_ms = 1e3 * (time.perf_counter() - received)
        self._compute_ms.append(compute_ms)
        timings = out.estimate.timings_ms if out.estimate else {}
        for part, xs in self._estimate_ms.items():
            xs.append(timings.get(part, math.nan))
        if len(self._compute_ms) > 20000:
            for xs in (self._compute_ms, *self._estimate_ms.values()):
                del xs[:10000]
        self._diag(frame, out, (float(v), float(w)), compute_ms)
        self.count["steps"] += 1
        self.count["processed"] += 1
        return t

    def _leader_state(self, t: float) -> State | None:
        """The leader's newest admitted state the link has delivered by the frame's stamp t [s]."""
        with self._link_lock:
            due = self.link.deliver(t - 0.5 * self.cfg.sim.dt_s if self.lockstep else t)
        for m in due:
            with self._cv:
                used = self.gate.offer(m.inc, m.seq, t)
            if used:
                self.latest_leader = m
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

    # -- outputs --
    def _diag(self, frame: Frame, out: StepOutput, u: tuple[float, float], compute_ms: float) -> None:
        e = out.estimate
        box = tuple(float(b) for b in e.box) if e is not None and e.box is not None else NAN4
        msg = Diag(
            robot=self.i, seq=self.seq, stamp=frame.stamp, u=u, box=box,
            leader_age_s=float(out.diagnostics.get("leader_age_s", math.nan)), compute_ms=compute_ms,
            **vars(out.record()),
        )
        self.bus.publish(self.keys.diag(self.i), msg)
        self._log(frame, msg)

    def _log(self, frame: Frame, d: Diag) -> None:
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
        self.rec.status(i, d.mode, d.filter)

    # -- counters --
    def _role_rejected(self) -> Counter[str]:
        return self.gate.rejected

    def stats(self) -> dict:
        c = super().stats()
        with self._link_lock:
            c.update({f"link_{k}": v for k, v in self.link.counters().items()})
        for name, xs in (("compute", self._compute_ms), *((f"estimate_{part}".removesuffix("_total"), xs)
                                                            for part, xs in self._estimate_ms.items())):
            q = percentiles(xs)
            if q["n"]:
                c[f"{name}_p50_ms"], c[f"{name}_p99_ms"] = q["p50"], q["p99"]
        return c

    def close(self) -> None:
        self.estimator.close()
        super().close()
