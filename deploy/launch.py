"""`fovguard launch`: one simulator and N robot processes on this host, recorded into one run.

The launcher resolves its arguments into one configuration, writes it as DIR/config.toml, and
starts every child with that file (deploy.processes); it records the run from the bus and
writes metrics.json, record.npz, pairs.png and run.rrd (deploy.run_record).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from common.bus import Bus
from common.config import ConfigError, FovguardConfig
from common.security import Topology, load_identity
from deploy.errors import out_dir
from deploy.nodes import bus_security, stop_on_signals
from deploy.processes import Children, RunFailed, free_port
from deploy.run_config import calibration_overrides, config_from_args, write_run_config
from deploy.run_record import RunRecord, run_gaps, summarise, write_run


@dataclass(frozen=True)
class LaunchPlan:
    """A launch resolved from its arguments: the run's config and what each child is told."""

    cfg: FovguardConfig
    robots: int
    env: str
    controller: str
    estimator: str
    model: str | None
    duration_s: float
    camera_seed: int
    rerun: str | None  # a viewer or .rrd every process streams to; None: per-process parts (unless no_rrd)
    no_rrd: bool
    out: Path

    @property
    def endpoint(self) -> str:
        """The simulator's hub endpoint the robots and the launcher connect to."""
        return self.cfg.bus.hub


def plan_launch(args: argparse.Namespace) -> LaunchPlan:
    """Check the arguments and resolve the run's config (args is left as it was)."""
    from agents.control.margin import load_margin
    from agents.node import require_model

    if args.robots < 2:
        raise ConfigError("--robots must be at least 2 (a leader and a follower)")
    if args.duration is not None and not args.duration > 0:
        raise ConfigError("--duration must be positive")
    require_model(args.estimator, args.model)
    port = args.port or free_port()
    extra = {"bus.run": args.run or f"run{os.getpid()}x{int(time.time()) % 100000}",
             "bus.hub": f"tcp/127.0.0.1:{port}"}
    for key, value in (("link.drop_prob", args.drop), ("link.latency_ms", args.latency_ms),
                       ("link.jitter_ms", args.jitter_ms)):
        if value is not None:
            extra[key] = value
    if args.lockstep:
        extra["runtime.clock"] = "lockstep"
    if args.estimator == "oracle":
        extra["security.truth_to_robots"] = True
    cfg = config_from_args(args, {**extra, **calibration_overrides(args.calibration)})
    load_margin(cfg, args.model if args.estimator == "learned" else None, 0)  # a calibration refused before any child
    out = out_dir(args.out)
    if not cfg.security.insecure and cfg.security.keys is None:  # a throwaway set for this run
        from deploy.keys import make_keys

        make_keys(out / "keys", args.robots, force=True)
        cfg = cfg.model_copy(update={"security": cfg.security.model_copy(update={"keys": str(out / "keys")})})
    duration = args.duration if args.duration is not None else cfg.scenario.duration_s
    return LaunchPlan(cfg, args.robots, args.env, args.controller, args.estimator, args.model, duration,
                      args.camera_seed, args.rerun, args.no_rrd, out)


def child_argvs(plan: LaunchPlan, config: Path) -> dict[str, list[str]]:
    """Each child's command line: the run's config file, its role and the run's name (which also
    names the run's processes in a process listing)."""

    def sink(name: str) -> list[str]:
        if plan.rerun:
            return ["--rerun", plan.rerun]
        return [] if plan.no_rrd else ["--rerun", str(plan.out / "parts" / f"{name.replace('/', '_')}.rrd")]

    shared = ["--config", str(config), "--run", plan.cfg.bus.run]
    argvs = {"sim": ["sim", *shared, "--listen", plan.endpoint, "--robots", str(plan.robots),
                     "--env", plan.env, "--duration", str(plan.duration_s), "--camera-seed", str(plan.camera_seed),
                     *sink("sim")]}
    for i in range(plan.robots):
        argv = ["agent", *shared, "--connect", plan.endpoint, "--id", str(i),
                "--controller", plan.controller, "--estimator", plan.estimator, *sink(f"robot/{i}")]
        if i > 0:
            argv += ["--leader", str(i - 1)]
        if plan.model:
            argv += ["--model", plan.model]
        argvs[f"robot/{i}"] = argv
    return argvs


def launch(args: argparse.Namespace) -> dict:
    """Run a local chain; writes DIR/metrics.json, record.npz, pairs.png, run.rrd and returns the metrics."""
    from sim.metrics import compute_metrics

    plan = plan_launch(args)
    cfg = plan.cfg
    if not cfg.security.insecure:  # every child's identity, checked before any child starts
        for role in ("sim", *(f"robot-{i}" for i in range(plan.robots))):
            load_identity(cfg.security.keys, role)
    security = bus_security(cfg, Topology("launcher", plan.robots), "fovguard launch")
    config = write_run_config(cfg, plan.out)
    stop = stop_on_signals()
    children = Children(plan.out)
    ok, bus, counters, rejected = False, None, {}, 0
    try:
        for name, argv in child_argvs(plan, config).items():  # the simulator's session is the hub the others join
            children.spawn(name, argv)
        bus = Bus(cfg.bus.model_copy(update={"listen": (), "connect": (plan.endpoint,)}), "node", "launcher",
                  timeout_s=cfg.runtime.start_timeout_s, security=security)
        record = RunRecord(bus, plan.robots)  # subscribed long before the robots are up and the clock starts
        ok = children.wait(stop, cfg.runtime.start_timeout_s + 30.0 + 20.0 * plan.duration_s, record.started)
    finally:
        codes = children.shutdown()
        time.sleep(0.2)
        if bus is not None:
            counters = record.counters()
            rejected = bus.rejected_total()
            bus.close()
    for line in children.died(codes):
        print(f"fovguard launch: {line}", file=sys.stderr)
    steps, missing_diag = record.steps(cfg)
    a = steps.arrays()
    if len(a["t"]) < 2:
        raise RunFailed(f"the run produced no ground truth (exit codes {codes}); see the logs in {plan.out / 'logs'}")
    summary = summarise(counters, rejected)
    metrics = compute_metrics(a, cfg, plan.controller, plan.estimator, plan.robots, links=summary.pop("links"))
    metrics.update(summary)
    gaps = run_gaps(counters, missing_diag)
    metrics.update({"env": plan.env, "clock": cfg.runtime.clock, "run": cfg.bus.run, "interrupted": stop.is_set(),
                    "completed": bool(ok) and all(c == 0 for c in codes.values()) and gaps["accounted"],
                    "gaps": gaps, "missing_diag_steps": missing_diag, "exit_codes": codes,
                    "link_config": {"drop_prob": cfg.link.drop_prob, "latency_ms": cfg.link.latency_ms,
                                    "jitter_ms": cfg.link.jitter_ms}, "counters": counters})
    write_run(plan.out, a, metrics, cfg, plan.controller,
              title=f"{plan.robots} robots, {plan.env}, {plan.controller}, {plan.estimator}, {cfg.runtime.clock}, "
                    f"drop {cfg.link.drop_prob:g}, latency {cfg.link.latency_ms:g} ms")
    return metrics
