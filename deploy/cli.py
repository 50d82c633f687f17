"""The `fovguard` command line: one subcommand per module in deploy/commands.

Each command module defines NAME, HELP, add_arguments(parser) and run(args) -> int. Bad input
ends in one line on stderr and exit status 2; the command's own failure in exit status 1.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

import fovguard.deploy.commands
from fovguard.common.config import ConfigError
from fovguard.deploy.processes import RunFailed

__all__ = ["build_parser", "main"]


def _commands():
    for info in sorted(pkgutil.iter_modules(fovguard.deploy.commands.__path__), key=lambda m: m.name):
        if not info.name.startswith("_"):
            yield importlib.import_module(f"fovguard.deploy.commands.{info.name}")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse prints usage too)
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="fovguard", description="Perception-aware safe leader-follower formations.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for mod in _commands():
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except ConfigError as err:
        print(f"fovguard {args.command}: {err}", file=sys.stderr)
        return 2
    except RunFailed as err:
        print(f"fovguard {args.command}: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"fovguard {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
