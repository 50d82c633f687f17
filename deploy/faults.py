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

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from common.bus import Bus
from common.config import BusConfig, load_config
from common.geometry import Pose, pair_state
from common.messages import Clock, CmdVel, Diag, Truth
from sim.metrics import violations

ROOT = Path(__file__).resolve().parents[1]
PY = [sys.executable, "-m", "deploy.cli"]


def _ip(*args: str, ns: str | None = None) -> subprocess.CompletedProcess:
    cmd = ["ip", "netns", "exec", ns, "ip", *args] if ns else ["ip", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=30)


class Hosts:
    """Network namespaces name -> address on one bridge; `cut` and `restore` a host's link."""

    def __init__(self, names: list[str]) -> None:
        self.tag = f"fg{os.getpid() % 10000}x{int(time.time() * 10) % 100}"
        self.net = 10 + os.getpid() % 200
        self.names = names
        self.ns = {n: f"{self.tag}{k}" for k, n in enumerate(names)}
        self.ip = {n: f"10.213.{self.net}.{k + 1}" for k, n in enumerate(names)}
        self._created: list[str] = []

    @staticmethod
    def available() -> str | None:
        """None when namespaces can be made here, else why not."""
        if os.geteuid() != 0:
            return "network namespaces need root"
        if shutil.which("ip") is None:
            return "iproute2 (ip) is not installed"
        return None

    def _must(self, *args: str, ns: str | None = None) -> None:
        res = _ip(*args, ns=ns)
        if res.returncode != 0:
            raise RuntimeError(f"ip {' '.join(args)}: {res.stderr.strip()}")

    def __enter__(self) -> "Hosts":
        br = f"{self.tag}br"
        try:
            self._must("netns", "add", br)
            self._created.append(br)
            for cmd in (("link", "add", "br0", "type", "bridge"), ("link", "set", "br0", "up")):
                self._must(*cmd, ns=br)
            for k, name in enumerate(self.names):
                ns, a, b = self.ns[name], f"{self.tag}v{k}", f"{self.tag}p{k}"
                self._must("netns", "add", ns)
                self._created.append(ns)
                self._must("link", "add", a, "type", "veth", "peer", "name", b)
                self._must("link", "set", a, "netns", ns)
                self._must("link", "set", b, "netns", br)
                self._must("link", "set", b, "master", "br0", ns=br)
                self._must("link", "set", b, "up", ns=br)
                self._must("addr", "add", f"{self.ip[name]}/24", "dev", a, ns=ns)
                self._must("link", "set", a, "up", ns=ns)
                self._must("link", "set", "lo", "up", ns=ns)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        for ns in reversed(self._created):
            _ip("netns", "delete", ns)
        self._created.clear()

    def _veth(self, name: str) -> str:
        return f"{self.tag}v{self.names.index(name)}"

    def cut(self, name: str) -> None:
        self._must("link", "set", self._veth(name), "down", ns=self.ns[name])

    def restore(self, name: str) -> None:
        self._must("link", "set", self._veth(name), "up", ns=self.ns[name])

    def argv(self, name: str, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns[name], *argv]


# -- the observer (a process on the simulator's host) ------------------------------------------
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


# -- one fault ---------------------------------------------------------------------------------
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
        argv = {"sim": [*PY, "sim", "--robots", str(robots), "--duration", f"{duration:g}", "--listen", hub, *common]}
        for i in range(robots):
            argv[f"r{i}"] = [*PY, "agent", "--id", str(i), *(["--leader", str(i - 1)] if i else []),
                             "--estimator", "oracle", "--connect", hub,
                             *common]
        rec_path = out / "observer.json"
        for old in (rec_path, rec_path.with_suffix(".started"), *out.glob("*.log")):
            old.unlink(missing_ok=True)
        obs_argv = [sys.executable, "-m", "deploy.faults", "observe", "--connect", hub, "--run", run,
                    "--robots", str(robots), "--seconds", f"{duration + 90:g}", "--out", str(rec_path)]
        logs: dict[str, Path] = {}
        procs: dict[str, subprocess.Popen] = {}

        def spawn(name: str, cmd: list[str]) -> None:
            logs[name] = out / f"{name}.log"
            with open(logs[name], "a") as fh:
                procs[name] = subprocess.Popen(hosts.argv("sim" if name == "observer" else name, cmd), cwd=ROOT,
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
    raise RuntimeError(f"the chain never started (no first tick within {timeout_s:g} s)")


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


def _fmt(x: float | None, unit: str = "") -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.2f}{unit}"


def faults_table(results: list[dict]) -> str:
    """Markdown table of the campaign (see the module docstring for what each column measures)."""
    rows = ["| fault | longest tick gap [ticks] | longest answer gap, robots not faulted [ticks] | faulted robot "
            "answers again after [s] | its follower tracks again after [s] | violation steps, pairs not faulted | "
            "faulted pairs: during / after | exit codes |", "|" + " --- |" * 8]
    for r in results:
        faulted = [p for p in r.get("pairs", []) if p["cut"]]
        during = sum(p["violations_during"] for p in faulted)
        after = sum(p["violations_after"] for p in faulted)
        codes = ", ".join(f"{n} {c}" for n, c in r["exit_codes"].items() if n != "observer")
        rows.append(f"| {r['fault']} | {_fmt(r['sim_gap_ticks'])} | {_fmt(r['others_gap_ticks'])} | "
                    f"{_fmt(r.get('resume_s'))} | {_fmt(r.get('follower_resume_s'))} | "
                    f"{r.get('uncut_violations', '-')} | "
                    f"{f'{during} / {after}' if faulted else '-'} | {codes} |")
    return "\n".join(rows) + "\n"


def plot_faults(results: list[dict], path: Path) -> None:
    """Two panels: the longest gaps of what the fault did not touch (against 2 ticks) and the time
    the faulted robot and its follower took to resume (against 1 s); a killed simulator has neither
    (the table says how its robots ended)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = [r for r in results if r["kind"] != "kill_sim"]
    names = [r["fault"] for r in results]
    y = np.arange(len(names))
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 0.45 * len(names) + 1.8), sharey=True)
    finite = lambda v: v if v is not None and math.isfinite(v) else np.nan  # noqa: E731
    a.barh(y - 0.2, [finite(r["sim_gap_ticks"]) for r in results], 0.4, label="simulator ticks", color="tab:blue")
    a.barh(y + 0.2, [finite(r["others_gap_ticks"]) for r in results], 0.4, label="answers of robots not faulted",
           color="tab:green")
    a.axvline(2.0, color="tab:red", ls="--", label="goal: 2 periods")
    a.set(xlabel="longest gap [ticks of 1/30 s]", yticks=y, yticklabels=names, title="what the fault did not touch")
    a.legend(loc="lower right", fontsize=8)
    b.barh(y - 0.2, [finite(r.get("resume_s")) for r in results], 0.4,
           label="faulted robot answers again (restart: with start-up)", color="tab:orange")
    b.barh(y + 0.2, [finite(r.get("follower_resume_s")) for r in results], 0.4,
           label="its follower tracks (restarts)", color="tab:purple")
    b.axvline(1.0, color="tab:red", ls="--", label="goal: 1 s")
    b.set(xlabel="time to resume after the fault ended [s]", title="the faulted robot")
    b.legend(loc="upper right", fontsize=8)
    a.invert_yaxis()
    fig.suptitle("Fault campaign: 3 robots in network namespaces, real time, oracle estimator")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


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
