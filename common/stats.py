"""Summaries of measured samples (latencies, compute times) as the runs and benchmarks report them."""

from __future__ import annotations

import numpy as np


def percentiles(xs, digits: int | None = None) -> dict:
    """{'p50', 'p99', 'n'} of the finite values of a sample (p50, p99 None when there are none), rounded to
    `digits` decimals when given."""
    a = np.asarray(xs, float)
    a = a[np.isfinite(a)]
    if not a.size:
        return {"p50": None, "p99": None, "n": 0}
    p50, p99 = (float(np.percentile(a, q)) for q in (50, 99))
    if digits is not None:
        p50, p99 = round(p50, digits), round(p99, digits)
    return {"p50": p50, "p99": p99, "n": int(a.size)}
