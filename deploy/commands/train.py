"""`fovguard train`: train the bearing MLP on a dataset and keep the best checkpoint."""

from __future__ import annotations

import argparse
import json

from fovguard.common.config import ConfigError
from fovguard.deploy.outputs import out_file

NAME = "train"
HELP = "train the bearing MLP on a dataset made with `fovguard dataset`"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="dataset directory (common/shards format)")
    p.add_argument("--out", required=True, help="model file to write, e.g. models/oval.pt")
    p.add_argument("--epochs", type=int, default=13)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch-size", type=int, default=128)
    p.add_argument("--lr", type=float, default=1e-3, help="peak learning rate (one-cycle)")
    p.add_argument("--threads", type=int, default=2, help="torch threads while training")
    p.add_argument("--limit", type=int, default=None, help="use at most this many images")
    p.add_argument("--init", default=None, help="fine-tune: start from this model file's weights")
    p.add_argument("--label-sigma", type=float, default=0.5,
                   help="soft targets: Gaussian of this many class widths around the true bearing (0 = one-hot)")


def run(args: argparse.Namespace) -> int:
    if args.epochs < 1 or args.batch_size < 1 or args.threads < 1 or not args.lr > 0:
        raise ConfigError("--epochs, --batch-size and --threads must be >= 1 and --lr > 0")
    if not args.label_sigma >= 0:
        raise ConfigError("--label-sigma must be >= 0")
    if args.limit is not None and args.limit < 2:
        raise ConfigError("--limit must be at least 2")
    out_file(args.out)  # before minutes of training, not at the first checkpoint
    from fovguard.agents.perception.train import TrainOptions, train  # torch: after the checks

    opts = TrainOptions(epochs=args.epochs, seed=args.seed, batch_size=args.batch_size, lr=args.lr,
                        threads=args.threads, limit=args.limit, init=args.init,
                        label_sigma=args.label_sigma)
    try:
        summary = train(args.data, args.out, opts)
    except (FileNotFoundError, ValueError) as err:
        raise ConfigError(str(err)) from None
    summary.pop("history")
    print(json.dumps(summary))
    return 0
