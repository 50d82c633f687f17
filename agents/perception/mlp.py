"""The bearing classifier of the paper: an MLP on the flattened 3 x 88 x 88 RGB image.

Input: a batch of (S, S, 3) uint8 RGB images (common.image.to_model_input), turned into
channel-first float32 in [0, 1] and flattened to 3*S*S values. Hidden layers 1024, 512, 256
with ReLU; n_outputs logits (21 FOV intervals + 1 not-in-view class).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

HIDDEN = (1024, 512, 256)


class BearingMLP(nn.Module):
    """3*S*S -> 1024 -> 512 -> 256 -> n_outputs, ReLU between layers, logits out."""

    def __init__(self, image_size: int = 88, n_outputs: int = 22) -> None:
        super().__init__()
        self.image_size = image_size
        sizes = (3 * image_size * image_size, *HIDDEN)
        layers: list[nn.Module] = [nn.Flatten()]
        for a, b in zip(sizes[:-1], sizes[1:]):
            layers += [nn.Linear(a, b), nn.ReLU()]
        layers.append(nn.Linear(sizes[-1], n_outputs))
        self.net = nn.Sequential(*layers)
        # the training images' mean of 4 x - 2, pixel by pixel (set_input_mean); zeros until set
        self.register_buffer("input_mean", torch.zeros(3, image_size, image_size))

    def set_input_mean(self, images: np.ndarray, chunk: int = 2048) -> None:
        """Centre the inputs on the mean of (N, S, S, 3) uint8 images, pixel by pixel."""
        total = np.zeros(images.shape[1:], np.float64)
        for i in range(0, len(images), chunk):
            total += images[i : i + chunk].sum(0, dtype=np.float64)
        mean = total / max(len(images), 1) / 255.0
        self.input_mean.copy_(torch.from_numpy(4.0 * mean - 2.0).permute(2, 0, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, 3, S, S) float32 in [0, 1] -> (B, n_outputs) logits (inputs scaled to [-2, 2],
        4 x - 2, minus the training mean: one new tensor; on a contiguous x the flatten is a view)."""
        return self.net(x.mul(4.0).sub_(2.0).sub_(self.input_mean))


def to_tensor(images: np.ndarray) -> torch.Tensor:
    """(B, S, S, 3) or (S, S, 3) uint8 RGB -> contiguous (B, 3, S, S) float32 in [0, 1]."""
    if images.ndim == 3:
        images = images[None]
    t = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2)
    return t.to(torch.float32, memory_format=torch.contiguous_format).div_(255.0)
