"""Bearing classes: the one place where phi becomes a class label and a class becomes phi.

The FOV [-psi_max, psi_max] is cut into n equal intervals (paper Section V-A). With
class_order "phi_ascending" class 0 is the interval at phi = -psi_max (the right image edge,
since positive phi is to the left) and class n-1 the one at +psi_max. Class n means "leader
not in view": out of angle, out of the depth range, or hidden.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fovguard.common.config import CameraConfig, EstimatorConfig


@dataclass(frozen=True)
class BearingClasses:
    """Label function and class centres for one camera and class setting."""

    psi_max_rad: float
    n: int
    ascending: bool = True
    depth_min_m: float = 0.6
    depth_max_m: float = 8.0

    @classmethod
    def from_config(cls, camera: CameraConfig, estimator: EstimatorConfig) -> "BearingClasses":
        return cls(
            psi_max_rad=camera.psi_max_rad,
            n=estimator.n_classes,
            ascending=estimator.class_order == "phi_ascending",
            depth_min_m=camera.depth_min_m,
            depth_max_m=camera.depth_max_m,
        )

    @property
    def not_in_view(self) -> int:
        """The extra class index: leader not in view."""
        return self.n

    @property
    def n_outputs(self) -> int:
        return self.n + 1

    @property
    def width_rad(self) -> float:
        """Angular width of one interval [rad]."""
        return 2.0 * self.psi_max_rad / self.n

    def label(self, phi: float, depth_m: float | None = None, visible: bool = True) -> int:
        """Class of a leader at bearing phi [rad] and depth [m]; not_in_view when outside the
        FOV, outside [D_min, D_max], or not visible. phi = +psi_max belongs to the last interval."""
        if not visible or not math.isfinite(phi) or abs(phi) > self.psi_max_rad:
            return self.not_in_view
        if depth_m is not None and not (self.depth_min_m <= depth_m <= self.depth_max_m):
            return self.not_in_view
        k = min(int((phi + self.psi_max_rad) // self.width_rad), self.n - 1)
        return k if self.ascending else self.n - 1 - k

    def centre(self, k: int) -> float:
        """Bearing [rad] at the centre of interval k; NaN for not_in_view (no measurement)."""
        if k == self.not_in_view:
            return math.nan
        if not 0 <= k < self.n:
            raise ValueError(f"class {k} outside 0..{self.n}")
        j = k if self.ascending else self.n - 1 - k
        return -self.psi_max_rad + (j + 0.5) * self.width_rad

    def centres(self) -> np.ndarray:
        """Centres [rad] of classes 0..n-1."""
        return np.array([self.centre(k) for k in range(self.n)])

    def mirror(self, k: int) -> int:
        """Class seen in the horizontally flipped image (phi -> -phi); not_in_view stays."""
        return k if k == self.not_in_view else self.n - 1 - k

    def soft_targets(self, labels: np.ndarray, phi: np.ndarray, sigma_classes: float) -> np.ndarray:
        """(B, n_outputs) training targets: for an in-view label with a known bearing phi [rad],
        a Gaussian of sigma_classes class widths around phi over the in-view classes (a leader
        near a boundary is half one class, half the next); otherwise the label one-hot."""
        labels = np.asarray(labels, np.int64)
        out = np.zeros((len(labels), self.n_outputs), np.float32)
        out[np.arange(len(labels)), labels] = 1.0
        phi = np.asarray(phi, np.float64)
        soft = (labels != self.not_in_view) & np.isfinite(phi)
        if sigma_classes > 0 and soft.any():
            z = (self.centres()[None, :] - phi[soft, None]) / (sigma_classes * self.width_rad)
            w = np.exp(-0.5 * z**2)
            out[soft, : self.n] = w / w.sum(1, keepdims=True)
            out[soft, self.n] = 0.0
        return out

    def bearing(self, p: np.ndarray) -> np.ndarray:
        """Bearing [rad] read from class probabilities p (B, n_outputs): the probability-weighted
        mean of the centres of the most probable class and its in-view neighbours, NaN where
        not_in_view is the most probable. Training on soft_targets teaches the network a bump
        around the true phi, so the neighbours' shares place phi inside the interval."""
        p = np.asarray(p, np.float64)
        k = p.argmax(1)
        near = k[:, None] + np.array([-1, 0, 1])
        j = np.clip(near, 0, self.n - 1)
        w = np.take_along_axis(p, j, 1) * (near == j)  # a neighbour beyond the FOV's edge counts 0
        total = w.sum(1)
        phi = (w * self.centres()[j]).sum(1) / np.where(total > 0.0, total, 1.0)
        return np.where(k == self.not_in_view, math.nan, phi)
