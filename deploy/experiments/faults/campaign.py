"""Fault campaign: a chain across network namespaces ("hosts"), one fault at a time, measured from outside.

Each process runs in a network namespace of its own, joined by veth pairs to a bridge in one
more namespace (addresses 10.213.<net>.<k> exist only there). The clock is real time and the
estimator the oracle, so what is measured is the runtime, not perception. An observer process
on the simulator's host records, on the wall clock, the ground truth of every tick and every
robot's commands and diagnostics; the campaign applies one fault (cut a robot's link, kill and
restart a robot, kill the simulator) and reads from that record: the longest gap between two
ticks and between two answers of every robot the fault did not touch from the fault's start on, the time the touched
robot took to answer fresh frames again after the fault ended, and the FOV violation steps of
every pair during and after the fault. Needs root and iproute2 (`Hosts.available`).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from fovguard.deploy.experiments.faults.analysis import Fault, analyse
from fovguard.deploy.experiments.faults.table import faults_table, plot_faults
from fovguard.deploy.netns import Hosts
from fovguard.deploy.processes import CLI, RunFailed

OBSERVER = "fovguard.deploy.experiments.faults.observer"


def run_fault(fault: Fault, out: Path, robots: int = 3, tail_s: float = 8.0, config: Path | None = None,
              peer_lost_s: float = 30.0) -> dict:
    """Run one chain with one fault in fresh namespaces; returns analyse()'s measures plus exit codes."""
    out.mkdir(parents=True, exist_ok=True)
    names = ["sim", *(f"r{i}" for i in range(robots))]
    duration = fault.at_s + fault.length_s + tail_s
    run = f"fault{os.getpid()}x{int(time.time() * 1000) % 100000}"
    with Hosts(names) as hosts:
        hub = f"tcp/{hosts.ip['sim']}:7447"
        common = ["--run", run, "--set", f"runtime.peer_lost_s={peer_lost_s:g}",
                  *(["--config", str(config)] if config else []), "--insecure"]
        argv = {"sim": [*CLI, "sim", "--robots", str(robots), "--duration", f"{duration:g}", "--listen", hub, *common]}
        for i in range(robots):
            argv[f"r{i}"] = [*CLI, "agent", "--id", str(i),
                             "--estimator", "oracle", "--connect", hub,
                             *common]
        rec_path = out / "observer.json"
        for old in (rec_path, rec_path.with_suffix(".started"), *out.glob("*.log")):
            old.unlink(missing_ok=True)
        obs_argv = [sys.executable, "-m", OBSERVER, "observe", "--connect", hub, "--run", run,
                    "--robots", str(robots), "--seconds", f"{duration + 90:g}", "--out", str(rec_path)]
        logs: dict[str, Path] = {}
        procs: dict[str, subprocess.Popen] = {}

        def spawn(name: str, cmd: list[str]) -> None:
            logs[name] = out / f"{name}.log"
            with open(logs[name], "a") as fh:
                procs[name] = subprocess.Popen(hosts.argv("sim" if name == "observer" else name, cmd),
                                               stdout=fh, stderr=subprocess.STDOUT, text=True)

        codes: dict[str, int | None] = {}
        try:
            spawn("observer", obs_argv)
            for name in names:
                spawn(name, argv[name])
            first = _first_tick(rec_path.with_suffix(".started"), procs["sim"], 120.0)
            time.sleep(max(0.0, first + fault.at_s - time.time()))
            f0 = time.time()
            if fault.kind == "cut":
                hosts.cut(fault.target)
                time.sleep(fault.length_s)
                hosts.restore(fault.target)
            elif fault.kind == "restart":
                procs[fault.target].send_signal(signal.SIGKILL)
                procs[fault.target].wait(10)
                codes[f"{fault.target} (killed)"] = procs[fault.target].returncode
                time.sleep(fault.length_s)
                spawn(fault.target, argv[fault.target])
            elif fault.kind == "kill_sim":
                procs["sim"].send_signal(signal.SIGKILL)
            f1 = time.time()
            exited_at = _wait_all(procs, duration + 60.0, sim_killed=fault.kind == "kill_sim")
            codes.update({name: p.returncode for name, p in procs.items()})
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.kill()
                    p.wait(5)
    rec = json.loads(rec_path.read_text()) if rec_path.exists() else {"truth": [], "cmd": {}, "diag": {}}
    res = analyse(rec, fault, (f0, f1), robots, config)
    res["exit_codes"] = codes
    if fault.kind == "kill_sim":  # how long each robot took to give up on its simulator
        res["robots_exit_s"] = {n: round(exited_at[n] - f1, 2) for n in names[1:] if n in exited_at}
    res["last_lines"] = {n: _last_line(logs[n]) for n in names if codes.get(n) not in (0, None)}
    (out / "fault.json").write_text(json.dumps(res, indent=2) + "\n")
    return res


def _wait_all(procs: dict[str, subprocess.Popen], timeout_s: float, sim_killed: bool) -> dict[str, float]:
    """Wait for every process (the observer last: SIGTERM once the others are gone when the simulator
    was killed); returns each one's exit wall time. Stragglers past timeout_s are killed."""
    deadline, exited = time.monotonic() + timeout_s, {}
    others = [n for n in procs if n != "observer"]
    while time.monotonic() < deadline and len(exited) < len(procs):
        for name, p in procs.items():
            if name not in exited and p.poll() is not None:
                exited[name] = time.time()
        if sim_killed and all(n in exited for n in others) and "observer" not in exited:
            procs["observer"].send_signal(signal.SIGTERM)
            sim_killed = False  # once
        time.sleep(0.05)
    for name, p in procs.items():
        if p.poll() is None:
            p.kill()
            p.wait(5)
    return exited


def _first_tick(marker: Path, sim: subprocess.Popen, timeout_s: float) -> float:
    """Wall time of the run's first tick, from the observer's marker file."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and sim.poll() is None:
        try:
            return float(marker.read_text())
        except (OSError, ValueError):
            time.sleep(0.05)
    raise RunFailed(f"the chain never started (no first tick within {timeout_s:g} s)")


def _last_line(log: Path) -> str:
    try:
        lines = [ln for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1][:300] if lines else ""


# -- the campaign ------------------------------------------------------------------------------
def campaign_faults(quick: bool) -> list[tuple[Fault, float]]:
    """(fault, runtime.peer_lost_s) of the campaign; quick: one of each kind (a 1 s cut), about a minute."""
    if quick:
        return [(Fault("cut", "r2", 3.0, 1.0), 30.0), (Fault("restart", "r1", 3.0, 1.0), 30.0),
                (Fault("kill_sim", "sim", 3.0, 0.0), 3.0)]
    return [(Fault("none"), 30.0), *((Fault("cut", "r2", 4.0, c), 30.0) for c in (1.0, 3.0, 8.0, 15.0)),
            (Fault("cut", "r1", 4.0, 3.0), 30.0), (Fault("restart", "r1", 4.0, 2.0), 30.0),
            (Fault("restart", "r0", 4.0, 2.0), 30.0), (Fault("kill_sim", "sim", 4.0, 0.0), 5.0)]


def run_campaign(out: Path, quick: bool, progress=print) -> list[dict]:
    """Every fault of campaign_faults in turn; writes out/faults.json, faults.md and faults.png."""
    results = []
    for k, (fault, lost_s) in enumerate(campaign_faults(quick)):
        progress(f"fault {k + 1}/{len(campaign_faults(quick))}: {fault.name}")
        results.append(run_fault(fault, out / "runs" / f"{k:02d}", tail_s=4.0 if quick else 8.0, peer_lost_s=lost_s))
    (out / "faults.json").write_text(json.dumps(results, indent=2) + "\n")
    (out / "faults.md").write_text(faults_table(results))
    plot_faults(results, out / "faults.png")
    return results
