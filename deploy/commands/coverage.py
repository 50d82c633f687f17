"""`fovguard coverage`: each bin's empirical coverage of conformal calibrations on held-out rendered drives."""

from __future__ import annotations

import argparse
import json
import time

from fovguard.common.calibration import SCENES, CalibrationError, load_checked
from fovguard.common.config import WORLDS, ConfigError, load_config
from fovguard.deploy.experiments.arguments import DRIVES, TEST_SEED, add_drive_arguments, add_executor_arguments
from fovguard.deploy.outputs import out_dir

NAME = "coverage"
HELP = ("render test drives (seeds the calibrations never used) and measure each bin's coverage of every "
        "calibration given, per world and scene of the chain: DIR/coverage.json and coverage.png")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, help="the model file the calibrations were made for")
    p.add_argument("--calibration", action="append", required=True, metavar="PATH",
                   help="calibration from `fovguard calibrate` (repeatable: each is judged on the same drives, "
                   "side by side)")
    add_drive_arguments(p, WORLDS, "world of the test drives", DRIVES, TEST_SEED,
                        "refused where a calibration used them")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--config", help="TOML config the calibrations were made with (defaults when omitted)")
    add_executor_arguments(p)


def run(args: argparse.Namespace) -> int:
    if args.drives < 1 or args.frames < 2 or args.seed < 0:
        raise ConfigError("--drives must be >= 1, --frames >= 2 and --seed >= 0")
    cfg = load_config(args.config)
    envs = list(dict.fromkeys(args.env or ["oval"]))
    seeds = tuple(range(args.seed, args.seed + args.drives))
    cals = {path: load_checked(path, cfg, args.model) for path in dict.fromkeys(args.calibration)}
    for path, cal in cals.items():
        for env in envs:
            try:
                cal.check_disjoint(env, seeds)
            except CalibrationError as err:
                raise ConfigError(f"{path}: {err}") from None
    out = out_dir(args.out)
    from fovguard.deploy.experiments.calibrate import render_scores  # torch, pybullet: after the checks
    from fovguard.deploy.experiments.coverage import bin_coverage, coverage_lines, judge, plot_coverage
    from fovguard.deploy.experiments.executor import make_executor

    t0 = time.monotonic()
    executor = make_executor(args.address, args.workers)
    try:
        scores = render_scores(args.model, envs, seeds, args.frames, cfg, executor=executor)
    finally:
        executor.close()
    panels = []
    for path, cal in cals.items():
        label = " + ".join(d.env for d in cal.chain.data) + f", alpha {cal.alpha:g}"
        for env in envs:
            for scene in SCENES:
                sc = scores[scene][env]
                rows = bin_coverage(cal, scene, sc)
                panels.append({"calibration": path, "calibration_label": label, "alpha": cal.alpha, "env": env,
                               "scene": scene, "test_scores": int(len(sc["L"])),
                               "hidden_frames": int(sum(sc["hidden"])), **judge(rows, cal.alpha), "bins": rows})
                print("\n".join(coverage_lines(path, env, scene, cal, rows)))
    plot_coverage(panels, out / "coverage.png")
    doc = {"model": args.model, "test_drives": {"envs": envs, "seeds": list(seeds), "frames_per_drive": args.frames},
           "wall_s": round(time.monotonic() - t0, 1), "panels": panels}
    (out / "coverage.json").write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {out / 'coverage.json'}, {out / 'coverage.png'} ({doc['wall_s']:.0f} s)")
    return 0
