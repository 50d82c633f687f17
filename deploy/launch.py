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

from fovguard.common.bus import Bus
from fovguard.common.config import FovguardConfig
from fovguard.common.security import Topology, load_identity
from fovguard.deploy.arguments import (
    add_calibration_argument,
    add_config_arguments,
    add_run_arguments,
    config_from_args,
    write_run_config,
)
from fovguard.deploy.nodes import bus_security, stop_on_signals
from fovguard.deploy.outputs import out_dir
from fovguard.deploy.processes import Children, RunFailed, free_port
from fovguard.deploy.run_record import RunRecord, run_gaps, summarise, write_run


def add_launch_arguments(p: argparse.ArgumentParser) -> None:
    """The options of `fovguard launch` (and of the benchmarks that launch a run)."""
    add_run_arguments(p)
    p.add_argument("--drop", type=float, help="drop probability of every leader-to-follower state link")
    p.add_argument("--latency-ms", type=float, help="latency of every leader-to-follower state link [ms]")
    p.add_argument("--jitter-ms", type=float, help="jitter (uniform +-) of every state link [ms]")
    p.add_argument("--port", type=int, help="loopback port of the simulator's endpoint (default: a free one)")
    p.add_argument("--no-rrd", action="store_true", help="do not record run.rrd")
    p.add_argument("--out", required=True, help="output directory")
    add_calibration_argument(p)
    add_config_arguments(p)


@dataclass(frozen=True)
class LaunchPlan:
    """A launch resolved from its arguments: the run's config (the run spec in cfg.run) and where it writes."""

    cfg: FovguardConfig
    rerun: str | None  # a viewer or .rrd every process streams to; None: per-process parts (unless no_rrd)
    no_rrd: bool
    out: Path

    @property
    def endpoint(self) -> str:
        """The simulator's hub endpoint the robots and the launcher connect to."""
        return self.cfg.bus.hub


def plan_launch(args: argparse.Namespace) -> LaunchPlan:
    """Check the arguments and resolve the run's config (args is left as it was)."""
    from fovguard.agents.control.margin import load_margin

    port = args.port or free_port()
    extra = {"bus.run": args.run or f"run{os.getpid()}x{int(time.time()) % 100000}",
             "bus.hub": f"tcp/127.0.0.1:{port}"}
    for key, value in (("link.drop_prob", args.drop), ("link.latency_ms", args.latency_ms),
                       ("link.jitter_ms", args.jitter_ms)):
        if value is not None:
            extra[key] = value
    cfg = config_from_args(args, extra)
    learned = cfg.run.estimator == "learned"
    if not learned:  # the oracle robots read ground truth, which the simulator must then grant them
        cfg = cfg.model_copy(update={"security": cfg.security.model_copy(update={"truth_to_robots": True})})
    load_margin(cfg, cfg.run.model if learned else None, 0)  # a calibration refused before any child
    out = out_dir(args.out)
    if not cfg.security.insecure and cfg.security.keys is None:  # a throwaway set for this run
        from fovguard.deploy.keys import make_keys

        make_keys(out / "keys", cfg.run.robots, force=True)
        cfg = cfg.model_copy(update={"security": cfg.security.model_copy(update={"keys": str(out / "keys")})})
    return LaunchPlan(cfg, args.rerun, args.no_rrd, out)


def child_argvs(plan: LaunchPlan, config: Path) -> dict[str, list[str]]:
    """Each child's command line: the run's config file (which describes the run), its role, and its Rerun
    sink; the run's name also names the run's processes in a process listing."""

    def sink(name: str) -> list[str]:
        if plan.rerun:
            return ["--rerun", plan.rerun]
        return [] if plan.no_rrd else ["--rerun", str(plan.out / "parts" / f"{name.replace('/', '_')}.rrd")]

    shared = ["--config", str(config), "--run", plan.cfg.bus.run]
    argvs = {"sim": ["sim", *shared, "--listen", plan.endpoint, *sink("sim")]}
    for i in range(plan.cfg.run.robots):
        argvs[f"robot/{i}"] = ["agent", *shared, "--connect", plan.endpoint, "--id", str(i), *sink(f"robot/{i}")]
    return argvs


def launch(args: argparse.Namespace) -> dict:
    """Run a local chain; writes DIR/metrics.json, record.npz, pairs.png, run.rrd and returns the metrics."""
    from fovguard.sim.metrics import compute_metrics

    plan = plan_launch(args)
    cfg, run = plan.cfg, plan.cfg.run
    if not cfg.security.insecure:  # every child's identity, checked before any child starts
        for role in ("sim", *(f"robot-{i}" for i in range(run.robots))):
            load_identity(cfg.security.keys, role)
    security = bus_security(cfg, Topology("launcher", run.robots), "fovguard launch")
    config = write_run_config(cfg, plan.out)
    stop = stop_on_signals()
    children = Children(plan.out)
    ok, bus, counters, rejected = False, None, {}, 0
    try:
        for name, argv in child_argvs(plan, config).items():  # the simulator's session is the hub the others join
            children.spawn(name, argv)
        bus = Bus(cfg.bus.model_copy(update={"listen": (), "connect": (plan.endpoint,)}), "node", "launcher",
                  timeout_s=cfg.runtime.start_timeout_s, security=security)
        record = RunRecord(bus, run.robots)  # subscribed long before the robots are up and the clock starts
        ok = children.wait(stop, cfg.runtime.start_timeout_s + 30.0 + 20.0 * cfg.duration_s, record.started)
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
    metrics = compute_metrics(a, cfg, run.controller, run.estimator, run.robots, links=summary.pop("links"))
    metrics.update(summary)
    gaps = run_gaps(counters, missing_diag)
    metrics.update({"env": run.env, "clock": cfg.runtime.clock, "run": cfg.bus.run, "interrupted": stop.is_set(),
                    "completed": bool(ok) and all(c == 0 for c in codes.values()) and gaps["accounted"],
                    "gaps": gaps, "missing_diag_steps": missing_diag, "exit_codes": codes,
                    "link_config": {"drop_prob": cfg.link.drop_prob, "latency_ms": cfg.link.latency_ms,
                                    "jitter_ms": cfg.link.jitter_ms}, "counters": counters})
    write_run(plan.out, a, metrics, cfg, run.controller,
              title=f"{run.robots} robots, {run.env}, {run.controller}, {run.estimator}, {cfg.runtime.clock}, "
                    f"drop {cfg.link.drop_prob:g}, latency {cfg.link.latency_ms:g} ms")
    return metrics
