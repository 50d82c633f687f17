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

from fovguard.common.files import read_json

FORMAT = 1
SPLITS = ("train", "test")
_FIELDS = ("phi", "L", "alpha")
_DTYPES = {"images": np.dtype(np.uint8), "labels": np.dtype(np.uint8), **{f: np.dtype(np.float32) for f in _FIELDS}}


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
    if images.dtype != _DTYPES["images"] or images.ndim != 4 or images.shape[3] != 3:
        raise ValueError(f"images must be (k, S, S, 3) uint8, got {images.shape} {images.dtype}")
    if len(labels) != len(images) or any(len(truth[f]) != len(images) for f in _FIELDS):
        raise ValueError("images, labels and ground truth must have the same length")
    name = shard_name(index)
    np.savez(
        out / name,
        images=images,
        labels=np.asarray(labels, _DTYPES["labels"]),
        **{f: np.asarray(truth[f], _DTYPES[f]) for f in _FIELDS},
    )
    return name


def write_meta(out: Path, meta: dict) -> None:
    (out / "meta.json").write_text(json.dumps({"format": FORMAT, **meta}, indent=2))


def read_meta(path: str | Path) -> dict:
    """The metadata of the dataset at path; ValueError naming meta.json when it is not a dataset's."""
    root = Path(path)
    p = root / "meta.json"
    if root.exists() and not root.is_dir():
        raise FileNotFoundError(f"no dataset at {path}: it is not a directory")
    if not p.is_file():
        raise FileNotFoundError(f"no dataset at {path}: {p} is missing (make one with `fovguard dataset`)")
    meta = read_json(p, "", ValueError)
    if not isinstance(meta, dict):
        raise ValueError(f"{p} is not a JSON object")
    if meta.get("format") != FORMAT:
        raise ValueError(f"{p} has format {meta.get('format')!r}, expected {FORMAT}")
    n, size, names = meta.get("n"), meta.get("image_size"), meta.get("shards")
    if not all(isinstance(x, int) and not isinstance(x, bool) and x >= 1 for x in (n, size)):
        raise ValueError(f"{p}: n and image_size must be positive integers, got {n!r:.20} and {size!r:.20}")
    if not isinstance(names, list) or not all(isinstance(name, str) for name in names):
        raise ValueError(f"{p}: shards must be a list of file names, got {names!r:.60}")
    if not all(isinstance(meta.get(key), dict) for key in ("camera", "classes")):
        raise ValueError(f"{p}: camera and classes must be objects")
    return meta


def _read_shard(path: Path, size: int) -> dict[str, np.ndarray]:
    """The arrays of one shard, checked against write_shard's dtypes and the image size; ValueError naming it."""
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [key for key in _DTYPES if key not in z.files]
            arrays = {key: z[key] for key in _DTYPES if key not in missing}
    except Exception as err:  # numpy and zipfile raise many types for a truncated, corrupt or foreign file
        raise ValueError(f"dataset shard {path} is not a readable .npz file ({type(err).__name__})") from None
    if missing:
        raise ValueError(f"dataset shard {path} lacks the array(s) {', '.join(missing)}")
    k = arrays["labels"].shape[0] if arrays["labels"].ndim else 0
    for key, a in arrays.items():
        shape = (k, size, size, 3) if key == "images" else (k,)
        if a.shape != shape or a.dtype != _DTYPES[key]:
            raise ValueError(f"dataset shard {path}: {key} is {a.dtype} {a.shape}, expected {_DTYPES[key]} {shape}")
    return arrays


def load(path: str | Path, limit: int | None = None, *, max_label: int | None = None) -> Dataset:
    """Load a dataset into one preallocated array (at most `limit` images); ValueError naming the file
    (meta.json or a shard) that does not hold what meta.json says: with max_label (the not-in-view class,
    meta.json's classes.n), a shard holding a label above it."""
    root = Path(path)
    meta = read_meta(root)
    n = meta["n"] if limit is None else min(meta["n"], limit)
    s = meta["image_size"]
    try:
        images = np.empty((n, s, s, 3), np.uint8)
    except MemoryError:
        raise ValueError(f"{root / 'meta.json'}: {n} images of {s}x{s} do not fit in memory") from None
    labels = np.empty(n, np.int64)
    truth = {f: np.empty(n, np.float32) for f in _FIELDS}
    i = 0
    for name in meta["shards"]:
        if i >= n:
            break
        z = _read_shard(root / name, s)
        top = int(z["labels"].max(initial=0))
        if max_label is not None and top > max_label:
            raise ValueError(f"dataset shard {root / name} holds label {top}, outside the classes 0..{max_label} "
                             f"({max_label} = not in view)")
        k = min(len(z["labels"]), n - i)
        images[i : i + k] = z["images"][:k]
        labels[i : i + k] = z["labels"][:k]
        for f in _FIELDS:
            truth[f][i : i + k] = z[f][:k]
        del z  # one shard in flight: free it before reading the next
        i += k
    if i != n:
        raise ValueError(f"dataset {path} is truncated: meta.json says {n} images, shards hold {i}")
    return Dataset(images=images, labels=labels, meta=meta, **truth)
