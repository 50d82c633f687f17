"""Linear temporal filter of the estimates (paper Section V): x~(t) = K_f x^(t) + (1 - K_f) x~(t-1).

The first measurement initialises the state (x~ = x^). A missing measurement (None or NaN:
leader not in view, track lost) leaves the state unchanged, so the filter holds its last value
(paper.md decision); before the first measurement the value is NaN.
"""

from __future__ import annotations

import math


class TemporalFilter:
    """First-order low-pass filter with gain k_f in (0, 1]."""

    def __init__(self, k_f: float = 0.55) -> None:
        if not 0.0 < k_f <= 1.0:
            raise ValueError(f"k_f must be in (0, 1], got {k_f}")
        self.k_f = float(k_f)
        self.value = math.nan
        self.held = 0  # consecutive updates without a measurement

    def update(self, measurement: float | None) -> float:
        """Filter one measurement (None/NaN = no measurement); returns the filtered value."""
        if measurement is None or not math.isfinite(measurement):
            self.held += 1
            return self.value
        self.held = 0
        m = float(measurement)
        self.value = m if math.isnan(self.value) else self.k_f * m + (1.0 - self.k_f) * self.value
        return self.value

    def reset(self) -> None:
        self.value = math.nan
        self.held = 0
