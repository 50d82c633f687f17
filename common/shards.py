"""On-disk format of labelled image datasets: uint8 shards plus one metadata JSON.

DIR/meta.json                {"format": 1, "env", "split", "seed", "image_size", "n",
                              "camera": {...}, "classes": {...}, "counts": [per class], "shards": [...]}
DIR/shard-00000.npz          images (k, S, S, 3) uint8, labels (k,) uint8, and float32 ground
                             truth per image: phi [rad], L [m], alpha [rad] (NaN where undefined)

Shards are written as each batch finishes, so a long generation never holds the whole set;
`load` fills one preallocated array shard by shard, so RAM holds one copy of the images.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FORMAT = 1
SPLITS = ("train", "test")
_FIELDS = ("phi", "L", "alpha")


@dataclass
class Dataset:
    images: np.ndarray  # (n, S, S, 3) uint8, RGB
    labels: np.ndarray  # (n,) int64 class indices
    phi: np.ndarray  # (n,) float32 [rad]
    L: np.ndarray  # (n,) float32 [m]
    alpha: np.ndarray  # (n,) float32 [rad]
    meta: dict

    def __len__(self) -> int:
        return len(self.labels)


def shard_name(index: int) -> str:
    return f"shard-{index:05d}.npz"


def write_shard(out: Path, index: int, images: np.ndarray, labels: np.ndarray, **truth: np.ndarray) -> str:
    """Write one shard; returns its file name. truth holds phi, L and alpha arrays."""
    if images.dtype != np.uint8 or images.ndim != 4 or images.shape[3] != 3:
        raise ValueError(f"images must be (k, S, S, 3) uint8, got {images.shape} {images.dtype}")
    if len(labels) != len(images) or any(len(truth[f]) != len(images) for f in _FIELDS):
        raise ValueError("images, labels and ground truth must have the same length")
    name = shard_name(index)
    np.savez(
        out / name,
        images=images,
        labels=np.asarray(labels, np.uint8),
        **{f: np.asarray(truth[f], np.float32) for f in _FIELDS},
    )
    return name


def write_meta(out: Path, meta: dict) -> None:
    (out / "meta.json").write_text(json.dumps({"format": FORMAT, **meta}, indent=2))


def read_meta(path: str | Path) -> dict:
    p = Path(path) / "meta.json"
    if not p.is_file():
        raise FileNotFoundError(f"no dataset at {path}: {p} is missing (make one with `fovguard dataset`)")
    meta = json.loads(p.read_text())
    if meta.get("format") != FORMAT:
        raise ValueError(f"dataset {path} has format {meta.get('format')!r}, expected {FORMAT}")
    return meta


def load(path: str | Path, limit: int | None = None) -> Dataset:
    """Load a dataset into one preallocated array (at most `limit` images)."""
    root = Path(path)
    meta = read_meta(root)
    n = int(meta["n"]) if limit is None else min(int(meta["n"]), limit)
    s = int(meta["image_size"])
    images = np.empty((n, s, s, 3), np.uint8)
    labels = np.empty(n, np.int64)
    truth = {f: np.empty(n, np.float32) for f in _FIELDS}
    i = 0
    for name in meta["shards"]:
        if i >= n:
            break
        with np.load(root / name) as z:
            k = min(len(z["labels"]), n - i)
            images[i : i + k] = z["images"][:k]
            labels[i : i + k] = z["labels"][:k]
            for f in _FIELDS:
                truth[f][i : i + k] = z[f][:k]
        i += k
    if i != n:
        raise ValueError(f"dataset {path} is truncated: meta.json says {n} images, shards hold {i}")
    return Dataset(images=images, labels=labels, meta=meta, **truth)
