"""Unicycle kinematics shared by every simulator: x' = v cos(theta), y' = v sin(theta), theta' = omega.

World frame, metres, radians; commands u = [v m/s, omega rad/s] in the body frame.
"""

from __future__ import annotations

import math

import numpy as np

from fovguard.common.config import ActuatorConfig
from fovguard.common.geometry import Pose, wrap_angle


def clip_command(u: np.ndarray, actuator: ActuatorConfig) -> np.ndarray:
    """The command the actuators can execute: [v, omega] clipped to the actuator box."""
    return np.array([
        min(max(float(u[0]), -actuator.v_max_mps), actuator.v_max_mps),
        min(max(float(u[1]), -actuator.w_max_rps), actuator.w_max_rps),
    ])


def integrate_unicycle(pose: Pose, u: np.ndarray, dt: float) -> Pose:
    """Exact pose after holding u = [v, omega] for dt seconds: an arc (a segment when omega = 0).

    The chord of the arc is v dt sinc(omega dt / 2) along the mid-arc heading, a form that
    stays accurate however small omega is (no v / omega radius)."""
    v, w = float(u[0]), float(u[1])
    half = 0.5 * w * dt
    chord = v * dt * (math.sin(half) / half if abs(half) > 1e-6 else 1.0 - half * half / 6.0)
    mid = pose.theta + half
    return Pose(pose.x + chord * math.cos(mid), pose.y + chord * math.sin(mid), wrap_angle(pose.theta + w * dt))
