"""Domain randomisation: every transform changes the image, keeps shape and dtype; flips mirror labels."""

import numpy as np
import pytest

from agents.perception import augment
from agents.perception.augment import Augmenter
from common.config import load_config
from common.labels import BearingClasses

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


def test_blurs_act_along_their_axis():
    img = np.zeros((88, 88, 3), np.uint8)
    img[:, 40:48] = 255  # vertical stripe: only a horizontal blur spreads it
    rng = np.random.default_rng(0)
    assert np.array_equal(augment.vertical_blur(img, rng), img)
    assert np.any(augment.horizontal_blur(img, rng) != img)


def test_flip_mirrors_label_and_keeps_not_in_view():
    rng = np.random.default_rng(0)
    aug = Augmenter(CLASSES, p_hsv=0, p_flip=1.0, p_gauss=0, p_hblur=0, p_vblur=0, p_swap=0)
    img = _image()
    for k in range(CLASSES.n):
        out, lab = aug(img, k, rng)
        assert lab == CLASSES.n - 1 - k
        assert np.array_equal(out, img[:, ::-1])
        # the mirrored label is the class of the mirrored bearing
        assert lab == CLASSES.label(-CLASSES.centre(k))
    out, lab = aug(img, CLASSES.not_in_view, rng)
    assert lab == CLASSES.not_in_view


def test_augmenter_is_reproducible_from_seed_and_varies():
    aug = Augmenter(CLASSES)
    img = _image()
    a = [aug(img, 3, np.random.default_rng((5, i))) for i in range(20)]
    b = [aug(img, 3, np.random.default_rng((5, i))) for i in range(20)]
    assert all(np.array_equal(x[0], y[0]) and x[1] == y[1] for x, y in zip(a, b))
    assert len({x[0].tobytes() for x in a}) > 10
    assert {x[1] for x in a} == {3, CLASSES.mirror(3)}
