"""Planar geometry of a leader-follower pair (paper Section II, paper.md "Model").

Poses are (x, y, theta) in the world frame: metres and radians, theta counter-clockwise from
the world x axis (REP 103). The follower's front point is p_i + d (cos theta_i, sin theta_i).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle [rad] to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Pose(NamedTuple):
    """World-frame pose: x [m], y [m], theta [rad]."""

    x: float
    y: float
    theta: float


class PairState(NamedTuple):
    """State of pair i (leader i-1, follower i).

    L: distance from the follower's front point to the leader's centre [m].
    alpha: leader heading relative to the distance vector, theta_{i-1} - beta [rad].
    phi: bearing of the leader from the follower's heading, beta - theta_i [rad], positive left.
    """

    L: float
    alpha: float
    phi: float


def front_point(pose: Pose, d: float) -> tuple[float, float]:
    """World position [m] of the point d metres ahead of the robot's centre."""
    return pose.x + d * math.cos(pose.theta), pose.y + d * math.sin(pose.theta)


def pair_state(leader: Pose, follower: Pose, d: float) -> PairState:
    """(L, alpha, phi) of a pair from world-frame poses; d is the follower's front offset [m]."""
    fx, fy = front_point(follower, d)
    dx, dy = leader.x - fx, leader.y - fy
    beta = math.atan2(dy, dx)
    return PairState(
        L=math.hypot(dx, dy),
        alpha=wrap_angle(leader.theta - beta),
        phi=wrap_angle(beta - follower.theta),
    )


def alpha_from_bearing(theta_leader: float, theta_follower: float, phi: float) -> float:
    """alpha = theta_{i-1} - theta_i - phi [rad], wrapped: what a follower computes from its
    camera bearing phi, its IMU heading and the heading its leader sent."""
    return wrap_angle(theta_leader - theta_follower - phi)


def follower_pose_for(leader: Pose, state: PairState, d: float) -> Pose:
    """Inverse of pair_state: the follower pose that puts `leader` at (L, alpha, phi)."""
    beta = leader.theta - state.alpha
    theta_f = wrap_angle(beta - state.phi)
    fx = leader.x - state.L * math.cos(beta)
    fy = leader.y - state.L * math.sin(beta)
    return Pose(fx - d * math.cos(theta_f), fy - d * math.sin(theta_f), theta_f)


def leader_pose_for(follower: Pose, state: PairState, d: float) -> Pose:
    """Inverse of pair_state the other way: the leader pose that `follower` sees at (L, alpha, phi)."""
    fx, fy = front_point(follower, d)
    beta = follower.theta + state.phi
    return Pose(fx + state.L * math.cos(beta), fy + state.L * math.sin(beta), wrap_angle(beta + state.alpha))


def fov_barriers(L: float | np.ndarray, phi: float | np.ndarray, L_min: float, L_max: float,
                 psi: float | np.ndarray) -> tuple:
    """h1..h4 of the field-of-view set L_min <= L <= L_max [m], |phi| <= psi [rad]: all >= 0
    inside it (floats or numpy arrays alike)."""
    return (L - L_min, L_max - L, phi + psi, psi - phi)
