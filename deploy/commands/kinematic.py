"""`fovguard kinematic`: the in-process kinematic chain, CBF and/or baseline, metrics and plots."""

from __future__ import annotations

import argparse
import json

from common.config import load_config
from common.messages import MAX_ROBOTS
from deploy.cli import UsageError
from deploy.errors import out_dir
from deploy.run_config import add_calibration_argument, calibration_overrides

NAME = "kinematic"
HELP = "run the kinematic chain (no rendering) through the stage schedule; writes metrics.json and pairs.png"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", type=int, default=3, help=f"robots in the chain, leader included (2..{MAX_ROBOTS})")
    p.add_argument("--controller", choices=("cbf", "baseline"), default="cbf")
    p.add_argument("--compare", action="store_true", help="run both controllers and overlay them")
    p.add_argument("--config", help="TOML file overriding the paper's defaults")
    p.add_argument("--drop", type=float, help="leader-state drop probability [0, 1]")
    p.add_argument("--latency-ms", type=float, help="leader-state latency [ms]")
    p.add_argument("--noise-L", type=float, help="std of the noise on measured L [m]")
    p.add_argument("--noise-phi", type=float, help="std of the noise on measured phi [rad]")
    p.add_argument("--out", required=True, help="output directory")
    add_calibration_argument(p)


def run(args: argparse.Namespace) -> int:
    if not 2 <= args.robots <= MAX_ROBOTS:
        raise UsageError(f"--robots must be in 2..{MAX_ROBOTS}, got {args.robots}")
    overrides = {
        key: val for key, val in (
            ("link.drop_prob", args.drop), ("link.latency_ms", args.latency_ms),
            ("estimator.noise_L_std_m", args.noise_L), ("estimator.noise_phi_std_rad", args.noise_phi),
        ) if val is not None
    }
    cfg = load_config(args.config, {**overrides, **calibration_overrides(args.calibration)})
    from agents.control.margin import load_margin  # the chain, metrics and plots: after the checks
    from deploy.kinematic import run_chain
    from sim.metrics import compute_metrics
    from sim.plots import plot_pairs

    margins = [load_margin(cfg, None, i - 1) for i in range(1, args.robots)]  # the noisy oracle: no model to match
    out = out_dir(args.out)
    kinds = ("cbf", "baseline") if args.compare else (args.controller,)
    runs, metrics = {}, {}
    for kind in kinds:
        log = run_chain(cfg, args.robots, kind, margins=margins)
        runs[kind] = log.arrays()
        metrics[kind] = compute_metrics(runs[kind], cfg, kind, "oracle", args.robots, links=log.links)
    doc = metrics if args.compare else metrics[args.controller]
    (out / "metrics.json").write_text(json.dumps(doc, indent=2))
    title = f"kinematic chain, {args.robots} robots" + (": CBF vs baseline" if args.compare else f": {args.controller}")
    plot_pairs(runs, cfg, out / "pairs.png", title=title)
    for kind, m in metrics.items():
        viol = [p["fov_violation_steps"] for p in m["pairs"]]
        print(f"{kind}: FOV violation steps per pair {viol}")
    print(f"wrote {out / 'metrics.json'} and {out / 'pairs.png'}")
    return 0
