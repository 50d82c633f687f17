"""Temporal filter x~(t) = K_f x^(t) + (1 - K_f) x~(t-1)."""

import math

import numpy as np
import pytest

from fovguard.agents.perception.temporal import TemporalFilter


def test_step_response_matches_formula():
    k = 0.55
    f = TemporalFilter(k)
    f.update(0.0)
    out = [f.update(1.0) for _ in range(12)]
    expected = [1.0 - (1.0 - k) ** (t + 1) for t in range(12)]
    assert np.allclose(out, expected, rtol=0, atol=1e-12)


def test_recursion_on_random_input():
    rng = np.random.default_rng(1)
    x = rng.normal(size=50)
    f = TemporalFilter(0.3)
    prev = None
    for xi in x:
        y = f.update(float(xi))
        assert y == pytest.approx(xi if prev is None else 0.3 * xi + 0.7 * prev)
        prev = y


def test_missing_measurement_holds_last_value():
    f = TemporalFilter(0.55)
    assert math.isnan(f.update(None))
    f.update(2.0)
    v = f.update(3.0)
    assert f.update(math.nan) == v and f.update(None) == v and f.held == 2
    assert f.update(3.0) == pytest.approx(0.55 * 3.0 + 0.45 * v) and f.held == 0
    f.reset()
    assert math.isnan(f.value)


@pytest.mark.parametrize("k", [0.0, -0.1, 1.5])
def test_bad_gain_refused(k):
    with pytest.raises(ValueError):
        TemporalFilter(k)
