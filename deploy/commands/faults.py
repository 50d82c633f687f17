"""`fovguard faults`: the fault campaign of the distributed runtime (network namespaces; root)."""

from __future__ import annotations

import argparse

NAME = "faults"
HELP = ("cut, restart and kill the processes of a 3-robot chain in network namespaces; write DIR/faults.json, "
        "faults.md and faults.png (needs root and iproute2)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--quick", action="store_true", help="one fault of each kind, shorter (about a minute)")


def run(args: argparse.Namespace) -> int:
    from fovguard.common.config import ConfigError
    from fovguard.deploy.experiments.faults.campaign import run_campaign
    from fovguard.deploy.netns import Hosts
    from fovguard.deploy.outputs import out_dir

    why = Hosts.available()
    if why:
        raise ConfigError(why)
    out = out_dir(args.out)
    run_campaign(out, args.quick, progress=lambda line: print(line, flush=True))
    print(f"wrote {out / 'faults.md'}, {out / 'faults.png'}")
    return 0
