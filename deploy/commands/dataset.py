"""`fovguard dataset`: render a labelled 88x88 bearing dataset of one world into shards."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fovguard.common.config import WORLDS, ConfigError, load_config
from fovguard.common.shards import SPLITS
from fovguard.deploy.outputs import out_dir

NAME = "dataset"
HELP = "render labelled bearing images of a world (uint8 shards + meta.json)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--env", required=True, choices=WORLDS, help="world to render")
    p.add_argument("--n", type=int, required=True, help="number of images")
    p.add_argument("--split", required=True, choices=SPLITS)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--config", help="TOML config file (defaults when omitted)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    p.add_argument("--robot-ahead-share", type=float, default=None,
                   help="share of in-view targets rendered with a robot ahead of the leader, as in a chain "
                        "(default sim.dataset.AHEAD_SHARE: about half of the in-view images get one; "
                        "0: leader and follower only)")
    p.add_argument("--force", action="store_true", help="replace a dataset already in --out")


def write_preview(out: Path, meta: dict, cols: int = 8, rows: int = 4) -> Path:
    """PNG contact sheet of the first shard's images, each captioned with its label."""
    import cv2

    with np.load(out / meta["shards"][0]) as z:
        images, labels = z["images"][: cols * rows], z["labels"][: cols * rows]
    s, cap = images.shape[1] * 2, 16
    sheet = np.full((rows * (s + cap), cols * s, 3), 255, np.uint8)
    nv = meta["classes"]["not_in_view"]
    for k, (img, lab) in enumerate(zip(images, labels)):
        r, c = divmod(k, cols)
        y = r * (s + cap)
        sheet[y : y + s, c * s : (c + 1) * s] = cv2.resize(img, (s, s), interpolation=cv2.INTER_NEAREST)
        text = "not in view" if lab == nv else f"class {lab}"
        cv2.putText(sheet, text, (c * s + 4, y + s + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    path = out / "preview.png"
    cv2.imwrite(str(path), sheet[:, :, ::-1])
    return path


def run(args: argparse.Namespace) -> int:
    if args.n < 1:
        raise ConfigError(f"--n must be at least 1, got {args.n}")
    if args.seed < 0:
        raise ConfigError(f"--seed must be non-negative, got {args.seed}")
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {args.workers}")
    share = args.robot_ahead_share
    if share is not None and not 0.0 <= share <= 1.0:  # also refuses nan
        raise ConfigError(f"--robot-ahead-share must be in [0, 1], got {args.robot_ahead_share}")
    cfg = load_config(args.config)
    out = out_dir(args.out)
    old = sorted(out.glob("shard-*.npz")) + [f for f in (out / "meta.json", out / "preview.png") if f.exists()]
    if old and not args.force:
        raise ConfigError(f"{out} already holds a dataset ({len(old)} files); pass --force to replace it")
    from fovguard.sim.dataset import generate  # pybullet, which prints its banner on import: after the checks

    for f in old:
        f.unlink()
    meta = generate(args.env, args.n, args.split, args.seed, out, cfg, workers=args.workers, ahead_share=share)
    size_mb = sum(f.stat().st_size for f in out.glob("shard-*.npz")) / 1e6
    print(f"wrote {meta['n']} images ({args.env}/{args.split}, seed {args.seed}) to {out} in {meta['seconds']:.1f} s "
          f"({meta['n'] / meta['seconds']:.0f} img/s, {size_mb:.0f} MB); counts per class: {meta['counts']}; "
          f"not in view: {meta['not_in_view_reasons']}")
    print(f"preview: {write_preview(out, meta)}")
    return 0
