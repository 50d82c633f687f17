"""What one fault run measured, read from the observer's record: the longest gaps of what the fault did
not touch, the time the faulted robot and its follower took to resume, and the FOV violation steps of
every pair before, during and after the fault."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from fovguard.common.config import load_config
from fovguard.common.geometry import Pose, pair_state
from fovguard.sim.metrics import violations


@dataclass(frozen=True)
class Fault:
    """kind: 'none', 'cut' (target's link down for length_s), 'restart' (target killed, started
    again length_s later) or 'kill_sim'; at_s: seconds after the first tick."""

    kind: str
    target: str = "r2"
    at_s: float = 5.0
    length_s: float = 0.0

    @property
    def name(self) -> str:
        return self.kind if self.kind in ("none", "kill_sim") else f"{self.kind} {self.target} {self.length_s:g} s"


def _gap_ticks(walls: list[float], lo: float, hi: float, dt: float) -> float:
    """Longest wall-clock gap between consecutive arrivals in [lo, hi], in ticks of dt."""
    w = np.asarray([x for x in walls if lo <= x <= hi])
    return float(np.max(np.diff(w)) / dt) if len(w) > 1 else math.inf


def analyse(rec: dict, fault: Fault, fault_wall: tuple[float, float], robots: int, cfg_path: Path | None) -> dict:
    """The campaign's measures of one run from the observer's record (see the module docstring)."""
    cfg = load_config(cfg_path)
    dt = cfg.sim.dt_s
    truth = sorted(rec["truth"], key=lambda r: r[1])
    walls = [r[0] for r in truth]
    stamps = np.asarray([r[1] for r in truth])
    f0, f1 = fault_wall
    start, end = (walls[0], walls[-1]) if walls else (f0, f1)
    target = int(fault.target[1:]) if fault.kind in ("cut", "restart") else None
    others = [i for i in range(robots) if i != target]
    out: dict = {"fault": fault.name, **asdict(fault), "ticks": len(truth)}
    # From the fault's start ('none': the same moment) to the end; the run 'none' shows the machine's noise.
    out["sim_gap_ticks"] = _gap_ticks(walls, f0, end, dt)
    out["others_gap_ticks"] = max((_gap_ticks([c[0] for c in rec["cmd"].get(str(i), [])], f0, end - 0.5, dt)
                                   for i in others), default=math.nan)
    if target is not None:
        # Resumed: the first answer to a frame published after the fault ended.
        t_end = float(np.interp(f1, walls, stamps)) if walls else math.inf
        fresh = [c[0] for c in rec["cmd"][str(target)] if c[1] >= t_end and c[0] >= f1]
        out["resume_s"] = (min(fresh) - f1) if fresh else None
        if fault.kind == "restart" and target + 1 < robots:
            # The follower of a restarted robot: tracking again after the restarted robot's first answer.
            first = min(fresh) if fresh else math.inf
            back = [d[0] for d in rec["diag"][str(target + 1)] if d[0] >= first and d[2] in ("tracking", "holding")]
            out["follower_resume_s"] = (min(back) - first) if back else None
    if truth:
        poses = [[Pose(*p) for p in r[2]] for r in truth]
        tr = np.asarray([[tuple(pair_state(ps[i - 1], ps[i], cfg.controller.d_m)) for i in range(1, robots)]
                         for ps in poses])
        viol = violations(tr, cfg)
        w = np.asarray(walls)
        during, after = (w >= f0) & (w <= f1), w > f1
        out["pairs"] = [{"follower": j + 1, "cut": target is not None and j + 1 in (target, target + 1),
                         "violations_during": int(viol[during, j].sum()), "violations_after": int(viol[after, j].sum()),
                         "violations_before": int(viol[w < f0, j].sum())} for j in range(robots - 1)]
        out["uncut_violations"] = int(sum(p["violations_before"] + p["violations_during"] + p["violations_after"]
                                          for p in out["pairs"] if not p["cut"]))
    return out
