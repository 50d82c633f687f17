"""What a follower's estimator returns for one camera frame; shared by every estimator."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

TIMED_PARTS = ("mlp", "tracker", "depth", "total")  # the keys of PerceptionEstimate.timings_ms (learned estimator)


@dataclass
class PerceptionEstimate:
    """Pair estimate of one frame, follower body frame.

    phi, L are the temporally filtered values the controller uses; they hold their last value
    while the leader is not in view and are NaN before the first fix.
    """

    phi: float  # filtered bearing [rad], positive = leader to the left
    L: float  # filtered distance, front point -> leader centre [m]
    phi_raw: float = math.nan  # this frame's bearing, NaN when not in view
    L_raw: float = math.nan  # this frame's distance, NaN when lost
    in_view: bool = False  # this frame measured the leader
    confidence: float = 0.0  # probability of the chosen bearing class (1 for the oracle)
    box: tuple[int, int, int, int] | None = None  # outer box (x0, y0, x1, y1) in frame pixels
    # 'ok', 'reinit', 'too_near', 'not_in_view', 'track_lost', 'no_detection', 'no_depth', 'implausible', 'bad_frame'
    status: str = "ok"
    timings_ms: dict = field(default_factory=dict)  # TIMED_PARTS -> [ms]

    @property
    def has_fix(self) -> bool:
        """Both filtered values exist (a first measurement has been made)."""
        return math.isfinite(self.phi) and math.isfinite(self.L)


class Estimator(Protocol):
    def estimate(self, rgb: np.ndarray | None, depth: np.ndarray | None) -> PerceptionEstimate: ...

    def reset(self) -> None: ...

    def close(self) -> None: ...
