"""`fovguard eval`: score a bearing model on a labelled dataset."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import get_args

from fovguard.common.config import ConfigError, MlpPrecision, load_config
from fovguard.deploy.outputs import out_file

NAME = "eval"
HELP = "score a bearing model on a dataset (accuracy, within-one, bearing MAE, not-in-view P/R)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, help="model file from `fovguard train`")
    p.add_argument("--data", required=True, help="dataset directory (common/shards format)")
    p.add_argument("--json", action="store_true", help="print the scores as one JSON object")
    p.add_argument("--precision", choices=get_args(MlpPrecision), default=None,
                   help="inference precision to score (default: perception.mlp_precision, what the robot runs)")
    p.add_argument("--limit", type=int, default=None, help="score at most this many images")
    p.add_argument("--bound", action="store_true",
                   help="also score the classifier that takes the bearing of the centroid of the leader's true "
                        "mask (the images re-rendered from the dataset's seeds): a ceiling for image-only "
                        "classifiers; JSON key silhouette_bound")
    p.add_argument("--config", help="TOML config the dataset was made with, for --bound (defaults when omitted)")
    p.add_argument("--plot", default=None, metavar="PNG", help="draw the in-view accuracy by distance (and the bound)")


def _print(title: str, r: dict) -> None:
    print(title)
    print(f"  exact-class accuracy  {100 * r['accuracy']:.2f} %")
    print(f"  within one class      {100 * r['within_one']:.2f} %")
    print(f"  bearing MAE           {r['mae_deg']:.3f} deg over {r['mae_n']} in-view images"
          f" (perfect classifier: {r['mae_floor_deg']:.3f} deg)")
    print(f"  not-in-view precision {100 * r['not_in_view_precision']:.2f} %, "
          f"recall {100 * r['not_in_view_recall']:.2f} % ({r['not_in_view_n']} images)")
    mae = r.get("mae_by_distance_deg", {})
    print("  by distance           " + "  ".join(f"{band:>7} m" for band in r["accuracy_by_distance"]))
    print("    accuracy            " + "  ".join(f"{100 * acc:7.1f} %" for acc in r["accuracy_by_distance"].values()))
    print("    bearing MAE         " + "  ".join(f"{mae[band]:5.2f} deg" if band in mae else " " * 9
                                                for band in r["accuracy_by_distance"]))


def run(args: argparse.Namespace) -> int:
    if args.limit is not None and args.limit < 1:
        raise ConfigError("--limit must be at least 1")
    if args.plot is not None:
        out_file(args.plot, "--plot")
        if not Path(args.plot).parent.is_dir():
            raise ConfigError(f"--plot: no directory {Path(args.plot).parent}")
    from fovguard.deploy.experiments.evaluate import (  # torch: after the checks
        evaluate,
        plot_by_distance,
        silhouette_bound,
    )

    try:
        result = evaluate(args.model, args.data, precision=args.precision, limit=args.limit)
        if args.bound:
            result["silhouette_bound"] = silhouette_bound(args.data, load_config(args.config), limit=args.limit,
                                                          progress=not args.json)
    except (FileNotFoundError, ValueError) as err:
        raise ConfigError(str(err)) from None
    if args.plot is not None:
        plot_by_distance(result, Path(args.plot), title=f"{Path(args.model).name} on {Path(args.data).name}")
    if args.json:
        print(json.dumps(result))
        return 0
    _print(f"{result['env']} test set, n = {result['n']} ({result['precision']} model)", result)
    if args.bound:
        _print("the true mask's centroid (ceiling of an image-only classifier)", result["silhouette_bound"])
    return 0
