"""Domain randomisation: every transform changes the image, keeps shape and dtype; flips mirror labels."""

import cv2
import numpy as np
import pytest

from fovguard.agents.perception import augment
from fovguard.agents.perception.augment import Augmenter
from fovguard.common.config import load_config
from fovguard.common.labels import BearingClasses

CLASSES = BearingClasses.from_config(load_config().camera, load_config().estimator)


def _image(seed: int = 0) -> np.ndarray:
    """An asymmetric, textured, coloured 88x88 image: a red block left of centre on a gradient."""
    rng = np.random.default_rng(seed)
    img = np.zeros((88, 88, 3), np.uint8)
    img[..., 0] = np.linspace(20, 200, 88, dtype=np.uint8)[None, :]
    img[..., 1] = np.linspace(200, 40, 88, dtype=np.uint8)[:, None]
    img[..., 2] = rng.integers(0, 255, (88, 88))
    img[30:50, 10:30] = (220, 30, 30)
    return img


TRANSFORMS = {
    "hsv": lambda im, rng: augment.hsv_jitter(im, rng),
    "flip": lambda im, rng: augment.hflip(im),
    "gauss": lambda im, rng: augment.gaussian_blur(im, rng),
    "hblur": lambda im, rng: augment.horizontal_blur(im, rng),
    "vblur": lambda im, rng: augment.vertical_blur(im, rng),
    "swap": lambda im, rng: augment.channel_swap(im, rng),
}


@pytest.mark.parametrize("name", sorted(TRANSFORMS))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_transform_changes_image_keeps_shape_and_dtype(name, seed):
    img = _image(seed)
    before = img.copy()
    out = TRANSFORMS[name](img, np.random.default_rng(seed))
    assert out.shape == img.shape and out.dtype == np.uint8
    assert np.any(out != img), f"{name} left the image unchanged"
    assert np.array_equal(img, before), f"{name} modified its input in place"


def test_hsv_jitter_is_the_per_pixel_hsv_formula():
    """The table lookup gives what the transform states, pixel by pixel: hue + dh mod 180,
    saturation and value scaled and clipped, from the same three draws."""
    img = _image(3)
    for seed in range(20):
        rng = np.random.default_rng(seed)
        dh = int(rng.integers(1, 11)) * int(rng.choice((-1, 1)))
        s_gain = rng.uniform(0.7, 1.3)
        v_gain = np.exp(rng.uniform(np.log(0.25), np.log(1.4)))
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV).astype(np.float64)
        hsv[..., 0] = (hsv[..., 0] + dh) % 180
        hsv[..., 1] = np.clip(hsv[..., 1] * s_gain, 0, 255)
        hsv[..., 2] = np.clip(hsv[..., 2] * v_gain, 0, 255)
        expected = cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)
        assert np.array_equal(augment.hsv_jitter(img, np.random.default_rng(seed)), expected), seed


def test_blurs_act_along_their_axis():
    img = np.zeros((88, 88, 3), np.uint8)
    img[:, 40:48] = 255  # vertical stripe: only a horizontal blur spreads it
    rng = np.random.default_rng(0)
    assert np.array_equal(augment.vertical_blur(img, rng), img)
    assert np.any(augment.horizontal_blur(img, rng) != img)


def test_flip_mirrors_label_and_keeps_not_in_view():
    rng = np.random.default_rng(0)
    aug = Augmenter(CLASSES, p_hsv=0, p_flip=1.0, p_gauss=0, p_hblur=0, p_vblur=0, p_swap=0, p_shift=0)
    img = _image()
    for k in range(CLASSES.n):
        out, lab, phi = aug(img, k, rng, CLASSES.centre(k))
        assert phi == -CLASSES.centre(k)
        assert lab == CLASSES.n - 1 - k
        assert np.array_equal(out, img[:, ::-1])
        # the mirrored label is the class of the mirrored bearing
        assert lab == CLASSES.label(-CLASSES.centre(k))
    out, lab, _ = aug(img, CLASSES.not_in_view, rng)
    assert lab == CLASSES.not_in_view


def test_augmenter_is_reproducible_from_seed_and_varies():
    aug = Augmenter(CLASSES)
    img = _image()
    a = [aug(img, 3, np.random.default_rng((5, i))) for i in range(20)]
    b = [aug(img, 3, np.random.default_rng((5, i))) for i in range(20)]
    assert all(np.array_equal(x[0], y[0]) and x[1] == y[1] for x, y in zip(a, b))
    assert len({x[0].tobytes() for x in a}) > 10
    assert {x[1] for x in a} == {3, CLASSES.mirror(3)}


def _block_at(phi: float, size: int = 88) -> tuple[np.ndarray, float]:
    """Noise image with a white block centred on the column of bearing phi; its centre column."""
    f = (size / 2) / np.tan(CLASSES.psi_max_rad)
    u = size / 2 - f * np.tan(phi)
    img = np.random.default_rng(1).integers(0, 80, (size, size, 3)).astype(np.uint8)
    img[40:48, int(round(u)) - 2:int(round(u)) + 2] = 255
    return img, u


@pytest.mark.parametrize("phi,shift", [(0.2, 6), (-0.3, -7), (0.0, 10), (0.1, -3)])
def test_yaw_shift_moves_the_leader_and_relabels_it_from_its_new_column(phi, shift):
    img, u = _block_at(phi)
    out, phi2 = augment.yaw_shift(img, phi, shift, CLASSES)
    assert out.shape == img.shape and out.dtype == np.uint8
    cols = np.flatnonzero(out[44, :, 0] == 255)
    assert cols.mean() - np.flatnonzero(img[44, :, 0] == 255).mean() == pytest.approx(shift)
    f = 44 / np.tan(CLASSES.psi_max_rad)
    assert 44 - f * np.tan(phi2) == pytest.approx(u + shift)  # the new bearing is the new column's
    assert np.sign(phi2 - phi) == -np.sign(shift)  # content moving right = leader more to the right


def test_yaw_shift_refuses_to_push_the_leader_to_the_edge_and_augmenter_keeps_labels_consistent():
    edge = CLASSES.psi_max_rad - 0.5 * CLASSES.width_rad
    img, _ = _block_at(edge)
    assert augment.yaw_shift(img, edge, -5, CLASSES) is None  # towards the left edge: refused
    aug = Augmenter(CLASSES, p_hsv=0, p_flip=0.5, p_gauss=0, p_hblur=0, p_vblur=0, p_swap=0, p_shift=1.0)
    for i in range(40):
        phi = float(np.random.default_rng(i).uniform(-0.4, 0.4))
        img, _ = _block_at(phi)
        out, lab, phi2 = aug(img, CLASSES.label(phi), np.random.default_rng(i), phi)
        assert lab == CLASSES.label(phi2)
        cols = np.flatnonzero(out[44, :, 0] == 255)
        f = 44 / np.tan(CLASSES.psi_max_rad)
        seen = float(np.arctan((44 - (cols.mean() + 0.5)) / f))  # bearing of the block where it now is
        assert abs(CLASSES.centre(lab) - seen) <= CLASSES.width_rad, (i, lab, seen)
    assert aug(img, CLASSES.not_in_view, np.random.default_rng(0), float("nan"))[1] == CLASSES.not_in_view
