"""`fovguard calibrate`: conformal quantiles of the learned estimator's errors on rendered drives."""

from __future__ import annotations

import argparse

from fovguard.common.calibration import SCENES
from fovguard.common.config import WORLDS, ConfigError, load_config
from fovguard.deploy.experiments.arguments import CALIBRATION_SEED, DRIVES, add_drive_arguments, add_executor_arguments
from fovguard.deploy.outputs import out_file

NAME = "calibrate"
HELP = ("conformal safety margins for a model: render drives with ground truth, score the filtered estimate "
        "per bin of range and bearing, write the quantiles (for --calibration)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, help="model file from `fovguard train`")
    add_drive_arguments(p, WORLDS, "world to drive in (the scores of all are pooled)", DRIVES, CALIBRATION_SEED,
                        "test drives must use others")
    p.add_argument("--alpha", type=float, default=0.05, help="miscoverage: each bin covers 1 - alpha of its errors")
    p.add_argument("--min-scores", type=int, default=50, help="a bin with fewer scores is pooled with a neighbour")
    p.add_argument("--out", required=True, help="calibration file to write, e.g. models/oval.cal.json")
    p.add_argument("--config", help="TOML config of the runs the calibration is for (defaults when omitted)")
    add_executor_arguments(p)


def run(args: argparse.Namespace) -> int:
    if args.drives < 1 or args.frames < 2 or args.seed < 0:
        raise ConfigError("--drives must be >= 1, --frames >= 2 and --seed >= 0")
    if not 0.0 < args.alpha < 1.0:
        raise ConfigError(f"--alpha must be in (0, 1), got {args.alpha}")
    cfg = load_config(args.config)
    out = out_file(args.out)
    from fovguard.deploy.experiments.calibrate import calibrate, summary_lines  # torch, pybullet: after the checks
    from fovguard.deploy.experiments.executor import make_executor

    envs = list(dict.fromkeys(args.env or ["oval"]))
    executor = make_executor(args.address, args.workers)
    try:
        cal = calibrate(args.model, envs, args.drives, args.seed, args.frames, args.alpha, args.min_scores, cfg,
                        executor=executor)
    finally:
        executor.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(cal.model_dump_json(indent=1) + "\n")
    tmp.replace(out)
    print("\n".join(summary_lines(cal)))
    scores = ", ".join(f"{sum(d.scores for d in cal.table(s).data)} {s}" for s in SCENES)
    last = args.seed + args.drives - 1
    print(f"wrote {out} ({scores} scores from {', '.join(envs)} drives, seeds {args.seed}..{last} in each scene)")
    return 0
