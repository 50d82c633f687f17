"""`fovguard keys`: a CA and one key and certificate per process of an N-robot run, and the router's config."""

from __future__ import annotations

import argparse
import json

from fovguard.common.config import MAX_ROBOTS, BusConfig, ConfigError

NAME = "keys"
HELP = "make a CA and one key + certificate per process (sim, robot-0..N-1, launcher, router) for a secure run"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", type=int, required=True, help=f"robots of the run, leader included (1..{MAX_ROBOTS})")
    p.add_argument("--out", required=True, help="directory of the keys (created 0700; private keys 0600)")
    p.add_argument("--force", action="store_true", help="replace the keys already in --out")
    p.add_argument("--days", type=int, default=365, help="validity of the CA and the certificates (default 365)")
    p.add_argument("--run", default="default", help="run name the router's config (router.json5) is for")
    p.add_argument("--router-keys-at", metavar="DIR", help="where the router will find this directory "
                   "(e.g. /keys in a container; default: --out)")
    p.add_argument("--truth-to-robots", action="store_true",
                   help="the router passes ground truth to the robots (oracle estimators)")


def run(args: argparse.Namespace) -> int:
    from fovguard.deploy.keys import make_keys, write_router_config

    if not 1 <= args.robots <= MAX_ROBOTS:
        raise ConfigError(f"--robots must be in 1..{MAX_ROBOTS}, got {args.robots}")
    try:
        BusConfig(run=args.run)
    except ValueError:
        raise ConfigError(f"--run {args.run!r}: expected 1-64 letters, digits, '_' or '-'") from None
    files = make_keys(args.out, args.robots, force=args.force, days=args.days)
    try:
        router = write_router_config(args.out, args.robots, args.run, args.router_keys_at, args.truth_to_robots)
    except ConfigError as err:
        raise ConfigError(str(err)) from None
    print(json.dumps({"out": args.out, "files": len(files) + 1, "router_config": str(router)}))
    return 0
