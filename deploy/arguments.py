"""The arguments the commands share, resolved into one FovguardConfig: --config TOML, --set key=value,
the run's own options (each a shortcut for a `run.*` key: --robots, --env, ...), the bus endpoints and
keys; and the run's resolved config as the TOML file (DIR/config.toml) its processes read."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from fovguard.common.config import (
    MAX_ROBOTS,
    WORLDS,
    ConfigError,
    FovguardConfig,
    RunConfig,
    dump_config,
    get_args,
    load_config,
)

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


RUN_FLAGS: dict[str, str] = {}  # run.<key> -> the option that sets it (add_run_arguments)


def _run_default(key: str) -> str:
    """The default of run.<key>, as --help shows it."""
    default = RunConfig.model_fields[key].default
    return "the stage schedule's length" if default is None else str(default)


def add_run_arguments(p: argparse.ArgumentParser, only: tuple[str, ...] | None = None) -> None:
    """The run's options, each setting its `run.*` key (or runtime.clock) over the config file; `only` picks some."""
    fields = RunConfig.model_fields
    opts = {
        "robots": (["--robots"], dict(type=int, metavar="N",
                                      help=f"chain length, leader included (2..{MAX_ROBOTS}; run.robots)")),
        "env": (["--env"], dict(choices=WORLDS, help="world (run.env)")),
        "controller": (["--controller"], dict(choices=get_args(fields["controller"].annotation),
                                              help="cbf: with the safety filter; baseline: without (run.controller)")),
        "estimator": (["--estimator"], dict(choices=get_args(fields["estimator"].annotation),
                                            help="learned: camera only; oracle: ground truth (run.estimator)")),
        "model": (["--model"], dict(metavar="PATH", help="bearing MLP of the learned estimator (run.model)")),
        "duration_s": (["--duration"], dict(type=float, metavar="S", help="simulated seconds (run.duration_s)")),
        "camera_seed": (["--camera-seed"], dict(type=int, metavar="K",
                                                help="seed of the simulator's camera noise (run.camera_seed)")),
    }
    for key, (flags, kw) in opts.items():
        if only is None or key in only:
            p.add_argument(*flags, dest=f"run_{key}", default=None,
                           **{**kw, "help": f"{kw['help']}; default {_run_default(key)}"})
            RUN_FLAGS[f"run.{key}"] = flags[0]
    if only is None or "lockstep" in only:
        p.add_argument("--lockstep", action="store_true",
                       help="each camera tick waits for every robot's command: reproducible (runtime.clock)")


def run_overrides(args: argparse.Namespace) -> dict:
    """The config overrides of the run's options given on the command line (add_run_arguments)."""
    out = {f"run.{key[4:]}": v for key, v in vars(args).items() if key.startswith("run_") and v is not None}
    if getattr(args, "lockstep", False):
        out["runtime.clock"] = "lockstep"
    return out


def add_calibration_argument(p: argparse.ArgumentParser) -> None:
    """--calibration PATH: the conformal margins of `fovguard calibrate` (sets cbf.margin and cbf.calibration)."""
    p.add_argument("--calibration", metavar="PATH",
                   help="calibration file from `fovguard calibrate`: the filter's margins become its conformal "
                   "quantiles (cbf.margin = conformal), refused unless made for the model in use")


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


def resolve_config(args: argparse.Namespace, extra: dict | None = None) -> FovguardConfig:
    """Config file, then --set, then the run's options and --calibration, then the command's own (extra); an
    error in a value an option gave names the option."""
    overrides = parse_sets(getattr(args, "set", []))
    overrides.update(run_overrides(args))
    overrides.update(calibration_overrides(getattr(args, "calibration", None)))
    overrides.update(extra or {})
    try:
        return load_config(getattr(args, "config", None), overrides)
    except ConfigError as err:
        key = next((k for k in run_overrides(args) if str(err).startswith(f"invalid config: {k}:")), None)
        if key is None:
            raise
        raise ConfigError(str(err).replace(f"invalid config: {key}:", f"{RUN_FLAGS[key]} ({key}):", 1)) from None


def config_from_args(args: argparse.Namespace, extra: dict | None = None) -> FovguardConfig:
    """resolve_config with the process options (add_config_arguments): bus endpoints, run name, keys."""
    overrides = dict(extra or {})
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
    return resolve_config(args, overrides)


def write_run_config(cfg: FovguardConfig, out: Path) -> Path:
    """The run's one resolved config, written as out/config.toml for its children."""
    path = out / RUN_CONFIG
    path.write_text(dump_config(cfg))
    return path
