"""Bearing estimate phi from one RGB frame: preprocess, MLP, class centre, softmax confidence.

Preprocessing: the frame is area-downscaled to the resolution the training images were
rendered at (camera.mlp_width_px x mlp_height_px) and then common.image.to_model_input.

phi is the centre [rad] of the most probable FOV interval (positive = leader to the left,
common.labels); the not-in-view class gives phi = NaN. Inference runs under
torch.inference_mode; with int8=True the Linear layers are dynamically quantised to int8
(weights int8, activations quantised per batch), which cuts the single-thread latency of
the 24M-weight first layer about fourfold. This class never changes torch's thread count.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import nn

from agents.perception.mlp import BearingMLP, to_tensor
from common.image import to_model_input
from common.labels import BearingClasses


@dataclass(frozen=True)
class BearingReading:
    """One frame's classification: class index, its centre phi [rad] (NaN = not in view), probability."""

    label: int
    phi: float
    confidence: float


def quantize_int8(model: BearingMLP) -> nn.Module:
    """Dynamically int8-quantised copy of the MLP's Linear layers (CPU inference only)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.ao eager quantisation prints a migration notice
        return torch.ao.quantization.quantize_dynamic(model, {nn.Linear}, dtype=torch.qint8)


class BearingEstimator:
    """Wraps a trained BearingMLP for frame-by-frame and batch inference."""

    def __init__(self, model: BearingMLP, classes: BearingClasses, int8: bool = True,
                 mlp_size: tuple[int, int] | None = None) -> None:
        if classes.n_outputs != model.net[-1].out_features:
            raise ValueError(f"model has {model.net[-1].out_features} outputs, classes need {classes.n_outputs}")
        self.classes = classes
        self.image_size = model.image_size
        self.mlp_size = mlp_size  # (width, height) frames are area-downscaled to first, as the datasets were rendered
        self.net = quantize_int8(model.eval()) if int8 else model.eval()

    def probabilities(self, images: np.ndarray) -> np.ndarray:
        """(B, S, S, 3) uint8 model inputs -> (B, n_outputs) softmax probabilities."""
        with torch.inference_mode():
            return torch.softmax(self.net(to_tensor(images)), dim=1).numpy()

    def predict_batch(self, images: np.ndarray, batch: int = 512) -> tuple[np.ndarray, np.ndarray]:
        """Classes (B,) int64 and their probabilities (B,) for (B, S, S, 3) uint8 model inputs."""
        labels, conf = [], []
        for i in range(0, len(images), batch):
            p = self.probabilities(images[i : i + batch])
            labels.append(p.argmax(1))
            conf.append(p.max(1))
        return np.concatenate(labels).astype(np.int64), np.concatenate(conf)

    def read(self, rgb: np.ndarray) -> BearingReading:
        """Classify one camera frame (H, W, 3) uint8 RGB."""
        if self.mlp_size is not None and (rgb.shape[1], rgb.shape[0]) != self.mlp_size:
            rgb = cv2.resize(rgb, self.mlp_size, interpolation=cv2.INTER_AREA)
        p = self.probabilities(to_model_input(rgb, self.image_size))[0]
        k = int(p.argmax())
        return BearingReading(k, self.classes.centre(k), float(p[k]))


def class_phi(classes: BearingClasses, labels: np.ndarray) -> np.ndarray:
    """Class centres [rad] for an array of labels, NaN for not-in-view."""
    centres = np.append(classes.centres(), math.nan)
    return centres[np.asarray(labels, np.int64)]
