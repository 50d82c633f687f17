"""Training data for the bearing MLP: a torch Dataset over a common.shards dataset.

Images stay uint8 (one copy in RAM, from common.shards.load); each item is augmented on the
fly with a generator seeded from (seed, epoch, index), so an epoch's images do not depend on
the order or batch they are drawn in and a run is reproducible from its seed.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from fovguard.agents.perception.augment import Augmenter
from fovguard.agents.perception.mlp import to_tensor

_ORDERS = ("phi_ascending", "phi_descending")


def dataset_settings(meta: dict, source: str | Path = "dataset meta.json") -> dict:
    """Model settings (agents.perception.model_io) of the camera and classes a dataset used; ValueError
    naming `source` (the meta.json path) and the key when one is missing or not a usable value."""

    def get(part: str | None, key: str):
        name = key if part is None else f"{part}.{key}"
        try:
            value = meta[key] if part is None else meta[part][key]
        except (KeyError, TypeError):  # the key, or its camera/classes object, is missing or not an object
            raise ValueError(f"{source} lacks the setting {name}") from None
        return name, value

    def number(part: str | None, key: str, lo: float, hi: float = math.inf) -> float:
        name, v = get(part, key)
        try:
            ok = not isinstance(v, bool) and isinstance(v, (int, float)) and lo < float(v) < hi  # NaN fails
        except OverflowError:  # an integer beyond float
            ok = False
        if not ok:
            raise ValueError(f"{source}: {name} is {v!r:.40}, expected a number in ({lo:g}, {hi:g})")
        return float(v)

    def integer(part: str | None, key: str, lo: int, hi: int) -> int:
        name, v = get(part, key)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise ValueError(f"{source}: {name} is {v!r:.40}, expected an integer in {lo}..{hi}")
        return v

    depth_min = number("camera", "depth_min_m", 0.0)
    order_name, order = get("classes", "order")
    if order not in _ORDERS:
        raise ValueError(f"{source}: {order_name} is {order!r:.40}, expected one of {', '.join(_ORDERS)}")
    return {
        "hfov_rad": number("camera", "hfov_rad", 0.0, math.pi),
        "depth_min_m": depth_min,
        "depth_max_m": number("camera", "depth_max_m", depth_min),
        "mlp_width_px": integer("camera", "width_px", 1, 1 << 16),  # the dataset's render resolution
        "mlp_height_px": integer("camera", "height_px", 1, 1 << 16),
        "n_classes": integer("classes", "n", 1, 255),  # labels are uint8: the not-in-view class n <= 255
        "class_order": order,
        "image_size": integer(None, "image_size", 1, 1 << 16),
    }


class AugmentedImages(Dataset):
    """Items (image (S, S, 3) uint8, label) for the given indices; augmented when augmenter is set."""

    def __init__(self, images: np.ndarray, labels: np.ndarray, indices: np.ndarray,
                 augmenter: Augmenter | None = None, seed: int = 0, phi: np.ndarray | None = None) -> None:
        self.images, self.labels, self.indices = images, labels, np.asarray(indices)
        self.phi = phi  # true bearings [rad] (NaN = undefined), for the augmenter's relabelling shift
        self.augmenter, self.seed, self.epoch = augmenter, int(seed), 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> tuple[np.ndarray, int, float]:
        """(image, label, bearing phi [rad] of the leader in it, NaN when unknown)."""
        j = int(self.indices[i])
        img, label = self.images[j], int(self.labels[j])
        phi = float(self.phi[j]) if self.phi is not None else float("nan")
        if self.augmenter is not None:
            rng = np.random.default_rng((self.seed, self.epoch, j))
            img, label, phi = self.augmenter(img, label, rng, phi)
        return img, label, phi


def collate(items: list[tuple[np.ndarray, int, float]]) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """Stack items into (B, 3, S, S) float32 images, (B,) int64 labels and (B,) bearings [rad]."""
    x = to_tensor(np.stack([it[0] for it in items]))
    y = torch.tensor([it[1] for it in items], dtype=torch.int64)
    return x, y, np.array([it[2] for it in items], np.float64)


def split_indices(n: int, val_frac: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded random split of range(n) into (train, validation) index arrays."""
    if n < 2:
        raise ValueError(f"need at least 2 images to split, got {n}")
    perm = np.random.default_rng((seed, 7)).permutation(n)
    n_val = min(max(1, int(round(n * val_frac))), n - 1)
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])
