"""Which incoming messages a robot admits and when it may step: plausible stamps, its leader's newest
incarnation, and in lockstep the inputs a step must wait for.

Transport-free (agents/node.py feeds them): every rejection is counted by reason, never raised.
Stamps are the run clock (simulation time [s]); wall times are time.monotonic() [s].
"""

from __future__ import annotations

import math
from collections import Counter


class SimClock:
    """The robot's view of the simulator's clock, and how far ahead of it a stamp may lie.

    The reference is a stamp of the simulator's own Clock messages (of the incarnation heard
    first). Simulation time cannot run faster than `max_rate` times the wall clock (1.5 on the
    real-time clock; lockstep runs as fast as the CPU allows, bounded by 100), so a stamp is
    plausible when stamp <= reference + lead_s + max_rate * (wall time since the reference). A
    frame of tick k arrives before that tick's clock, hence lead_s (default 1 s). A newer clock
    replaces the reference only when it gives the tighter bound: clocks delayed by a stall
    arrive in a burst, and each would otherwise pull the bound below the present.
    """

    def __init__(self, lead_s: float, max_rate: float, now: float) -> None:
        self.lead_s, self.max_rate = lead_s, max_rate
        self.inc: int | None = None  # the simulator's incarnation
        self.stamp = 0.0  # newest accepted clock stamp [s]
        self.heard_at: float | None = None  # wall time it was accepted (None: never)
        self._since = now  # wall time the reference was last set (start-up: stamp 0)

    def plausible(self, stamp: float, now: float) -> bool:
        """Whether a stamp [s] is not implausibly ahead of the simulator's clock."""
        return stamp <= self.stamp + self.lead_s + self.max_rate * (now - self._since)

    def offer(self, inc: int, stamp: float, now: float) -> str | None:
        """Take a Clock's incarnation and stamp; None when accepted, else the rejection reason."""
        if self.inc is None:
            self.inc = inc  # the first simulator heard is this run's (mTLS and the ACL say who may speak)
        elif inc != self.inc:
            return "foreign_clock"
        elif not self.plausible(stamp, now):
            return "future_clock"
        if stamp - self.stamp > self.max_rate * (now - self._since):  # a tighter bound than the old one
            self.stamp, self._since = stamp, now
        self.heard_at = now
        return None


class LeaderGate:
    """A follower's admission of its leader's states: the newest incarnation, then newer seq.

    A state of a larger incarnation (a restarted leader) is taken at once and the old
    incarnation's leftovers are dropped; a smaller one is taken only when the current one has
    been silent for longer than `silence_s` of the run clock (a host whose clock was set back).
    Within one incarnation only a larger seq than the last accepted one passes (neither a replay
    nor a state the link reordered behind a newer one).
    """

    def __init__(self, silence_s: float) -> None:
        self.silence_s = silence_s
        self.inc: int | None = None
        self.seq = -1
        self.accepted_at = -float("inf")  # run-clock time of the last accepted state [s]
        self.rejected: Counter[str] = Counter()

    def offer(self, inc: int, seq: int, t: float) -> bool:
        """Whether the state (inc, seq) delivered at run-clock time t [s] is used; counts the reason if not."""
        if self.inc is None or inc > self.inc or (inc != self.inc and t - self.accepted_at > self.silence_s):
            self.inc, self.seq = inc, seq
        elif inc != self.inc:
            self.rejected["old_incarnation"] += 1
            return False
        elif seq <= self.seq:
            self.rejected["not_newer_state"] += 1
            return False
        else:
            self.seq = seq
        self.accepted_at = t
        return True


class LockstepInputs:
    """Lockstep: whether a follower may step on the frame of tick k yet.

    A step on tick k's frame reads the robot's odometry of the last odometry tick <= k and its leader's
    state of the last odometry tick < k (the leader answers tick k - 1's odometry with it). Both were sent
    before the simulator published tick k, on other keys at other priorities than the frame, so they may
    arrive after it: the step waits for them, so that what it sees never depends on thread timing. A wait
    that gave up (`gave_up`) marks the leader late: its state is not waited for again until one arrives
    (a dead leader costs one wait, not one per frame).
    """

    def __init__(self, dt_s: float, odom_every: int) -> None:
        self.dt, self.every = dt_s, odom_every
        self.odom_stamp = -math.inf  # newest odometry [s]
        self.state_stamp = -math.inf  # newest leader state admitted [s]
        self.leader_late = False

    def odom(self, stamp: float) -> None:
        self.odom_stamp = max(self.odom_stamp, stamp)

    def state(self, stamp: float) -> None:
        self.state_stamp = max(self.state_stamp, stamp)
        self.leader_late = False

    def gave_up(self) -> None:
        self.leader_late = True

    def ready(self, t: float) -> bool:
        """Whether the inputs of a step on the frame stamped t [s] have arrived."""
        dt, every = self.dt, self.every
        k = round(t / dt)
        if self.odom_stamp < (k // every) * every * dt - 0.5 * dt:
            return False
        return k < 1 or self.leader_late or self.state_stamp >= ((k - 1) // every) * every * dt - 0.5 * dt
