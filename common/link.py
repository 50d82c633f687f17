"""Seeded impairment of one message link: drop probability, latency and jitter in the run's clock.

A message handed to `send(msg, t)` at time t [s] (simulation time in lockstep, the simulation
clock paced to the wall clock in real time: whatever clock the caller runs on) is dropped with
probability drop_prob, otherwise it becomes deliverable at t + latency + jitter, the jitter
drawn uniformly in [-jitter, +jitter] and the total delay clipped at 0 (so jitter can reorder
messages; receivers keep the highest sequence number). `deliver(t)` hands out every message
due by t in the order it became due. Each message draws exactly two numbers from the link's
generator, so the drop pattern of a seed does not depend on the latency settings.
"""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from fovguard.common.config import LinkConfig

T = TypeVar("T")


@dataclass
class LinkCounters:
    """Messages offered to the link, dropped by it, delivered by it (pending = in flight)."""

    sent: int = 0
    dropped: int = 0
    delivered: int = 0

    @property
    def pending(self) -> int:
        return self.sent - self.dropped - self.delivered


class LinkImpairment(Generic[T]):
    """Drop / delay messages of one link; all times in seconds of the caller's clock."""

    def __init__(self, drop_prob: float = 0.0, latency_s: float = 0.0, jitter_s: float = 0.0, seed: int = 0) -> None:
        if not 0.0 <= drop_prob <= 1.0:
            raise ValueError(f"drop_prob must be in [0, 1], got {drop_prob}")
        if latency_s < 0.0 or jitter_s < 0.0:
            raise ValueError(f"latency and jitter must be >= 0, got {latency_s}, {jitter_s}")
        self.drop_prob = drop_prob
        self.latency_s = latency_s
        self.jitter_s = jitter_s
        self.rng = np.random.default_rng(seed)
        self.count = LinkCounters()
        self._queue: list[tuple[float, int, T]] = []
        self._order = itertools.count()  # ties: first sent, first delivered

    @classmethod
    def from_config(cls, cfg: LinkConfig, seed: int | None = None) -> "LinkImpairment":
        """A link with cfg's impairment; seed overrides cfg.seed (e.g. cfg.seed + follower index)."""
        return cls(cfg.drop_prob, cfg.latency_ms / 1e3, cfg.jitter_ms / 1e3, cfg.seed if seed is None else seed)

    @property
    def impaired(self) -> bool:
        return self.drop_prob > 0.0 or self.latency_s > 0.0 or self.jitter_s > 0.0

    def send(self, msg: T, t: float) -> bool:
        """Offer msg at time t [s]; False when the link dropped it."""
        u_drop, u_jit = self.rng.random(2)
        self.count.sent += 1
        if u_drop < self.drop_prob:
            self.count.dropped += 1
            return False
        delay = max(0.0, self.latency_s + self.jitter_s * (2.0 * u_jit - 1.0))
        heapq.heappush(self._queue, (t + delay, next(self._order), msg))
        return True

    def deliver(self, t: float) -> list[T]:
        """Messages due by time t [s], in the order they became due."""
        out = []
        while self._queue and self._queue[0][0] <= t + 1e-9:  # tolerate float sums of dt
            out.append(heapq.heappop(self._queue)[2])
        self.count.delivered += len(out)
        return out

    def next_due(self) -> float | None:
        """Time [s] the next in-flight message becomes due, None when nothing is in flight."""
        return self._queue[0][0] if self._queue else None

    def counters(self) -> dict[str, int]:
        """{'sent', 'dropped', 'delivered', 'pending'}."""
        c = self.count
        return {"sent": c.sent, "dropped": c.dropped, "delivered": c.delivered, "pending": c.pending}
