"""Configuration of the runtime's processes: the arguments `fovguard sim`, `agent` and `launch`
share (--config TOML, --set key=value, bus endpoints, keys), resolved into one FovguardConfig,
and the run's resolved config as the TOML file its child processes read."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from common.config import ConfigError, FovguardConfig, dump_config, load_config

RUN_CONFIG = "config.toml"  # the resolved config in a run's output directory


def add_config_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="TOML configuration file (defaults: the paper's values)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config value, e.g. --set link.drop_prob=0.2 (repeatable; JSON values)")
    env = os.environ.get
    p.add_argument("--run", default=env("FOVGUARD_RUN"),
                   help="run name: the key prefix fovguard/<run>/ and the Rerun recording id (env FOVGUARD_RUN)")
    p.add_argument("--mode", choices=("hub", "client"), default=env("FOVGUARD_MODE"),
                   help="hub: the simulator routes and the others connect to it; client: everybody connects to a "
                   "Zenoh router (env FOVGUARD_MODE)")
    p.add_argument("--listen", action="append", default=_env_list("FOVGUARD_LISTEN"), metavar="ENDPOINT",
                   help="the simulator's endpoint in hub mode, e.g. tcp/0.0.0.0:7447 (repeatable; env "
                   "FOVGUARD_LISTEN, comma-separated)")
    p.add_argument("--connect", action="append", default=_env_list("FOVGUARD_CONNECT"), metavar="ENDPOINT",
                   help="e.g. tcp/10.0.0.1:7447 (repeatable; env FOVGUARD_CONNECT, comma-separated)")
    p.add_argument("--rerun", metavar="URL_OR_RRD",
                   help="stream to a Rerun viewer (rerun+http://...) or save to a .rrd")
    p.add_argument("--keys", default=env("FOVGUARD_KEYS"), metavar="DIR",
                   help="identities made by `fovguard keys`: mutual TLS and access control (env FOVGUARD_KEYS)")
    p.add_argument("--insecure", action="store_true",
                   help="plain TCP without identities or access control: anyone reaching an endpoint may publish")


def add_calibration_argument(p: argparse.ArgumentParser) -> None:
    """--calibration PATH: the conformal margins of `fovguard calibrate` (sets cbf.margin and cbf.calibration)."""
    p.add_argument("--calibration", metavar="PATH",
                   help="calibration file from `fovguard calibrate`: the filter's margins become its conformal "
                   "quantiles (cbf.margin = conformal), refused unless made for the model in use")


def add_experiment_arguments(p: argparse.ArgumentParser, out_help: str, quick_help: str, sets: str) -> None:
    """The options of a command that runs lockstep experiments into a directory (report, margins):
    --out, --model, --quick, --reuse and --config (`sets`: what the experiment itself sets)."""
    p.add_argument("--out", required=True, help=out_help)
    p.add_argument("--model", default="models/oval.pt", help="bearing MLP trained on the oval track")
    p.add_argument("--quick", action="store_true", help=quick_help)
    p.add_argument("--reuse", action="store_true", help="reuse runs already complete in DIR/runs")
    p.add_argument("--config", help=f"TOML overriding the defaults (the experiment sets {sets})")


# Many short drives rather than a few long ones: a drive's frames are correlated (filter, tracker, the scenery
# behind the leader, the robot ahead), so conformal coverage depends on how many drives there are; 120 drives
# left bins 8 points off (docs/design.md). 1,200 drives of one world, in each of its two scenes, take about
# half an hour on 2 cores.
DRIVES = 1200
DRIVE_FRAMES = 150
CALIBRATION_SEED = 1000  # calibrate's drives: seeds CALIBRATION_SEED .. + drives - 1
TEST_SEED = 5000  # coverage's test drives, past the default calibration's seeds


def add_drive_arguments(p: argparse.ArgumentParser, envs: tuple[str, ...], env_help: str, drives: int, seed: int,
                        seed_rule: str) -> None:
    """The rendered drives of calibrate and coverage: --env (repeatable), --drives, --frames, --seed."""
    p.add_argument("--env", action="append", choices=envs, default=None, help=f"{env_help} (repeatable; default oval)")
    p.add_argument("--drives", type=int, default=drives, help="drives per world and scene of the chain (head, chain)")
    p.add_argument("--frames", type=int, default=DRIVE_FRAMES, help="frames per drive (30 per second)")
    p.add_argument("--seed", type=int, default=seed, help=f"drives use seeds SEED .. SEED+DRIVES-1 ({seed_rule})")


def calibration_overrides(path: str | None) -> dict:
    """The config overrides of --calibration PATH (none without it)."""
    return {"cbf.margin": "conformal", "cbf.calibration": path} if path else {}


def _env_list(name: str) -> list[str]:
    return [x.strip() for x in os.environ.get(name, "").split(",") if x.strip()]


def parse_sets(items: list[str]) -> dict:
    """--set KEY=VALUE pairs as nested overrides; VALUE is JSON when it parses, else a string."""
    out = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set expects KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = json.loads(raw)
        except json.JSONDecodeError:
            out[key.strip()] = raw
    return out


def config_from_args(args: argparse.Namespace, extra: dict | None = None) -> FovguardConfig:
    """Config file, then --set, then the command's own options (extra), then bus options."""
    overrides = parse_sets(args.set)
    overrides.update(extra or {})
    if args.run:
        overrides["bus.run"] = args.run
    if args.mode:
        overrides["bus.mode"] = args.mode
    if args.listen:
        overrides["bus.listen"] = list(args.listen)
    if args.connect:
        overrides["bus.connect"] = list(args.connect)
    if args.keys:
        overrides["security.keys"] = args.keys
    if args.insecure:
        overrides["security.insecure"] = True
    return load_config(args.config, overrides)


def write_run_config(cfg: FovguardConfig, out: Path) -> Path:
    """The run's one resolved config, written as out/config.toml for its children."""
    path = out / RUN_CONFIG
    path.write_text(dump_config(cfg))
    return path
