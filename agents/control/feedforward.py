"""Low-pass of the leader's command before the formation controller feeds it forward.

The controller cancels the leader's motion with f(alpha, L) u_{i-1}; in the omega row of
g^-1 that term is multiplied by L cos(phi) / d (15 at L = 1.5 m, d = 0.1 m), so the
high-frequency part of a leader's omega (a follower leader's own estimate noise and bearing
class steps) reaches its follower's command amplified and grows down a chain. A first-order
low-pass with time constant tau_s keeps the slow part (the route's turns) and drops the jitter.
Only the nominal command uses the filtered value; the safety filter and the heading
propagation use the leader's state as received.
"""

from __future__ import annotations

import math

import numpy as np


class LeaderInputFilter:
    """x' = (u - x) / tau, exact for u held over each step; tau_s = 0 passes u through."""

    def __init__(self, tau_s: float) -> None:
        if not (tau_s >= 0.0 and math.isfinite(tau_s)):
            raise ValueError(f"tau_s must be finite and >= 0, got {tau_s}")
        self.tau_s = float(tau_s)
        self._x: np.ndarray | None = None
        self._t: float | None = None

    def update(self, t: float, u: np.ndarray) -> np.ndarray:
        """Filtered [v m/s, omega rad/s] at run time t [s] for the leader command u."""
        u = np.asarray(u, float)
        if self._t is None or self.tau_s == 0.0:
            self._x, self._t = u.copy(), t
        elif t > self._t:
            self._x = self._x + (1.0 - math.exp(-(t - self._t) / self.tau_s)) * (u - self._x)
            self._t = t
        return self._x.copy()

    def reset(self) -> None:
        self._x = None
        self._t = None
