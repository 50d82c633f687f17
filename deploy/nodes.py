"""Process entry points of the distributed runtime: the simulator process and one robot process,
each with its bus session, identity, signals and CPU latency request."""

from __future__ import annotations

import gc
import json
import signal
import sys
import threading

from common.bus import Bus, Keys
from common.config import ConfigError, FovguardConfig
from common.security import SessionSecurity, Topology, session_security
from deploy.cpu_latency import realtime_cpu_latency
from deploy.errors import UsageError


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


def freeze_startup_objects() -> None:
    """Keep the objects made at start-up (torch, the model, pybullet, zenoh) out of every later
    garbage collection: a full collection over them pauses a robot process 0.1-0.4 s (up to
    twelve camera frames) at a moment nobody chose; afterwards collections scan only the loop's objects."""
    gc.collect()
    gc.freeze()


def run_sim(cfg: FovguardConfig, env: str, robots: int, duration_s: float, rerun: str | None,
            camera_seed: int) -> int:
    """The simulator process: wait for the robots, run the mission, announce 'done'."""
    topology = Topology("sim", robots, truth_for_robots=cfg.security.truth_to_robots)
    security = bus_security(cfg, topology, "fovguard sim")
    from common.recording import Recorder
    from sim.node import SimNode, percentiles

    stop = stop_on_signals()
    with (realtime_cpu_latency(cfg.runtime, "fovguard sim"),
          Bus(cfg.bus, "hub", "sim", timeout_s=cfg.runtime.start_timeout_s, security=security,
              lossless=cfg.runtime.clock == "lockstep") as bus):
        node = SimNode(cfg, env, robots, bus, duration_s, Recorder(cfg.bus.run, rerun), seed=camera_seed)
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
    """One robot process until the simulator's clock says 'done' (or SIGINT/SIGTERM). A follower's conformal
    margins are loaded and checked against its model before any session opens."""
    from agents.control.margin import load_margin

    margin = load_margin(cfg, model if estimator == "learned" else None, leader) if leader is not None else None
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
    route = OvalRoute.from_config(cfg.scenario)
    with (realtime_cpu_latency(cfg.runtime, f"fovguard agent {robot}"),
          Bus(cfg.bus, "node", f"robot/{robot}", timeout_s=cfg.runtime.start_timeout_s, security=security,
              lossless=cfg.runtime.clock == "lockstep") as bus):
        try:
            node = AgentNode(cfg, robot, leader, bus, route, controller, estimator, model, Recorder(cfg.bus.run, rerun),
                             margin)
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
