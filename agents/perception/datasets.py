"""Training data for the bearing MLP: a torch Dataset over a common.shards dataset.

Images stay uint8 (one copy in RAM, from common.shards.load); each item is augmented on the
fly with a generator seeded from (seed, epoch, index), so an epoch's images do not depend on
the order or batch they are drawn in and a run is reproducible from its seed.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from agents.perception.augment import Augmenter
from agents.perception.mlp import to_tensor


def dataset_settings(meta: dict) -> dict:
    """Model settings (agents.perception.model_io) of the camera and classes a dataset used."""
    cam, cls = meta.get("camera") or {}, meta.get("classes") or {}
    try:
        return {
            "hfov_rad": float(cam["hfov_rad"]),
            "depth_min_m": float(cam["depth_min_m"]),
            "depth_max_m": float(cam["depth_max_m"]),
            "mlp_width_px": int(cam["width_px"]),  # the dataset's render resolution
            "mlp_height_px": int(cam["height_px"]),
            "n_classes": int(cls["n"]),
            "class_order": cls["order"],
            "image_size": int(meta["image_size"]),
        }
    except KeyError as err:
        raise ValueError(f"dataset meta.json lacks the camera/class setting {err}") from None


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
