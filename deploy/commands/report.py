"""`fovguard report`: reproduce the paper's experiments end to end and write DIR/report.md."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "report"
HELP = "run the paper's experiments through `fovguard launch` (lockstep) and write DIR/report.md with figures"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--model", default="models/oval.pt", help="bearing MLP trained on the oval track")
    p.add_argument("--quick", action="store_true", help="short stages and reduced grids (for CI)")
    p.add_argument("--reuse", action="store_true", help="reuse runs already complete in DIR/runs")
    p.add_argument("--config", help="TOML overriding the defaults (the report sets the stage lengths)")


def run(args: argparse.Namespace) -> int:
    from deploy.report import make_report

    path = make_report(Path(args.out), Path(args.model), args.quick, args.reuse, args.config)
    print(f"wrote {path}")
    return 0
