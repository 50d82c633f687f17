"""The fault campaign's observer: a process on the simulator's host that records, on the wall clock,
the ground truth of every tick and every robot's commands and diagnostics (`python -m
fovguard.deploy.experiments.faults.observer observe ...`)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path

from fovguard.common.bus import Bus
from fovguard.common.config import BusConfig
from fovguard.common.messages import Clock, CmdVel, Diag, Truth


def observe(connect: str, run: str, robots: int, seconds: float, out: Path) -> None:
    """Record wall-clock arrivals of truth, commands and diagnostics until the simulator's
    'done' (plus 1 s), SIGTERM or `seconds`; write them to out as JSON (atomically)."""
    lock = threading.Lock()
    rec: dict = {"truth": [], "cmd": {str(i): [] for i in range(robots)}, "diag": {str(i): [] for i in range(robots)}}
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())

    def on_truth(m: Truth) -> None:
        with lock:
            if not rec["truth"]:
                out.with_suffix(".started").write_text(f"{time.time()!r}\n")  # the campaign's cue
            rec["truth"].append([time.time(), m.stamp, [list(p) for p in m.poses]])

    def on_cmd(m: CmdVel) -> None:
        with lock:
            rec["cmd"][str(m.robot)].append([time.time(), m.stamp])

    def on_diag(m: Diag) -> None:
        with lock:
            rec["diag"][str(m.robot)].append([time.time(), m.stamp, m.mode])

    with Bus(BusConfig(run=run, connect=(connect,)), "node", "observer", timeout_s=30) as bus:
        bus.subscribe(bus.keys.truth(), Truth, on_truth)
        bus.subscribe(bus.keys.clock(), Clock, lambda m: done.set() if m.state == "done" else None)
        for i in range(robots):
            bus.subscribe(bus.keys.cmd_vel(i), CmdVel, on_cmd)
            bus.subscribe(bus.keys.diag(i), Diag, on_diag)
        end = time.monotonic() + seconds
        while time.monotonic() < end and not done.wait(0.1):
            pass
        time.sleep(1.0 if done.is_set() else 0.0)
        with lock:
            text = json.dumps(rec)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(text)
    tmp.replace(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m deploy.faults")
    sub = p.add_subparsers(dest="cmd", required=True)
    o = sub.add_parser("observe")
    o.add_argument("--connect", required=True)
    o.add_argument("--run", required=True)
    o.add_argument("--robots", type=int, required=True)
    o.add_argument("--seconds", type=float, required=True)
    o.add_argument("--out", required=True)
    a = p.parse_args(argv)
    observe(a.connect, a.run, a.robots, a.seconds, Path(a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
