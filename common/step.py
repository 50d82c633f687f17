"""A follower's per-step record and the per-tick log of a run, in the layout of record.npz.

A StepRecord is what a follower's core decided at one step: the Diag message carries it over
the bus, the kinematic chain keeps it in-process, and StepLog stacks the records of every
tick into arrays (T leading, P = N - 1 pair columns):

    t (T,), poses (T, N, 3) world x, y, theta, truth (T, P, 3) true L, alpha, phi, stage (T,),
    setpoint (T, P, 2) L_d, alpha_d, est (T, P, 3) estimated L, alpha, phi (NaN when none),
    in_view (T, P), u_nominal (T, P, 2), h (T, P, 4) barrier values the filter saw,
    active (T, P, 4), modified (T, P), slack (T, P), solve_us (T, P), mode (T, P) str,
    filter (T, P) str, plus any per-tick extras a run adds (the kinematic chain: u (T, N, 2) applied commands).

Stages are counted from 0 here (the index into scenario.stages).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Annotated, Literal, get_args

import numpy as np

from fovguard.common.checks import count, flag, nan_ok, num, one_of, vec
from fovguard.common.geometry import Pose, pair_state

NAN3 = (math.nan,) * 3
NAN4 = (math.nan,) * 4

Mode = Literal[
    "tracking",     # the leader measured this frame: formation controller and filter
    "holding",      # the leader not measured this frame: the held estimate, for controller.hold_lost_s
    "lost_stop",    # not measured for longer: ramping to a stop
    "stale_stop",   # the leader's state older than link.stale_after_s: ramping to a stop
    "no_leader",    # no state from the leader yet: ramping to a stop
    "no_fix",       # no estimate yet: ramping to a stop
    "filter_stop",  # the safety filter could not certify a command (invalid input, or no solution): zero
    "no_odometry",  # no own odometry yet: zero
    "no_diag",      # the follower reported nothing for this step (a run's record only)
]
MODES: tuple[str, ...] = get_args(Mode)
FOLLOWING: frozenset[str] = frozenset({"tracking", "holding"})  # the formation controller drives the robot
LEADER_STATE_MISSING: frozenset[str] = frozenset({"stale_stop", "no_leader"})  # stopped for want of the leader's state

FilterStatus = Literal[
    "passthrough",    # no filter (the baseline controller)
    "solved",         # the CBF-QP's answer (OSQP's active set, solved exactly)
    "exact",          # OSQP did not settle: the exact active-set solver's answer
    "relaxed",        # no command keeps every barrier: the least relaxation
    "fallback_stop",  # no answer at all: zero command
    "invalid_input",  # a non-finite or impossible measurement: zero command
    "none",           # the filter did not run this step (the robot was stopping, or reported nothing)
]
FILTER_STATUSES: tuple[str, ...] = get_args(FilterStatus)
FILTER_STOPS: frozenset[str] = frozenset({"fallback_stop", "invalid_input"})  # the filter's answers that stop the robot


@dataclass(frozen=True, kw_only=True)
class StepRecord:
    """One follower step: mode, stage index (from 0), set point (L_d [m], alpha_d [rad]), estimate
    (L [m], alpha, phi [rad]), whether it measured its leader, the nominal command [v, omega],
    the filter's barrier values h1..h4 [m, m, rad, rad], active barriers, whether it changed the
    command, its status, slack and solve time [us]."""

    mode: Annotated[str, one_of(*MODES)]
    stage: Annotated[int, count]
    setpoint: Annotated[tuple, vec(2, num)]
    est: Annotated[tuple, vec(3, nan_ok)]
    in_view: Annotated[bool, flag]
    u_nominal: Annotated[tuple, vec(2, nan_ok)]
    h: Annotated[tuple, vec(4, nan_ok)]
    active: Annotated[tuple, vec(4, flag)]
    modified: Annotated[bool, flag]
    filter: Annotated[str, one_of(*FILTER_STATUSES)]
    slack: Annotated[float, nan_ok]
    solve_us: Annotated[float, nan_ok]

    @classmethod
    def missing(cls, stage: int, setpoint: tuple) -> "StepRecord":
        """The record of a step whose follower reported nothing."""
        return cls(mode="no_diag", stage=stage, setpoint=setpoint, est=NAN3, in_view=False, u_nominal=(0.0, 0.0),
                   h=NAN4, active=(False,) * 4, modified=False, filter="none", slack=0.0, solve_us=0.0)


STEP_FIELDS = tuple(f.name for f in fields(StepRecord))
_TEXT_KEYS = ("mode", "filter")  # stored as str in record.npz
_PAIR_KEYS = tuple(k for k in STEP_FIELDS if k != "stage")  # the tick's stage is one column


class StepLog:
    """The per-tick rows of a run; `arrays()` gives record.npz's layout."""

    def __init__(self, d: float) -> None:
        self.d = d  # front-point offset [m] of the pair states
        self.rows: dict[str, list] = {k: [] for k in ("t", "poses", "truth", "stage", *_PAIR_KEYS)}

    def add(self, t: float, poses: list[Pose], stage: int, records: list[StepRecord], **extra) -> None:
        """One tick: the true poses of all robots, the stage running and each follower's record."""
        self.rows["t"].append(t)
        self.rows["poses"].append([tuple(p) for p in poses])
        self.rows["truth"].append([tuple(pair_state(poses[i - 1], poses[i], self.d)) for i in range(1, len(poses))])
        self.rows["stage"].append(stage)
        for k in _PAIR_KEYS:
            self.rows[k].append([getattr(r, k) for r in records])
        for k, v in extra.items():
            self.rows.setdefault(k, []).append(v)

    def arrays(self) -> dict[str, np.ndarray]:
        """Everything as numpy arrays keyed by name: mode and filter as str, the rest as float."""
        return {k: np.asarray(v, dtype=str if k in _TEXT_KEYS else float) for k, v in self.rows.items()}
