"""Seeded link impairment: drop statistics, latency and jitter in the caller's clock, counters."""

import math

import numpy as np
import pytest

from fovguard.common.config import LinkConfig
from fovguard.common.link import LinkImpairment


def _run(link, n=4000, dt=1.0 / 30.0):
    """Send one message per tick and deliver every tick; returns (send time, delivery time) pairs."""
    got = []
    for k in range(n):
        t = k * dt
        link.send((k, t), t)
        got += [(m[1], t) for m in link.deliver(t)]
    return got


def test_drop_rate_matches_probability_within_binomial_bounds():
    link = LinkImpairment(drop_prob=0.2, seed=3)
    _run(link, n=5000)
    c = link.counters()
    assert c["sent"] == 5000
    sd = math.sqrt(5000 * 0.2 * 0.8)
    assert abs(c["dropped"] - 1000) < 4 * sd
    assert c["delivered"] + c["dropped"] + c["pending"] == c["sent"]


def test_same_seed_same_drops_different_seed_different_drops_and_latency_does_not_change_the_pattern():
    def pattern(seed, latency):
        link = LinkImpairment(drop_prob=0.3, latency_s=latency, seed=seed)
        return [link.send(k, 0.1 * k) for k in range(300)]

    assert pattern(1, 0.0) == pattern(1, 0.0)
    assert pattern(1, 0.0) == pattern(1, 0.25)
    assert pattern(1, 0.0) != pattern(2, 0.0)


def test_latency_is_measured_in_the_callers_clock():
    link = LinkImpairment(latency_s=0.05)
    link.send("a", 10.0)
    assert link.deliver(10.049) == []
    assert link.next_due() == pytest.approx(10.05)
    assert link.deliver(10.05) == ["a"]
    got = _run(LinkImpairment(latency_s=0.05), n=300, dt=0.01)
    delays = np.array([r - s for s, r in got])
    assert len(got) >= 290 and np.allclose(delays, 0.05, atol=1e-6)


def test_jitter_stays_within_bounds_reorders_and_never_goes_negative():
    link = LinkImpairment(latency_s=0.02, jitter_s=0.03, seed=5)
    for k in range(2000):
        link.send(k, k * 0.001)
    order = link.deliver(100.0)
    assert len(order) == 2000
    assert order != sorted(order)  # jitter larger than the send interval reorders
    link2 = LinkImpairment(latency_s=0.02, jitter_s=0.03, seed=5)
    for k in range(2000):
        link2.send(k, 0.0)
    at_zero = link2.deliver(0.0)  # latency - jitter < 0 is clipped at 0: due at once
    assert 0 < len(at_zero) < 2000
    assert len(link2.deliver(0.049)) > 0 and link2.next_due() is not None
    link2.deliver(0.05 + 1e-6)
    assert link2.next_due() is None and link2.counters()["delivered"] == 2000  # all due by latency + jitter


def test_from_config_converts_milliseconds_and_counts():
    link = LinkImpairment.from_config(LinkConfig(drop_prob=1.0, latency_ms=50.0, jitter_ms=10.0, seed=4), seed=9)
    assert link.latency_s == pytest.approx(0.05) and link.jitter_s == pytest.approx(0.01)
    assert link.impaired
    assert not link.send("x", 0.0)
    assert link.counters() == {"sent": 1, "dropped": 1, "delivered": 0, "pending": 0}
    with pytest.raises(ValueError):
        LinkImpairment(drop_prob=1.5)
