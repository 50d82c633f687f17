"""A follower's per-step record and the per-tick log of a run, in the layout of record.npz.

A StepRecord is what a follower's core decided at one step: the Diag message carries it over
the bus, the kinematic chain keeps it in-process, and StepLog stacks the records of every
tick into arrays (T leading, P = N - 1 pair columns):

    t (T,), poses (T, N, 3) world x, y, theta, truth (T, P, 3) true L, alpha, phi, stage (T,),
    setpoint (T, P, 2) L_d, alpha_d, est (T, P, 3) estimated L, alpha, phi (NaN when none),
    in_view (T, P), u_nominal (T, P, 2), h (T, P, 4) barrier values the filter saw,
    active (T, P, 4), modified (T, P), slack (T, P), solve_us (T, P), mode (T, P) str,
    plus any per-tick extras a run adds (the kinematic chain: u (T, N, 2) applied commands).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from common.geometry import Pose, pair_state

NAN3 = (math.nan,) * 3
NAN4 = (math.nan,) * 4


@dataclass(frozen=True)
class StepRecord:
    """One follower step: mode, stage index, set point (L_d [m], alpha_d [rad]), estimate
    (L [m], alpha, phi [rad]), whether it measured its leader, the nominal command [v, omega],
    the filter's barrier values h1..h4, active barriers, whether it changed the command, its
    slack and solve time [us]."""

    mode: str
    stage: int
    setpoint: tuple
    est: tuple
    in_view: bool
    u_nominal: tuple
    h: tuple
    active: tuple
    modified: bool
    slack: float
    solve_us: float

    @classmethod
    def missing(cls, stage: int, setpoint: tuple) -> "StepRecord":
        """The record of a step whose follower reported nothing."""
        return cls(mode="no_diag", stage=stage, setpoint=setpoint, est=NAN3, in_view=False, u_nominal=(0.0, 0.0),
                   h=NAN4, active=(False,) * 4, modified=False, slack=0.0, solve_us=0.0)


STEP_FIELDS = tuple(f.name for f in fields(StepRecord))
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
        """Everything as numpy arrays keyed by name: mode as str, the rest as float."""
        return {k: np.asarray(v, dtype=str if k == "mode" else float) for k, v in self.rows.items()}
