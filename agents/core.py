"""The robot's transport-free core: one step turns a frame, the robot's own odometry and the
latest leader state into a command with diagnostics. The robot nodes (agents/node, whatever
driver carries their inputs) and the kinematic chain (deploy/experiments/kinematic.py) both drive
these classes, so there is one control path.

Inputs are the run's own records (common.messages Odom and State: what every driver delivers),
world-frame headings [rad], body-frame commands u = [v m/s, omega rad/s], times in the run's clock [s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fovguard.agents.control.cbf import FilterResult, Measurement, make_filter
from fovguard.agents.control.feedforward import LeaderInputFilter
from fovguard.agents.control.formation import FormationController
from fovguard.agents.control.margin import ConformalMargin
from fovguard.agents.perception.estimate import Estimator, PerceptionEstimate
from fovguard.common.config import FovguardConfig
from fovguard.common.geometry import alpha_from_bearing, wrap_angle
from fovguard.common.messages import Odom, State
from fovguard.common.mission import OvalRoute, RouteFollower, StageSchedule
from fovguard.common.step import FILTER_STOPS, NAN3, NAN4, FilterStatus, Mode, StepRecord


@dataclass
class StepOutput:
    """A command and everything that explains it."""

    u: np.ndarray  # applied command [v, omega]
    u_nominal: np.ndarray  # formation controller's command (zeros when it could not run)
    result: FilterResult | None  # safety filter result; None when no command could be computed
    estimate: PerceptionEstimate | None
    mode: Mode  # common.step.Mode: why the robot commands what it does
    diagnostics: dict = field(default_factory=dict)

    @property
    def filter_status(self) -> FilterStatus:
        """What the filter did this step ("none" when it did not run)."""
        return self.result.status if self.result is not None else "none"

    def record(self) -> StepRecord:
        """This step as the run's per-step record (what Diag carries and the logs stack)."""
        e, r, dg = self.estimate, self.result, self.diagnostics
        est = (e.L, dg.get("alpha_est", math.nan), e.phi) if e is not None else NAN3
        return StepRecord(
            mode=self.mode, stage=int(dg["stage"]), setpoint=(float(dg["L_d"]), float(dg["alpha_d"])),
            est=tuple(map(float, est)), in_view=bool(e is not None and e.in_view),
            u_nominal=tuple(float(x) for x in self.u_nominal), h=tuple(map(float, r.h)) if r else NAN4,
            active=tuple(r.active) if r else (False,) * 4, modified=bool(r.modified) if r else False,
            filter=self.filter_status, slack=float(r.slack) if r else 0.0, solve_us=float(r.solve_us) if r else 0.0,
        )


class FollowerCore:
    """Estimate -> alpha from headings -> formation controller -> safety filter (margin: the conformal
    margins when cfg.cbf.margin is 'conformal', agents.control.margin.load_margin)."""

    def __init__(self, cfg: FovguardConfig, controller: str, estimator: Estimator,
                 margin: ConformalMargin | None = None) -> None:
        self.cfg = cfg
        self.estimator = estimator
        self.controller = FormationController(cfg.controller)
        self.filter = make_filter(controller, cfg.camera, cfg.cbf, cfg.actuator, cfg.controller, margin)
        self.schedule = StageSchedule.from_config(cfg.scenario)
        self.stale_after_s = cfg.link.stale_after_s
        self.hold_lost_s = cfg.controller.hold_lost_s
        self.stop_ramp_s = cfg.controller.stop_ramp_s
        self.feedforward = LeaderInputFilter(cfg.controller.leader_input_tau_s)
        self.last_u = np.zeros(2)
        self._last_seen_t: float | None = None
        self._stop_from: tuple[float, np.ndarray] | None = None  # (t, command) when stopping began

    def _stopping(self, t: float, mode: Mode, est: PerceptionEstimate | None, diag: dict) -> StepOutput:
        """Ramp the command that was running when stopping began linearly to zero."""
        if self._stop_from is None:
            self._stop_from = (t, self.last_u.copy())
            self.feedforward.reset()  # resume from the fresh leader state, not the one before the stop
        t0, u0 = self._stop_from
        u = u0 * max(0.0, 1.0 - (t - t0) / self.stop_ramp_s)
        self.last_u = u
        return StepOutput(u=u, u_nominal=np.zeros(2), result=None, estimate=est, mode=mode, diagnostics=diag)

    def step(
        self, t: float, rgb: np.ndarray | None, depth: np.ndarray | None, odom: Odom, leader: State | None
    ) -> StepOutput:
        est = self.estimator.estimate(rgb, depth)
        L_d, alpha_d = self.schedule.setpoint_at(t)
        diag: dict = {"L_d": L_d, "alpha_d": alpha_d, "stage": self.schedule.index_at(t)}
        if est.in_view:
            self._last_seen_t = t
        if leader is None:
            return self._stopping(t, "no_leader", est, diag)
        age = max(0.0, t - leader.stamp)
        diag["leader_age_s"] = age
        if age > self.stale_after_s:
            return self._stopping(t, "stale_stop", est, diag)
        if not est.has_fix:
            return self._stopping(t, "no_fix", est, diag)
        lost_for = t - self._last_seen_t if self._last_seen_t is not None else math.inf
        if lost_for > self.hold_lost_s:
            return self._stopping(t, "lost_stop", est, diag)
        self._stop_from = None
        theta_l = wrap_angle(leader.theta + leader.omega * age)  # leader heading now, propagated
        u_l = np.array([leader.v, leader.omega])
        alpha = alpha_from_bearing(theta_l, odom.theta, est.phi)
        meas = Measurement(est.L, alpha, est.phi)
        nominal = self.controller.command(meas.L, meas.alpha, meas.phi, self.feedforward.update(t, u_l), L_d, alpha_d)
        result = self.filter.certify(nominal, meas, u_l)
        diag["alpha_est"] = alpha
        self.last_u = result.u
        mode: Mode = "filter_stop" if result.status in FILTER_STOPS else "tracking" if est.in_view else "holding"
        return StepOutput(u=result.u, u_nominal=nominal, result=result, estimate=est, mode=mode, diagnostics=diag)


class LeaderCore:
    """Robot 0: drives the world's route at the scenario speed from its own odometry."""

    def __init__(self, cfg: FovguardConfig, route: OvalRoute) -> None:
        self.follower = RouteFollower(route, cfg.scenario.leader_speed_mps)

    def step(self, t: float, odom: Odom) -> np.ndarray:
        return self.follower.command(odom.pose)
