"""`fovguard eval`: score a bearing model on a labelled dataset."""

from __future__ import annotations

import argparse
import json
from typing import get_args

from common.config import MlpPrecision
from deploy.cli import UsageError

NAME = "eval"
HELP = "score a bearing model on a dataset (accuracy, within-one, bearing MAE, not-in-view P/R)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, help="model file from `fovguard train`")
    p.add_argument("--data", required=True, help="dataset directory (common/shards format)")
    p.add_argument("--json", action="store_true", help="print the scores as one JSON object")
    p.add_argument("--precision", choices=get_args(MlpPrecision), default=None,
                   help="inference precision to score (default: perception.mlp_precision, what the robot runs)")
    p.add_argument("--limit", type=int, default=None, help="score at most this many images")


def run(args: argparse.Namespace) -> int:
    from agents.perception.evaluate import evaluate

    try:
        result = evaluate(args.model, args.data, precision=args.precision, limit=args.limit)
    except (FileNotFoundError, ValueError) as err:
        raise UsageError(str(err)) from None
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"{result['env']} test set, n = {result['n']} ({result['precision']} model)")
    print(f"  exact-class accuracy  {100 * result['accuracy']:.2f} %")
    print(f"  within one class      {100 * result['within_one']:.2f} %")
    print(f"  bearing MAE           {result['mae_deg']:.3f} deg over {result['mae_n']} in-view images"
          f" (perfect classifier: {result['mae_floor_deg']:.3f} deg)")
    print(f"  not-in-view precision {100 * result['not_in_view_precision']:.2f} %, "
          f"recall {100 * result['not_in_view_recall']:.2f} % ({result['not_in_view_n']} images)")
    return 0
