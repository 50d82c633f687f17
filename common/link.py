"""Seeded impairment of one message link: drop probability, latency and jitter.

Time is the run's clock (simulation seconds in lockstep or the kinematic chain, wall seconds
in real time), passed in by the caller, so the same link behaves identically in every clock.
Used in-process by sim/kinematic.py and on the bus by the robot processes.

    link.send(msg, now)      -> False if dropped
    link.deliver(now)        -> messages whose delivery time has come, in delivery order
"""

from __future__ import annotations

import heapq
import itertools
from typing import Any

import numpy as np

from common.config import LinkConfig


class LinkImpairment:
    def __init__(self, drop_prob: float = 0.0, latency_s: float = 0.0, jitter_s: float = 0.0, seed: int = 0) -> None:
        if not 0.0 <= drop_prob <= 1.0:
            raise ValueError(f"drop_prob must be in [0, 1], got {drop_prob}")
        if latency_s < 0.0 or jitter_s < 0.0:
            raise ValueError("latency and jitter must be >= 0")
        self.drop_prob = drop_prob
        self.latency_s = latency_s
        self.jitter_s = jitter_s
        self.rng = np.random.default_rng(seed)
        self._queue: list[tuple[float, int, Any]] = []
        self._order = itertools.count()
        self.sent = 0
        self.dropped = 0
        self.delivered = 0

    @classmethod
    def from_config(cls, cfg: LinkConfig, seed: int | None = None) -> "LinkImpairment":
        return cls(cfg.drop_prob, cfg.latency_ms / 1000.0, cfg.jitter_ms / 1000.0, cfg.seed if seed is None else seed)

    @property
    def is_ideal(self) -> bool:
        return self.drop_prob == 0.0 and self.latency_s == 0.0 and self.jitter_s == 0.0

    def send(self, msg: Any, now: float) -> bool:
        """Offer a message at time `now` [s]; returns False when the link drops it."""
        self.sent += 1
        if self.drop_prob > 0.0 and self.rng.random() < self.drop_prob:
            self.dropped += 1
            return False
        delay = self.latency_s
        if self.jitter_s > 0.0:
            delay = max(0.0, delay + self.rng.uniform(-self.jitter_s, self.jitter_s))
        heapq.heappush(self._queue, (now + delay, next(self._order), msg))
        return True

    def deliver(self, now: float) -> list[Any]:
        """Messages due by time `now` [s]."""
        out = []
        while self._queue and self._queue[0][0] <= now + 1e-12:
            out.append(heapq.heappop(self._queue)[2])
        self.delivered += len(out)
        return out

    def next_due(self) -> float | None:
        """Delivery time of the next queued message, if any."""
        return self._queue[0][0] if self._queue else None

    def counters(self) -> dict[str, int]:
        return {"sent": self.sent, "dropped": self.dropped, "delivered": self.delivered, "queued": len(self._queue)}
