"""`fovguard falsify`: search a scenario space for runs where a follower loses its leader, strategies side by side."""

from __future__ import annotations

import argparse
from pathlib import Path

from fovguard.common.config import ConfigError
from fovguard.deploy.experiments.arguments import add_executor_arguments

NAME = "falsify"
HELP = ("search a scenario space for the lowest robustness (the smallest true barrier over a run: < 0, the "
        "leader left the view), an optimiser against uniform sampling at the same budget, for each controller: "
        "DIR/summary.json, trials.json, robustness.png, failures.png and the worst cases in DIR/cases")
FIDELITIES = ("kinematic", "rendered")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--space", metavar="SPACE.toml", help="scenario space (default: the package's default space)")
    p.add_argument("--budget", type=int, default=64, help="trials per strategy and controller")
    p.add_argument("--out", help="output directory")
    p.add_argument("--fidelity", choices=FIDELITIES, default="kinematic",
                   help="kinematic: the kinematic chain with the calibration's perception-error model (seconds a "
                   "trial); rendered: lockstep launches with the learned estimator (minutes a trial)")
    p.add_argument("--calibration", metavar="PATH", help="calibration from `fovguard calibrate`: the kinematic "
                   "error model and the conformal margins")
    p.add_argument("--model", default="models/oval.pt", help="bearing MLP of the rendered fidelity")
    p.add_argument("--confirm", type=int, default=0, metavar="K",
                   help="run the K worst cases of each controller again rendered (after a kinematic campaign)")
    p.add_argument("--seed", type=int, help="the campaign's seed in place of the space's [search] seed")
    p.add_argument("--replay", metavar="CASE_DIR", help="replay one case folder (DIR/cases/NAME) and compare its "
                   "outcome with the recorded one (exit 1 when it differs)")
    add_executor_arguments(p)


def run(args: argparse.Namespace) -> int:
    if args.replay:
        return replay(Path(args.replay))
    if args.out is None:
        raise ConfigError("--out DIR is required (or --replay CASE_DIR)")
    if args.budget < 1 or args.confirm < 0:
        raise ConfigError("--budget must be >= 1 and --confirm >= 0")
    from fovguard.deploy.experiments.falsify.campaign import Campaign, check_campaign
    from fovguard.deploy.experiments.falsify.space import load_space
    from fovguard.deploy.outputs import out_dir

    space, text, name = load_space(args.space)
    if args.seed is not None:
        if not 0 <= args.seed < 2**31:
            raise ConfigError(f"--seed must be in [0, 2^31), got {args.seed}")
        space = space.model_copy(update={"search": space.search.model_copy(update={"seed": args.seed})})
    rendered = args.fidelity == "rendered" or args.confirm > 0
    c = Campaign(space, text, name, args.budget, args.fidelity, args.calibration, args.model if rendered else None,
                 args.confirm)
    check_campaign(c)
    out = out_dir(args.out)
    from fovguard.deploy.experiments.executor import make_executor
    from fovguard.deploy.experiments.falsify.campaign import run_campaign

    executor = make_executor(args.address, args.workers)
    try:
        summary = run_campaign(c, executor, out)
    finally:
        executor.close()
    for cell in summary["strategies"]:
        low = cell["lowest_rho_m"]
        print(f"{cell['controller']:8s} {cell['strategy']:8s} {cell['trials']} trials: lowest robustness "
              f"{'n/a' if low is None else f'{low:.4f} m'} ({cell['lowest_barrier']}), "
              f"{cell['violating_trials']} with the leader out of view ({cell['violating_while_following']} of them "
              "lost while following, not after a stop)")
    for ctl in space.search.controllers:
        w = next((w for w in summary["worst"] if w["controller"] == ctl), None)
        if w is not None:
            print(f"worst {ctl}: {w['name']}, robustness {w['rho_m']:.4f} m; replay: "
                  f"fovguard falsify --replay {out / w['case']}")
    print(f"wrote {out / 'summary.json'}, {out / 'robustness.png'}, {out / 'failures.png'}, {out / 'cases'}")
    return 0


def replay(case: Path) -> int:
    from fovguard.deploy.experiments.falsify.campaign import replay as replay_case

    recorded, now = replay_case(case)
    same = all(_same(recorded[k], now[k]) for k in recorded)
    for k in recorded:
        print(f"{k:16s} recorded {recorded[k]!s:24s} now {now[k]!s}")
    print(f"{case}: {'the recorded outcome' if same else 'a DIFFERENT outcome'}"
          f" (robustness {now['rho_m']} m{', the leader left the view' if (now['rho_m'] or 0) < 0 else ''})")
    return 0 if same else 1


def _same(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return abs(a - b) <= 1e-9 * max(1.0, abs(a))
    return a == b
