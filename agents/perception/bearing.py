"""Bearing estimate phi from one RGB frame: preprocess, MLP, sub-class bearing, softmax confidence.

Preprocessing: the frame is area-downscaled to the resolution the training images were
rendered at (camera.mlp_width_px x mlp_height_px) and then common.image.to_model_input.

phi [rad] is read from the probabilities by common.labels.BearingClasses.bearing: the most
probable FOV interval and its neighbours, weighted (positive = leader to the left); the
not-in-view class gives phi = NaN. Inference runs under
torch.inference_mode at one of three precisions (perception.mlp_precision):
- fp32: the trained weights as they are (96 MB for the 24M-weight first layer);
- int8: every Linear layer dynamically quantised (weights int8, activations quantised per
  batch), about a quarter of fp32's single-thread latency;
- int4: as int8, but the first layer's weights in 4 bits (asymmetric, one bf16 scale and
  zero point per row and group of INT4_GROUP inputs; the input is rounded to bf16 for torch's
  CPU kernel). Its 12 MB instead of 24 MB matter when frames come at the camera rate: between
  two frames the host's caches lose the weights, and a cold first layer costs about three
  times a warm one, in proportion to its bytes.
This class never changes torch's thread count.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import get_args

import cv2
import numpy as np
import torch
from torch import nn

from fovguard.agents.perception.mlp import BearingMLP, to_tensor
from fovguard.common.config import MlpPrecision as Precision
from fovguard.common.image import to_model_input
from fovguard.common.labels import BearingClasses


@dataclass(frozen=True)
class BearingReading:
    """One frame's classification: class index, bearing phi [rad] (NaN = not in view), its probability."""

    label: int
    phi: float
    confidence: float


INT4_GROUP = 32  # inputs sharing one int4 scale and zero point


class Int4Linear(nn.Module):
    """A Linear layer with 4-bit weights for CPU inference: y = x W^T + b, W dequantised per group.

    Needs out_features divisible by 16 and in_features by INT4_GROUP (torch's packing)."""

    def __init__(self, linear: nn.Linear) -> None:
        super().__init__()
        w = linear.weight.detach().float()
        n, k = w.shape
        if n % 16 or k % INT4_GROUP:
            raise ValueError(f"int4 needs out_features % 16 == 0 and in_features % {INT4_GROUP} == 0, got {n}x{k}")
        g = w.reshape(n, k // INT4_GROUP, INT4_GROUP)
        lo, hi = g.amin(-1, keepdim=True), g.amax(-1, keepdim=True)
        scale = (hi - lo).clamp(min=1e-8) / 15.0
        q = torch.clamp(torch.round((g - lo) / scale), 0, 15).to(torch.int32).reshape(n, k)
        self.register_buffer("packed", torch.ops.aten._convert_weight_to_int4pack_for_cpu(q, 1))
        # the kernel computes (q - 8) * scale + zero, so zero = lo + 8 * scale
        sz = torch.cat([scale, lo + 8.0 * scale], -1).transpose(0, 1).contiguous()  # (k / group, n, 2)
        self.register_buffer("scale_zero", sz.to(torch.bfloat16))
        self.register_buffer("bias", linear.bias.detach().float().clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.ops.aten._weight_int4pack_mm_for_cpu(x.to(torch.bfloat16), self.packed, INT4_GROUP, self.scale_zero)
        return y.float() + self.bias


def quantize(model: BearingMLP, precision: Precision) -> nn.Module:
    """The MLP for CPU inference at `precision` (module docstring); fp32 returns the model itself."""
    if precision == "fp32":
        return model
    if precision not in get_args(Precision):
        raise ValueError(f"unknown MLP precision {precision!r} (one of {', '.join(get_args(Precision))})")
    first = "net.1"  # net.0 is the Flatten
    int8 = {name: torch.ao.quantization.default_dynamic_qconfig for name, m in model.named_modules()
            if isinstance(m, nn.Linear) and not (precision == "int4" and name == first)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.ao eager quantisation prints a migration notice
        net = torch.ao.quantization.quantize_dynamic(model, int8)
    if precision == "int4":
        net.net[1] = Int4Linear(model.net[1])
    return net


class BearingEstimator:
    """Wraps a trained BearingMLP for frame-by-frame and batch inference."""

    def __init__(self, model: BearingMLP, classes: BearingClasses, precision: Precision,
                 mlp_size: tuple[int, int] | None = None) -> None:
        if classes.n_outputs != model.net[-1].out_features:
            raise ValueError(f"model has {model.net[-1].out_features} outputs, classes need {classes.n_outputs}")
        self.classes = classes
        self.image_size = model.image_size
        self.mlp_size = mlp_size  # (width, height) frames are area-downscaled to first, as the datasets were rendered
        self.net = quantize(model.eval(), precision)

    def probabilities(self, images: np.ndarray) -> np.ndarray:
        """(B, S, S, 3) uint8 model inputs -> (B, n_outputs) softmax probabilities."""
        with torch.inference_mode():
            return torch.softmax(self.net(to_tensor(images)), dim=1).numpy()

    def predict_batch(self, images: np.ndarray, batch: int = 512) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Classes (B,) int64, their probabilities (B,) and bearings phi (B,) [rad] (NaN = not in
        view) for (B, S, S, 3) uint8 model inputs."""
        labels, conf, phi = [], [], []
        for i in range(0, len(images), batch):
            p = self.probabilities(images[i : i + batch])
            labels.append(p.argmax(1))
            conf.append(p.max(1))
            phi.append(self.classes.bearing(p))
        return np.concatenate(labels).astype(np.int64), np.concatenate(conf), np.concatenate(phi)

    def read(self, rgb: np.ndarray) -> BearingReading:
        """Classify one camera frame (H, W, 3) uint8 RGB."""
        if self.mlp_size is not None and (rgb.shape[1], rgb.shape[0]) != self.mlp_size:
            rgb = cv2.resize(rgb, self.mlp_size, interpolation=cv2.INTER_AREA)
        p = self.probabilities(to_model_input(rgb, self.image_size))
        k = int(p[0].argmax())
        return BearingReading(k, float(self.classes.bearing(p)[0]), float(p[0, k]))


def class_phi(classes: BearingClasses, labels: np.ndarray) -> np.ndarray:
    """Class centres [rad] for an array of labels, NaN for not-in-view."""
    centres = np.append(classes.centres(), math.nan)
    return centres[np.asarray(labels, np.int64)]
