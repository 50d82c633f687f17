"""Domain randomisation of the bearing classifier's training images (paper Section V-A).

Every transform takes an (S, S, 3) uint8 RGB image and a numpy Generator and returns a new
image of the same shape and dtype. The horizontal flip also mirrors the class label
(phi -> -phi, common.labels.BearingClasses.mirror); not-in-view stays not-in-view.
One transform is the project's, not the paper's: `yaw_shift` moves an in-view image
sideways by a few pixels and relabels it from the leader's true bearing (what a small yaw
of the camera does). An MLP has no translation invariance: it must see the leader at every
column against every background, and the shift shows it more of them than 28,000 renders do.
`Augmenter` applies each transform with its own probability, all draws from one seeded
generator, so a training run is reproducible from its seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from fovguard.common.labels import BearingClasses


def hsv_jitter(img: np.ndarray, rng: np.random.Generator, hue: int = 10, sat: float = 0.3,
               val: tuple[float, float] = (0.25, 1.4)) -> np.ndarray:
    """Shift hue by up to +-hue (OpenCV units, 180 = full turn; never 0), scale saturation by a
    factor in [1 - sat, 1 + sat] and value by a log-uniform factor in `val` (down to a quarter
    of the brightness: dim and night scenes). Each channel goes through a 256-entry table."""
    dh = int(rng.integers(1, hue + 1)) * int(rng.choice((-1, 1)))
    s_gain = rng.uniform(1.0 - sat, 1.0 + sat)
    v_gain = np.exp(rng.uniform(np.log(val[0]), np.log(val[1])))
    levels = np.arange(256)
    lut = np.stack([(levels + dh) % 180,  # OpenCV's 8-bit hue lies in 0..179
                    np.clip(levels * s_gain, 0, 255),
                    np.clip(levels * v_gain, 0, 255)], axis=1).astype(np.uint8)[:, None, :]
    hsv = cv2.LUT(cv2.cvtColor(img, cv2.COLOR_RGB2HSV), lut)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


def hflip(img: np.ndarray) -> np.ndarray:
    """Mirror left-right (the label must be mirrored with it: BearingClasses.mirror)."""
    return cv2.flip(img, 1)


def gaussian_blur(img: np.ndarray, rng: np.random.Generator, max_sigma: float = 1.5) -> np.ndarray:
    """Isotropic Gaussian blur, sigma in [0.5, max_sigma] pixels."""
    return cv2.GaussianBlur(img, (0, 0), sigmaX=float(rng.uniform(0.5, max_sigma)))


def horizontal_blur(img: np.ndarray, rng: np.random.Generator, max_len: int = 7) -> np.ndarray:
    """Box blur along the rows (horizontal motion blur), kernel length 3..max_len pixels."""
    k = int(rng.integers(3, max_len + 1))
    return cv2.blur(img, (k, 1))


def vertical_blur(img: np.ndarray, rng: np.random.Generator, max_len: int = 7) -> np.ndarray:
    """Box blur along the columns (vertical motion blur), kernel length 3..max_len pixels."""
    k = int(rng.integers(3, max_len + 1))
    return cv2.blur(img, (1, k))


def yaw_shift(img: np.ndarray, phi: float, shift_px: int, classes: BearingClasses) -> tuple[np.ndarray, float] | None:
    """Shift an image whose leader is at bearing phi [rad] by shift_px columns (positive =
    content moves right, edge columns replicated); returns it with the leader's new bearing,
    or None when that bearing would come within one class width of the FOV edge (the leader
    could then leave the frame, and its label would be a guess). Pinhole columns: the leader's
    centre is at u = S/2 - f tan(phi), f = (S/2) / tan(psi_max)."""
    size = img.shape[1]
    f = (size / 2.0) / math.tan(classes.psi_max_rad)
    phi2 = math.atan(math.tan(phi) - shift_px / f)
    if not abs(phi2) <= classes.psi_max_rad - classes.width_rad:
        return None
    m = np.float32([[1, 0, shift_px], [0, 1, 0]])
    return cv2.warpAffine(img, m, (size, img.shape[0]), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE), phi2


_SWAPS = ((0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0))


def channel_swap(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Permute the colour channels (never the identity permutation)."""
    return np.ascontiguousarray(img[..., list(_SWAPS[int(rng.integers(len(_SWAPS)))])])


@dataclass(frozen=True)
class Augmenter:
    """Random composition of the paper's transforms; probabilities per transform."""

    classes: BearingClasses
    p_hsv: float = 0.6
    p_flip: float = 0.5
    p_gauss: float = 0.1
    p_hblur: float = 0.1
    p_vblur: float = 0.1
    p_swap: float = 0.05
    p_shift: float = 0.5
    max_shift_px: int = 10

    def __call__(self, img: np.ndarray, label: int, rng: np.random.Generator,
                 phi: float = math.nan) -> tuple[np.ndarray, int, float]:
        """Augmented copy of img, its label and the leader's bearing phi [rad] in it (mirrored
        with a flip; a shift, which needs the true phi of an in-view image, moves both)."""
        if rng.random() < self.p_flip:
            img, label, phi = hflip(img), self.classes.mirror(int(label)), -phi
        if label != self.classes.not_in_view and math.isfinite(phi) and rng.random() < self.p_shift:
            k = int(rng.integers(1, self.max_shift_px + 1)) * int(rng.choice((-1, 1)))
            shifted = yaw_shift(img, phi, k, self.classes)
            if shifted is not None:
                img, phi = shifted
                label = self.classes.label(phi)
        if rng.random() < self.p_hsv:
            img = hsv_jitter(img, rng)
        blur = rng.random()
        if blur < self.p_gauss:
            img = gaussian_blur(img, rng)
        elif blur < self.p_gauss + self.p_hblur:
            img = horizontal_blur(img, rng)
        elif blur < self.p_gauss + self.p_hblur + self.p_vblur:
            img = vertical_blur(img, rng)
        if rng.random() < self.p_swap:
            img = channel_swap(img, rng)
        return img, int(label), phi
