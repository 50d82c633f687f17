"""Process entry points of the distributed runtime and the local launcher.

`fovguard sim`, `fovguard agent` and `fovguard launch` share the configuration arguments
(--config TOML, --set key=value, bus endpoints) defined here. The launcher starts one simulator
and N robot processes on this host, records what the run needs for its report from the bus
(ground truth on its own key, the followers' diagnostics, every process's counters), shuts all
processes down (also on Ctrl-C or SIGTERM; children die with it through PR_SET_PDEATHSIG) and
writes metrics.json, pairs.png and run.rrd into the output directory.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np

from common.bus import Bus, Keys
from common.config import ConfigError, FovguardConfig, load_config
from common.geometry import Pose
from common.messages import Diag, Stats, Truth
from common.mission import StageSchedule
from common.security import SessionSecurity, Topology, load_identity, session_security
from common.step import StepLog, StepRecord
from deploy.cpu_latency import realtime_cpu_latency
from deploy.errors import UsageError, out_dir
from deploy.processes import free_port

PAIR_KEYS = ("sent", "dropped", "delivered")


class RunFailed(RuntimeError):
    """A run that produced nothing to report (one-line reason naming the logs)."""


# -- shared arguments --------------------------------------------------------------------------
def add_config_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="TOML configuration file (defaults: the paper's values)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config value, e.g. --set link.drop_prob=0.2 (repeatable; JSON values)")
    env = os.environ.get
    p.add_argument("--run", default=env("FOVGUARD_RUN"),
                   help="run name: the key prefix fovguard/<run>/ and the Rerun recording id (env FOVGUARD_RUN)")
    p.add_argument("--mode", choices=("hub", "client"), default=env("FOVGUARD_MODE"),
                   help="hub: the simulator routes and the others connect to it; client: everybody connects to a "
                   "Zenoh router (env FOVGUARD_MODE)")
    p.add_argument("--listen", action="append", default=_env_list("FOVGUARD_LISTEN"), metavar="ENDPOINT",
                   help="the simulator's endpoint in hub mode, e.g. tcp/0.0.0.0:7447 (repeatable; env "
                   "FOVGUARD_LISTEN, comma-separated)")
    p.add_argument("--connect", action="append", default=_env_list("FOVGUARD_CONNECT"), metavar="ENDPOINT",
                   help="e.g. tcp/10.0.0.1:7447 (repeatable; env FOVGUARD_CONNECT, comma-separated)")
    p.add_argument("--rerun", metavar="URL_OR_RRD",
                   help="stream to a Rerun viewer (rerun+http://...) or save to a .rrd")
    p.add_argument("--keys", default=env("FOVGUARD_KEYS"), metavar="DIR",
                   help="identities made by `fovguard keys`: mutual TLS and access control (env FOVGUARD_KEYS)")
    p.add_argument("--insecure", action="store_true",
                   help="plain TCP without identities or access control: anyone reaching an endpoint may publish")


def _env_list(name: str) -> list[str]:
    return [x.strip() for x in os.environ.get(name, "").split(",") if x.strip()]


def parse_sets(items: list[str]) -> dict:
    """--set KEY=VALUE pairs as nested overrides; VALUE is JSON when it parses, else a string."""
    out = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set expects KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = json.loads(raw)
        except json.JSONDecodeError:
            out[key.strip()] = raw
    return out


def config_from_args(args: argparse.Namespace, extra: dict | None = None) -> FovguardConfig:
    """Config file, then --set, then the command's own options (extra), then bus options."""
    overrides = parse_sets(args.set)
    overrides.update(extra or {})
    if args.run:
        overrides["bus.run"] = args.run
    if args.mode:
        overrides["bus.mode"] = args.mode
    if args.listen:
        overrides["bus.listen"] = list(args.listen)
    if args.connect:
        overrides["bus.connect"] = list(args.connect)
    if args.keys:
        overrides["security.keys"] = args.keys
    if args.insecure:
        overrides["security.insecure"] = True
    return load_config(args.config, overrides)


def bus_security(cfg: FovguardConfig, topology: Topology, prog: str) -> SessionSecurity | None:
    """The process's TLS identity and access control from cfg.security; None (one warning line) when insecure."""
    sec = cfg.security
    if sec.insecure:
        print(f"{prog}: WARNING: insecure: plain TCP, no identities, no access control", file=sys.stderr)
        return None
    if sec.keys is None:
        raise ConfigError("security: no keys: give --keys DIR (made by `fovguard keys`) or --insecure")
    return session_security(sec.keys, Keys(cfg.bus.run), topology)


def stop_on_signals() -> threading.Event:
    """An Event set by SIGINT or SIGTERM, so a node shuts down cleanly (session closed, stats sent)."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


# -- process entry points ----------------------------------------------------------------------
def freeze_startup_objects() -> None:
    """Keep the objects made at start-up (torch, the model, pybullet, zenoh) out of every later
    garbage collection: a full collection over them pauses a robot process 0.1-0.4 s (up to
    twelve camera frames) at a moment nobody chose; afterwards collections scan only the loop's objects."""
    gc.collect()
    gc.freeze()


def run_sim(cfg: FovguardConfig, env: str, robots: int, duration_s: float, rerun: str | None, seed: int) -> int:
    """The simulator process: wait for the robots, run the mission, announce 'done'."""
    topology = Topology("sim", robots, truth_for_robots=cfg.security.truth_to_robots)
    security = bus_security(cfg, topology, "fovguard sim")
    from common.recording import Recorder
    from sim.node import SimNode, percentiles

    stop = stop_on_signals()
    with (realtime_cpu_latency(cfg.runtime, "fovguard sim"),
          Bus(cfg.bus, "hub", "sim", timeout_s=cfg.runtime.start_timeout_s, security=security) as bus):
        node = SimNode(cfg, env, robots, bus, duration_s, Recorder(cfg.bus.run, rerun), seed=seed)
        freeze_startup_objects()
        bus.announce()
        try:
            missing = node.wait_for_robots(stop)
            if missing and not stop.is_set():
                print(f"fovguard sim: robots {sorted(missing)} never came up; running without them", file=sys.stderr)
            result = node.run(stop)
            node.finish(result)
        finally:
            node.close()
    e2e = percentiles(result.e2e_ms)
    print(json.dumps({"ticks": result.ticks, "realtime_factor": round(result.realtime_factor, 4),
                      "e2e_ms": {"p50": e2e["p50"], "p99": e2e["p99"]}, "lockstep_timeouts": result.lockstep_timeouts}))
    return 0


def run_agent(cfg: FovguardConfig, robot: int, leader: int | None, controller: str, estimator: str,
              model: str | None, rerun: str | None) -> int:
    """One robot process until the simulator's clock says 'done' (or SIGINT/SIGTERM)."""
    oracle = estimator == "oracle" and leader is not None
    if oracle and not (cfg.security.insecure or cfg.security.truth_to_robots):
        raise ConfigError("security: --estimator oracle reads ground truth: give every process "
                          "--set security.truth_to_robots=true")
    topology = Topology("robot", robot=robot, leader=leader, truth_for_robots=oracle)
    security = bus_security(cfg, topology, f"fovguard agent {robot}")
    from agents.node import AgentNode
    from common.mission import OvalRoute
    from common.recording import Recorder

    stop = stop_on_signals()
    route = OvalRoute(cfg.scenario.route_straight_m, cfg.scenario.route_radius_m)
    with (realtime_cpu_latency(cfg.runtime, f"fovguard agent {robot}"),
          Bus(cfg.bus, "node", f"robot/{robot}", timeout_s=cfg.runtime.start_timeout_s, security=security) as bus):
        try:
            node = AgentNode(cfg, robot, leader, bus, route, controller, estimator, model, Recorder(cfg.bus.run, rerun))
        except (ValueError, OSError) as err:  # a model file that is missing, unreadable or not a model
            raise UsageError(str(err).splitlines()[0] if str(err) else type(err).__name__) from None
        freeze_startup_objects()
        bus.announce()
        try:
            counters = node.run(stop)
        finally:
            node.close()
    print(json.dumps({"robot": robot, **counters}))
    if node.outcome is not None:
        print(f"fovguard agent {robot}: {node.outcome}", file=sys.stderr)
        return 1
    return 0


# -- the launcher --------------------------------------------------------------------------------
def _die_with_parent() -> None:
    """preexec_fn: SIGTERM this child when the launcher dies, so nothing is orphaned."""
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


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


class Launcher:
    """Start the sim and N robots as local processes, watch them, stop them, report."""

    def __init__(self, cfg: FovguardConfig, args: argparse.Namespace, out: Path) -> None:
        self.cfg, self.args, self.out = cfg, args, out
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}

    def _common(self) -> list[str]:
        a = self.args
        cmd = ["--run", self.cfg.bus.run]
        if a.config:
            cmd += ["--config", a.config]
        for item in a.set:
            cmd += ["--set", item]
        sec = self.cfg.security
        cmd += ["--insecure"] if sec.insecure else ["--keys", str(sec.keys)]
        if sec.truth_to_robots:
            cmd += ["--set", "security.truth_to_robots=true"]
        return cmd

    def spawn(self, name: str, argv: list[str]) -> subprocess.Popen:
        log = self.out / "logs" / f"{name.replace('/', '_')}.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        fh = open(log, "w")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        proc = subprocess.Popen([sys.executable, "-m", "deploy.cli", *argv], stdout=fh, stderr=subprocess.STDOUT,
                                env=env, preexec_fn=_die_with_parent, start_new_session=True)
        fh.close()
        self.procs[name] = proc
        self.logs[name] = log
        return proc

    def _rerun_sink(self, name: str) -> list[str]:
        a = self.args
        if a.rerun:
            return ["--rerun", a.rerun]
        if a.no_rrd:
            return []
        return ["--rerun", str(self.out / "parts" / f"{name.replace('/', '_')}.rrd")]

    def start(self, endpoint: str) -> None:
        a, c = self.args, self.cfg
        extra = ["--set", f"link.drop_prob={c.link.drop_prob}", "--set", f"link.latency_ms={c.link.latency_ms}",
                 "--set", f"link.jitter_ms={c.link.jitter_ms}", "--set", f'runtime.clock="{c.runtime.clock}"']
        self.spawn("sim", ["sim", *self._common(), *extra, "--listen", endpoint, "--robots", str(a.robots),
                           "--env", a.env, "--duration", str(a.duration), "--seed", str(a.seed),
                           *self._rerun_sink("sim")])
        for i in range(a.robots):
            argv = ["agent", *self._common(), *extra, "--connect", endpoint, "--id", str(i),
                    "--controller", a.controller, "--estimator", a.estimator, *self._rerun_sink(f"robot/{i}")]
            if i > 0:
                argv += ["--leader", str(i - 1)]
            if a.model:
                argv += ["--model", a.model]
            self.spawn(f"robot/{i}", argv)

    def last_line(self, name: str) -> str:
        """The last non-empty line of a child's log (its one-line reason when it failed)."""
        try:
            lines = [ln.strip() for ln in self.logs[name].read_text(errors="replace").splitlines() if ln.strip()]
        except OSError:
            return ""
        return lines[-1][:300] if lines else ""

    def died(self, codes: dict[str, int | None]) -> list[str]:
        """One line per child that exited non-zero: its status, its last words and its log."""
        return [f"{name} exited with status {code}: {self.last_line(name) or '(no output)'} (log: {self.logs[name]})"
                for name, code in codes.items() if code not in (0, None)]

    def wait(self, stop: threading.Event, timeout_s: float, started: Callable[[], bool]) -> bool:
        """Wait for the sim to finish and every robot to exit; False if stopped or timed out.

        Before the run has started (started() is False) a child that exits fails the launch at once
        (RunFailed with its one-line reason and its log): the clock must not start without it."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not stop.is_set():
            if not started():
                gone = {name: p.poll() for name, p in self.procs.items() if p.poll() is not None}
                if gone:
                    raise RunFailed("; ".join(self.died(gone)) or f"{', '.join(gone)} exited before the run started")
            sim = self.procs["sim"].poll()
            if sim is not None:
                grace = time.monotonic() + 10.0
                while time.monotonic() < grace and any(p.poll() is None for p in self.procs.values()):
                    time.sleep(0.1)
                return sim == 0
            time.sleep(0.1)
        return False

    def shutdown(self) -> dict[str, int | None]:
        """SIGINT every live child, then SIGTERM, then SIGKILL; returns exit codes."""
        for sig, wait_s in ((signal.SIGINT, 5.0), (signal.SIGTERM, 3.0), (signal.SIGKILL, 2.0)):
            live = [p for p in self.procs.values() if p.poll() is None]
            if not live:
                break
            for p in live:
                try:
                    p.send_signal(sig)
                except ProcessLookupError:
                    pass
            end = time.monotonic() + wait_s
            while time.monotonic() < end and any(p.poll() is None for p in live):
                time.sleep(0.05)
        return {name: p.poll() for name, p in self.procs.items()}


def launch(args: argparse.Namespace) -> dict:
    """Run a local chain; writes DIR/metrics.json, DIR/pairs.png, DIR/run.rrd and returns the metrics."""
    from common.recording import merge_parts
    from sim.metrics import compute_metrics
    from sim.plots import plot_pairs

    if args.robots < 2:
        raise ConfigError("--robots must be at least 2 (a leader and a follower)")
    if args.duration is not None and not args.duration > 0:
        raise ConfigError("--duration must be positive")
    if args.estimator == "learned" and not args.model:
        raise ConfigError("--estimator learned needs --model PATH")
    port = args.port or free_port()
    run = args.run or f"run{os.getpid()}x{int(time.time()) % 100000}"
    extra = {"bus.run": run, "bus.hub": f"tcp/127.0.0.1:{port}"}
    if args.drop is not None:
        extra["link.drop_prob"] = args.drop
    if args.latency_ms is not None:
        extra["link.latency_ms"] = args.latency_ms
    if args.jitter_ms is not None:
        extra["link.jitter_ms"] = args.jitter_ms
    if args.lockstep:
        extra["runtime.clock"] = "lockstep"
    if args.estimator == "oracle":
        extra["security.truth_to_robots"] = True
    args.run = run
    cfg = config_from_args(args, extra)
    if args.duration is None:
        args.duration = cfg.scenario.duration_s
    out = out_dir(args.out)
    if not cfg.security.insecure and cfg.security.keys is None:  # a throwaway set for this run
        from deploy.keys import make_keys

        make_keys(out / "keys", args.robots, force=True)
        cfg = cfg.model_copy(update={"security": cfg.security.model_copy(update={"keys": str(out / "keys")})})
    if not cfg.security.insecure:  # every child's identity, checked before any child starts
        for role in ("sim", *(f"robot-{i}" for i in range(args.robots))):
            load_identity(cfg.security.keys, role)
    security = bus_security(cfg, Topology("launcher", args.robots), "fovguard launch")
    endpoint = f"tcp/127.0.0.1:{port}"
    stop = stop_on_signals()
    launcher = Launcher(cfg, args, out)
    ok, bus, counters, rejected = False, None, {}, 0
    try:
        launcher.start(endpoint)  # the simulator's session is the hub the launcher's joins
        bus = Bus(cfg.bus.model_copy(update={"listen": (), "connect": (endpoint,)}), "node", "launcher",
                  timeout_s=cfg.runtime.start_timeout_s, security=security)
        record = RunRecord(bus, args.robots)  # subscribed long before the robots are up and the clock starts
        ok = launcher.wait(stop, cfg.runtime.start_timeout_s + 30.0 + 20.0 * args.duration, record.started)
    finally:
        codes = launcher.shutdown()
        time.sleep(0.2)
        if bus is not None:
            counters = record.counters()
            rejected = bus.rejected_total()
            bus.close()
    for line in launcher.died(codes):
        print(f"fovguard launch: {line}", file=sys.stderr)
    steps, missing_diag = record.steps(cfg)
    a = steps.arrays()
    if len(a["t"]) < 2:
        raise RunFailed(f"the run produced no ground truth (exit codes {codes}); see the logs in {out / 'logs'}")
    summary = summarise(counters, rejected)
    metrics = compute_metrics(a, cfg, args.controller, args.estimator, args.robots, links=summary.pop("links"))
    metrics.update(summary)
    gaps = run_gaps(counters, missing_diag)
    metrics.update({"env": args.env, "clock": cfg.runtime.clock, "run": run, "interrupted": stop.is_set(),
                    "completed": bool(ok) and all(c == 0 for c in codes.values()) and gaps["accounted"],
                    "gaps": gaps, "missing_diag_steps": missing_diag, "exit_codes": codes,
                    "link_config": {"drop_prob": cfg.link.drop_prob, "latency_ms": cfg.link.latency_ms,
                                    "jitter_ms": cfg.link.jitter_ms}, "counters": counters})
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    np.savez_compressed(out / "record.npz", **a)
    plot_pairs({args.controller: a}, cfg, out / "pairs.png",
               title=f"{args.robots} robots, {args.env}, {args.controller}, {args.estimator}, {cfg.runtime.clock}, "
                     f"drop {cfg.link.drop_prob:g}, latency {cfg.link.latency_ms:g} ms")
    parts = sorted((out / "parts").glob("*.rrd")) if (out / "parts").exists() else []
    if parts:
        merge_parts(parts, out / "run.rrd")
        for p in parts:
            p.unlink()
        (out / "parts").rmdir()
    return metrics
