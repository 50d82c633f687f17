"""Camera frame -> MLP input: the single preprocessing step shared by datasets and the robots.

Frames are H x W x 3 uint8 RGB (row 0 at the top, column 0 at the left of the image, i.e. the
camera's left, positive bearings). The model sees a size x size x 3 uint8 image, resized with
area interpolation; the dataset stores exactly these pixels.
"""

from __future__ import annotations

import cv2
import numpy as np


def to_model_input(rgb: np.ndarray, size: int = 88) -> np.ndarray:
    """Resize an RGB uint8 frame to (size, size, 3) uint8."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"expected an HxWx3 uint8 RGB frame, got shape {rgb.shape} dtype {rgb.dtype}")
    if rgb.shape[0] == size and rgb.shape[1] == size:
        return np.ascontiguousarray(rgb)
    return cv2.resize(rgb, (size, size), interpolation=cv2.INTER_AREA)
