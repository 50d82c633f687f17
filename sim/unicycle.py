"""Unicycle kinematics shared by every simulator: x' = v cos(theta), y' = v sin(theta), theta' = omega.

World frame, metres, radians; commands u = [v m/s, omega rad/s] in the body frame.
"""

from __future__ import annotations

import math

import numpy as np

from common.config import ActuatorConfig
from common.geometry import Pose, wrap_angle


def clip_command(u: np.ndarray, actuator: ActuatorConfig) -> np.ndarray:
    """The command the actuators can execute: [v, omega] clipped to the actuator box."""
    return np.array([
        min(max(float(u[0]), -actuator.v_max_mps), actuator.v_max_mps),
        min(max(float(u[1]), -actuator.w_max_rps), actuator.w_max_rps),
    ])


def integrate_unicycle(pose: Pose, u: np.ndarray, dt: float) -> Pose:
    """Exact pose after holding u = [v, omega] for dt seconds (an arc, or a segment when omega = 0)."""
    v, w = float(u[0]), float(u[1])
    th = pose.theta
    if abs(w) < 1e-9:
        return Pose(pose.x + v * dt * math.cos(th), pose.y + v * dt * math.sin(th), th)
    th1 = th + w * dt
    r = v / w
    return Pose(pose.x + r * (math.sin(th1) - math.sin(th)), pose.y - r * (math.cos(th1) - math.cos(th)), wrap_angle(th1))
