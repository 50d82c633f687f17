"""The options the experiments' commands share: a directory of lockstep runs (report, margins) and the rendered
drives of calibrate and coverage, with the drives' defaults."""

from __future__ import annotations

import argparse

# Many short drives rather than a few long ones: a drive's frames are correlated (filter, tracker, the scenery
# behind the leader, the robot ahead), so conformal coverage depends on how many drives there are; 120 drives
# left bins 8 points off (docs/design.md). 1,200 drives of one world, in each of its two scenes, take about
# half an hour on 2 cores.
DRIVES = 1200
DRIVE_FRAMES = 150
CALIBRATION_SEED = 1000  # calibrate's drives: seeds CALIBRATION_SEED .. + drives - 1
TEST_SEED = 5000  # coverage's test drives, past the default calibration's seeds


def add_experiment_arguments(p: argparse.ArgumentParser, out_help: str, quick_help: str, sets: str) -> None:
    """The options of a command that runs lockstep experiments into a directory (report, margins):
    --out, --model, --quick, --reuse and --config (`sets`: what the experiment itself sets)."""
    p.add_argument("--out", required=True, help=out_help)
    p.add_argument("--model", default="models/oval.pt", help="bearing MLP trained on the oval track")
    p.add_argument("--quick", action="store_true", help=quick_help)
    p.add_argument("--reuse", action="store_true", help="reuse runs already complete in DIR/runs")
    p.add_argument("--config", help=f"TOML overriding the defaults (the experiment sets {sets})")
    add_executor_arguments(p)


def add_drive_arguments(p: argparse.ArgumentParser, envs: tuple[str, ...], env_help: str, drives: int, seed: int,
                        seed_rule: str) -> None:
    """The rendered drives of calibrate and coverage: --env (repeatable), --drives, --frames, --seed."""
    p.add_argument("--env", action="append", choices=envs, default=None, help=f"{env_help} (repeatable; default oval)")
    p.add_argument("--drives", type=int, default=drives, help="drives per world and scene of the chain (head, chain)")
    p.add_argument("--frames", type=int, default=DRIVE_FRAMES, help="frames per drive (30 per second)")
    p.add_argument("--seed", type=int, default=seed, help=f"drives use seeds SEED .. SEED+DRIVES-1 ({seed_rule})")


def add_executor_arguments(p: argparse.ArgumentParser) -> None:
    """Where a campaign's tasks run (deploy/experiments/executor.py): --address of a Ray cluster, --workers."""
    p.add_argument("--address", metavar="HOST:PORT",
                   help="run the tasks on this Ray cluster (env RAY_ADDRESS; 'local' starts one here; needs "
                   "pip install 'fovguard[cluster]'); default: local processes")
    p.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: one per core)")
