"""`fovguard kinematic`: the in-process kinematic chain, CBF and/or baseline, metrics and plots."""

from __future__ import annotations

import argparse
import json

from fovguard.deploy.arguments import add_calibration_argument, add_run_arguments, resolve_config
from fovguard.deploy.outputs import out_dir

NAME = "kinematic"
HELP = "run the kinematic chain (no rendering) through the stage schedule; writes metrics.json and pairs.png"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_run_arguments(p, only=("robots", "controller", "duration_s"))
    p.add_argument("--compare", action="store_true", help="run both controllers and overlay them")
    p.add_argument("--config", help="TOML file overriding the paper's defaults")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config value, e.g. --set link.drop_prob=0.2 (repeatable; JSON values)")
    p.add_argument("--drop", type=float, help="leader-state drop probability [0, 1]")
    p.add_argument("--latency-ms", type=float, help="leader-state latency [ms]")
    p.add_argument("--noise-L", type=float, help="std of the noise on measured L [m]")
    p.add_argument("--noise-phi", type=float, help="std of the noise on measured phi [rad]")
    p.add_argument("--out", required=True, help="output directory")
    add_calibration_argument(p)


def run(args: argparse.Namespace) -> int:
    overrides = {
        key: val for key, val in (
            ("link.drop_prob", args.drop), ("link.latency_ms", args.latency_ms),
            ("estimator.noise_L_std_m", args.noise_L), ("estimator.noise_phi_std_rad", args.noise_phi),
        ) if val is not None
    }
    cfg = resolve_config(args, {**overrides, "run.estimator": "oracle"})
    robots, controller = cfg.run.robots, cfg.run.controller
    from fovguard.agents.control.margin import load_margin  # the chain, metrics and plots: after the checks
    from fovguard.deploy.experiments.kinematic import run_chain
    from fovguard.sim.metrics import compute_metrics
    from fovguard.sim.plots import plot_pairs

    margins = [load_margin(cfg, None, i - 1) for i in range(1, robots)]  # the noisy oracle: no model to match
    out = out_dir(args.out)
    kinds = ("cbf", "baseline") if args.compare else (controller,)
    runs, metrics = {}, {}
    for kind in kinds:
        log = run_chain(cfg, robots, kind, duration_s=cfg.duration_s, margins=margins)
        runs[kind] = log.arrays()
        metrics[kind] = compute_metrics(runs[kind], cfg, kind, "oracle", robots, links=log.links)
    doc = metrics if args.compare else metrics[controller]
    (out / "metrics.json").write_text(json.dumps(doc, indent=2))
    title = f"kinematic chain, {robots} robots" + (": CBF vs baseline" if args.compare else f": {controller}")
    plot_pairs(runs, cfg, out / "pairs.png", title=title)
    for kind, m in metrics.items():
        viol = [p["fov_violation_steps"] for p in m["pairs"]]
        print(f"{kind}: FOV violation steps per pair {viol}")
    print(f"wrote {out / 'metrics.json'} and {out / 'pairs.png'}")
    return 0
