"""The mission: the leader's route and the stage schedule of formation set points.

World frame, metres and radians. The route is an oval (two straights joined by half-circles)
driven counter-clockwise at constant speed; a small feedback term keeps the leader on it
whatever the integrator, so the same route follower drives the kinematic chain, the pybullet
world and the leader process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fovguard.common.config import FovguardConfig, ScenarioConfig, Stage
from fovguard.common.geometry import Pose, front_point, wrap_angle


@dataclass(frozen=True)
class OvalRoute:
    """Stadium-shaped closed route centred at (cx, cy), straights parallel to the x axis.

    Arc length s = 0 is the start of the bottom straight, heading +x.
    """

    straight_m: float
    radius_m: float
    cx: float = 0.0
    cy: float = 0.0

    @classmethod
    def from_config(cls, cfg: ScenarioConfig) -> "OvalRoute":
        """The scenario's route, centred at the origin."""
        return cls(cfg.route_straight_m, cfg.route_radius_m)

    @property
    def length_m(self) -> float:
        return 2.0 * self.straight_m + 2.0 * math.pi * self.radius_m

    def pose_at(self, s: float) -> Pose:
        """Pose on the route at arc length s [m] (wrapped to one lap)."""
        S, R = self.straight_m, self.radius_m
        s = s % self.length_m
        half_arc = math.pi * R
        if s < S:  # bottom straight, heading +x
            return Pose(self.cx - S / 2 + s, self.cy - R, 0.0)
        s -= S
        if s < half_arc:  # right half-circle
            a = -math.pi / 2 + s / R
            return Pose(self.cx + S / 2 + R * math.cos(a), self.cy + R * math.sin(a), wrap_angle(a + math.pi / 2))
        s -= half_arc
        if s < S:  # top straight, heading -x
            return Pose(self.cx + S / 2 - s, self.cy + R, wrap_angle(math.pi))
        s -= S
        a = math.pi / 2 + s / R  # left half-circle
        return Pose(self.cx - S / 2 + R * math.cos(a), self.cy + R * math.sin(a), wrap_angle(a + math.pi / 2))

    def curvature_at(self, s: float) -> float:
        """Signed curvature [1/m] at arc length s (positive = turning left)."""
        S, R = self.straight_m, self.radius_m
        s = s % self.length_m
        on_arc = (S <= s < S + math.pi * R) or (s >= 2 * S + math.pi * R)
        return 1.0 / R if on_arc else 0.0

    def project(self, x: float, y: float) -> float:
        """Arc length [m] of the route point nearest to (x, y)."""
        S, R = self.straight_m, self.radius_m
        px, py = x - self.cx, y - self.cy
        if px > S / 2:  # right half-circle
            a = math.atan2(py, px - S / 2)
            return S + (a + math.pi / 2) * R
        if px < -S / 2:  # left half-circle
            a = math.atan2(py, px + S / 2) % (2 * math.pi)
            return 2 * S + math.pi * R + (a - math.pi / 2) * R
        if py < 0:
            return px + S / 2
        return S + math.pi * R + (S / 2 - px)


class RouteFollower:
    """Constant-speed route tracking: feed-forward curvature plus heading and lateral feedback.

    command(pose) -> (v [m/s], omega [rad/s]) for the robot at `pose` (world frame).
    """

    def __init__(self, route: OvalRoute, speed_mps: float, k_heading: float = 1.5, k_lateral: float = 1.0) -> None:
        self.route = route
        self.speed = speed_mps
        self.k_heading = k_heading
        self.k_lateral = k_lateral

    def command(self, pose: Pose) -> np.ndarray:
        s = self.route.project(pose.x, pose.y)
        ref = self.route.pose_at(s)
        # Lateral error: positive when the robot is left of the route.
        e_lat = -math.sin(ref.theta) * (pose.x - ref.x) + math.cos(ref.theta) * (pose.y - ref.y)
        e_head = wrap_angle(pose.theta - ref.theta)
        kappa = self.route.curvature_at(s)
        omega = self.speed * kappa - self.k_heading * e_head - self.k_lateral * e_lat
        return np.array([self.speed, omega])


class StageSchedule:
    """Set points (L_d, alpha_d) over time; after the last stage its set points are held."""

    def __init__(self, stages: tuple[Stage, ...]) -> None:
        self.stages = stages
        self.starts = np.cumsum([0.0] + [s.duration_s for s in stages])

    @classmethod
    def from_config(cls, cfg: ScenarioConfig) -> "StageSchedule":
        return cls(cfg.stages)

    @property
    def duration_s(self) -> float:
        return float(self.starts[-1])

    def spans_until(self, t_end: float) -> list[tuple[float, float]]:
        """(start, end) [s] of each stage that began before t_end, the last one cut at t_end
        (a run shorter than the schedule plots only the stages it ran)."""
        return [(float(lo), float(min(hi, t_end))) for lo, hi in zip(self.starts[:-1], self.starts[1:]) if lo < t_end]

    def index_at(self, t: float) -> int:
        """Index of the stage running at time t [s]."""
        k = int(np.searchsorted(self.starts, t, side="right")) - 1
        return min(max(k, 0), len(self.stages) - 1)

    def setpoint_at(self, t: float) -> tuple[float, float]:
        """(L_d [m], alpha_d [rad]) at time t [s]."""
        st = self.stages[self.index_at(t)]
        return st.L_d_m, st.alpha_d_rad


@dataclass(frozen=True)
class AheadEnvelope:
    """Where the robot ahead of a leader stands in a chain, as the leader's pair state to it: the
    range of L [m] and the amplitudes of alpha and phi [rad] (phi inside the leader's own view, as
    its filter keeps it). Datasets and calibration drives put a third robot there, since a
    follower's camera often sees its leader's leader too."""

    L_range_m: tuple[float, float] = (1.0, 2.5)
    alpha_amp_rad: float = 0.6
    phi_amp_rad: float = 0.4


CHAIN_AHEAD = AheadEnvelope()


def initial_chain(route: OvalRoute, n_robots: int, spacing_m: float, d: float, start_max_m: float) -> list[Pose]:
    """Start poses on the route, all heading along it. Each follower stands behind its leader
    on the route where its front point is spacing_m [m] from the leader's centre. Robot 0
    starts (N - 1)(spacing_m + d) along the bottom straight, at most start_max_m [m]: a short
    chain stands directly behind on the straight (alpha = 0), and every chain reaches the
    stage-2 conflict at about the same place; the followers of a longer chain continue around
    the half-circle behind (on the route, never out among the scenery)."""
    s = min((n_robots - 1) * (spacing_m + d), start_max_m, route.straight_m)
    poses = [route.pose_at(s)]
    for _ in range(1, n_robots):
        lead = poses[-1]

        def gap(ds: float) -> float:
            fx, fy = front_point(route.pose_at(s - ds), d)
            return math.hypot(lead.x - fx, lead.y - fy) - spacing_m

        lo, hi = 0.0, spacing_m + d
        while gap(hi) < 0.0:  # chord shorter than the arc on a curve: widen the bracket
            hi *= 1.5
        for _ in range(60):  # bisection; gap grows with ds while the chord < the diameter
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if gap(mid) < 0.0 else (lo, mid)
        s -= hi
        poses.append(route.pose_at(s))
    return poses


def start_poses(cfg: FovguardConfig, route: OvalRoute, n_robots: int) -> list[Pose]:
    """initial_chain with the configured spacing, front-point offset and leader start."""
    sc = cfg.scenario
    return initial_chain(route, n_robots, sc.initial_spacing_m, cfg.controller.d_m, sc.leader_start_max_m)


def ticks_between(rate_hz: float, dt: float) -> int:
    """Ticks between publications at rate_hz with tick dt [s] (at least 1): a stream at rate_hz is
    published on the ticks k with k % ticks_between(rate_hz, dt) == 0."""
    return max(1, int(round(1.0 / (rate_hz * dt))))
