"""`fovguard bench TARGET`: benchmarks that print JSON, one module per target in deploy/bench.

Each target module defines HELP, add_arguments(parser) and run(args) -> dict.
"""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil

import fovguard.deploy.experiments.bench

NAME = "bench"
HELP = "run a benchmark and print its JSON result"


def _targets() -> dict:
    return {
        m.name: importlib.import_module(f"fovguard.deploy.experiments.bench.{m.name}")
        for m in pkgutil.iter_modules(fovguard.deploy.experiments.bench.__path__)
        if not m.name.startswith("_")
    }


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="target", required=True, parser_class=type(p))
    for name, mod in sorted(_targets().items()):
        t = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(t)
        t.add_argument("--out", help="also write the JSON to this file")
        t.set_defaults(_bench=mod.run)


def run(args: argparse.Namespace) -> int:
    result = args._bench(args)
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text + "\n")
    return 0
