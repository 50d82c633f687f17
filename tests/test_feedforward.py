"""The leader-command low-pass of the feedforward: first-order step response, pass-through, reset."""

import math

import numpy as np
import pytest

from fovguard.agents.control.feedforward import LeaderInputFilter


def test_step_response_is_first_order_with_the_time_constant():
    f = LeaderInputFilter(0.6)
    f.update(0.0, np.zeros(2))
    dt, u = 1.0 / 30.0, np.array([0.4, 0.5])
    for k in range(1, 91):
        x = f.update(k * dt, u)
        np.testing.assert_allclose(x, u * (1.0 - math.exp(-k * dt / 0.6)), rtol=1e-9, atol=1e-12)


def test_zero_time_constant_passes_through_and_first_value_initialises():
    f = LeaderInputFilter(0.0)
    for t, u in ((0.0, [0.1, -0.2]), (0.03, [0.5, 0.7])):
        np.testing.assert_array_equal(f.update(t, np.array(u)), u)
    g = LeaderInputFilter(1.0)
    np.testing.assert_array_equal(g.update(5.0, np.array([0.3, 0.2])), [0.3, 0.2])


def test_repeated_or_older_time_does_not_move_it_and_reset_restarts():
    f = LeaderInputFilter(0.5)
    f.update(1.0, np.zeros(2))
    x = f.update(1.0, np.ones(2))
    np.testing.assert_array_equal(x, [0.0, 0.0])
    np.testing.assert_array_equal(f.update(0.5, np.ones(2)), [0.0, 0.0])
    f.reset()
    np.testing.assert_array_equal(f.update(2.0, np.array([0.2, 0.1])), [0.2, 0.1])


@pytest.mark.parametrize("tau", [-0.1, math.nan, math.inf])
def test_bad_time_constant_is_refused(tau):
    with pytest.raises(ValueError):
        LeaderInputFilter(tau)
