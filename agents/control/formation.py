"""Pair dynamics and the feedback-linearising formation controller (paper Section III).

r = [L; alpha] evolves as r' = g(phi, L) u_i + f(alpha, L) u_{i-1}, with u = [v; omega] in
body-frame units (m/s, rad/s), L in metres, angles in radians.
"""

from __future__ import annotations

import math

import numpy as np

from fovguard.common.config import ControllerConfig


def g_matrix(phi: float, L: float, d: float) -> np.ndarray:
    """Input matrix of the follower's command u_i in r' (2x2)."""
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[-c, -d * s], [-s / L, d * c / L]])


def g_inverse(phi: float, L: float, d: float) -> np.ndarray:
    """Closed-form inverse of g_matrix; det g = -d / L, so it exists for every L > 0."""
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[-c, -L * s], [-s / d, L * c / d]])


def f_matrix(alpha: float, L: float) -> np.ndarray:
    """Input matrix of the leader's command u_{i-1} in r' (2x2)."""
    return np.array([[math.cos(alpha), 0.0], [-math.sin(alpha) / L, 1.0]])


def pair_rates(L: float, alpha: float, phi: float, u_f: np.ndarray, u_l: np.ndarray, d: float) -> np.ndarray:
    """[L', alpha'] [m/s, rad/s] for follower command u_f and leader command u_l."""
    return g_matrix(phi, L, d) @ u_f + f_matrix(alpha, L) @ u_l


class FormationController:
    """u_i = g^-1 ([K_L (L_d - L); K_a (alpha_d - alpha)] - f u_{i-1}).

    Drives L and alpha exponentially to their set points (rates K_L and K_alpha) when the
    command is applied unchanged; the safety filter may then change it.
    """

    def __init__(self, cfg: ControllerConfig) -> None:
        self.cfg = cfg

    def command(
        self, L: float, alpha: float, phi: float, u_leader: np.ndarray, L_d: float, alpha_d: float
    ) -> np.ndarray:
        """Nominal [v, omega] of the follower [m/s, rad/s]."""
        c = self.cfg
        err = np.array([c.k_L * (L_d - L), c.k_alpha * math.remainder(alpha_d - alpha, 2 * math.pi)])
        return g_inverse(phi, L, c.d_m) @ (err - f_matrix(alpha, L) @ np.asarray(u_leader, float))
