"""Process entry points of the distributed runtime: the simulator process and one robot process,
each with its bus session, identity, signals and CPU latency request."""

from __future__ import annotations

import gc
import json
import signal
import sys
import threading

from fovguard.common.bus import Bus
from fovguard.common.config import ConfigError, FovguardConfig
from fovguard.common.keys import Keys
from fovguard.common.security import SessionSecurity, Topology, session_security
from fovguard.deploy.cpu_latency import realtime_cpu_latency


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


def run_sim(cfg: FovguardConfig, rerun: str | None) -> int:
    """The simulator process of the run cfg describes: wait for the robots, run the mission, announce 'done'."""
    run = cfg.run
    topology = Topology("sim", run.robots, truth_for_robots=cfg.security.truth_to_robots)
    security = bus_security(cfg, topology, "fovguard sim")
    from fovguard.common.recording import Recorder
    from fovguard.common.stats import percentiles
    from fovguard.sim.node import SimNode

    stop = stop_on_signals()
    with (realtime_cpu_latency(cfg.runtime, "fovguard sim"),
          Bus(cfg.bus, "hub", "sim", timeout_s=cfg.runtime.start_timeout_s, security=security,
              lossless=cfg.runtime.clock == "lockstep") as bus):
        node = SimNode(cfg, run.env, run.robots, bus, cfg.duration_s, Recorder(cfg.bus.run, rerun),
                       seed=run.camera_seed)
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


def run_agent(cfg: FovguardConfig, robot: int, rerun: str | None) -> int:
    """Robot `robot` of the run cfg describes, on the run's bus, until the simulator's clock says 'done' (or
    SIGINT/SIGTERM). A follower's model and conformal margins are loaded and checked before any session opens."""
    from fovguard.agents.control.margin import load_margin

    follower = robot > 0
    learned = cfg.run.estimator == "learned"
    margin = load_margin(cfg, cfg.run.model if learned else None, robot - 1) if follower else None
    oracle = follower and not learned
    if oracle and not (cfg.security.insecure or cfg.security.truth_to_robots):
        raise ConfigError("security: --estimator oracle reads ground truth: give every process "
                          "--set security.truth_to_robots=true")
    topology = Topology("robot", robot=robot, leader=robot - 1 if follower else None, truth_for_robots=oracle)
    security = bus_security(cfg, topology, f"fovguard agent {robot}")
    from fovguard.agents.drivers.zenoh import ZenohIO
    from fovguard.agents.node.follower import FollowerNode, make_estimator
    from fovguard.agents.node.leader import LeaderNode
    from fovguard.common.mission import OvalRoute
    from fovguard.common.recording import Recorder

    estimator = None
    if follower:
        try:
            estimator = make_estimator(cfg, robot)
        except (ValueError, OSError) as err:  # a model file that is missing, unreadable or not a model
            raise ConfigError(str(err).splitlines()[0] if str(err) else type(err).__name__) from None
    stop = stop_on_signals()
    with (realtime_cpu_latency(cfg.runtime, f"fovguard agent {robot}"),
          Bus(cfg.bus, "node", f"robot/{robot}", timeout_s=cfg.runtime.start_timeout_s, security=security,
              lossless=cfg.runtime.clock == "lockstep") as bus):
        io, recorder = ZenohIO(bus, robot), Recorder(cfg.bus.run, rerun)
        if follower:
            node = FollowerNode(cfg, robot, bus, io, estimator, margin, recorder)
        else:
            node = LeaderNode(cfg, bus, io, OvalRoute.from_config(cfg.scenario), recorder)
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
