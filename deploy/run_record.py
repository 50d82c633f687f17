"""Assembly of a local run: what the launcher hears on the bus (ground truth per tick, the
followers' Diag records, every process's counters) and what it writes from it: metrics.json,
record.npz, pairs.png and run.rrd (the processes' parts merged)."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np

from fovguard.common.bus import Bus
from fovguard.common.config import FovguardConfig
from fovguard.common.geometry import Pose
from fovguard.common.messages import Diag, Stats, Truth
from fovguard.common.mission import StageSchedule
from fovguard.common.step import StepLog, StepRecord

PAIR_KEYS = ("sent", "dropped", "delivered")


class RunRecord:
    """What the launcher hears on the bus: truth per tick, follower diagnostics, process counters."""

    def __init__(self, bus: Bus, n_robots: int) -> None:
        self.n = n_robots
        self._lock = threading.Lock()
        self.truth: dict[float, Truth] = {}
        self.diag: dict[tuple[int, float], Diag] = {}
        self.stats: dict[str, Stats] = {}
        bus.subscribe(bus.keys.truth(), Truth, self._on_truth)
        for i in range(1, n_robots):
            bus.subscribe(bus.keys.diag(i), Diag, self._on_diag)
        bus.subscribe(bus.keys.all_stats(), Stats, self._on_stats)

    def started(self) -> bool:
        """Whether the simulator's clock has started (its first tick's ground truth was heard)."""
        with self._lock:
            return bool(self.truth)

    def _on_truth(self, m: Truth) -> None:
        if len(m.poses) == self.n:
            with self._lock:
                self.truth[m.stamp] = m

    def _on_diag(self, m: Diag) -> None:
        with self._lock:
            self.diag[(m.robot, m.stamp)] = m

    def _on_stats(self, m: Stats) -> None:
        with self._lock:
            self.stats[m.source] = m

    def steps(self, cfg: FovguardConfig) -> tuple[StepLog, int]:
        """The per-tick log (truth from the sim, the followers' Diag records) and how many
        follower steps had no Diag."""
        with self._lock:
            truth = [self.truth[t] for t in sorted(self.truth)]
            diag = dict(self.diag)
        sched = StageSchedule.from_config(cfg.scenario)
        log, missing = StepLog(cfg.controller.d_m), 0
        for tr in truth:
            t, stage = tr.stamp, sched.index_at(tr.stamp)
            records = [diag.get((i, t)) or StepRecord.missing(stage, sched.setpoint_at(t)) for i in range(1, self.n)]
            missing += sum(r.mode == "no_diag" for r in records)
            log.add(t, [Pose(*p) for p in tr.poses], stage, records)
        return log, missing

    def counters(self) -> dict[str, dict]:
        with self._lock:
            return {k: dict(v.counters) for k, v in self.stats.items()}


def summarise(counters: dict[str, dict], launcher_rejected: int) -> dict:
    """links {sent, dropped, delivered, rejected_payloads}, e2e_ms, realtime_factor, skipped_frames."""
    robots = {k: v for k, v in counters.items() if k.startswith("robot/")}
    links = {k: int(sum(c.get(f"link_{k}", 0) for c in robots.values())) for k in PAIR_KEYS}
    links["rejected_payloads"] = int(sum(c.get("rejected_payloads", 0) for c in counters.values()) + launcher_rejected)
    sim = counters.get("sim", {})

    def ms(key: str) -> float | None:
        v = sim.get(key)
        return float(v) if v is not None and v >= 0 else None

    return {
        "links": links,
        "e2e_ms": {"p50": ms("e2e_p50_ms"), "p99": ms("e2e_p99_ms")},
        "realtime_factor": sim.get("realtime_factor"),
        "skipped_frames": int(sum(c.get("skipped", 0) for c in robots.values())),
        "lockstep_timeouts": int(sim.get("lockstep_timeouts", 0)),
        "handler_errors": int(sum(c.get("handler_errors", 0) for c in counters.values())),
    }


def run_gaps(counters: dict[str, dict], missing_diag: int) -> dict:
    """Whether the simulator ran every planned tick and every tick it asked for was answered, or
    each gap has a counted cause (a robot skipped a frame for a newer one).

    From the simulator's own final counters only: without them (the simulator died, or its
    counters never arrived) nothing is accounted for."""
    sim = counters.get("sim", {})
    robots = [c for k, c in counters.items() if k.startswith("robot/")]
    skipped = int(sum(c.get("skipped", 0) for c in robots))
    out = {"ticks": sim.get("ticks"), "planned_ticks": sim.get("planned_ticks"), "asked": sim.get("asked"),
           "answered": sim.get("answered"), "skipped": skipped, "missing_diag_steps": missing_diag}
    if None in (out["ticks"], out["planned_ticks"], out["asked"], out["answered"]):
        return {**out, "unanswered": None, "accounted": False}
    unanswered = int(out["asked"] - out["answered"])
    out["unanswered"] = unanswered
    out["accounted"] = out["ticks"] == out["planned_ticks"] and unanswered <= skipped and missing_diag <= skipped
    return out


def write_run(out: Path, a: dict[str, np.ndarray], metrics: dict, cfg: FovguardConfig, controller: str,
              title: str) -> None:
    """metrics.json, record.npz and pairs.png in out; the processes' Rerun parts (out/parts) merged into run.rrd."""
    from fovguard.common.recording import merge_parts
    from fovguard.sim.plots import plot_pairs  # matplotlib: only when writing a run

    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    np.savez_compressed(out / "record.npz", **a)
    plot_pairs({controller: a}, cfg, out / "pairs.png", title=title)
    parts = sorted((out / "parts").glob("*.rrd")) if (out / "parts").exists() else []
    if parts:
        merge_parts(parts, out / "run.rrd")
        for p in parts:
            p.unlink()
        (out / "parts").rmdir()
