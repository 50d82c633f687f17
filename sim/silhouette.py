"""The bearing class a perfect segmentation gives: a ceiling for image-only bearing classifiers.

A dataset of sim.dataset is re-rendered from its chunk seeds (the same poses, hence the same
labels, which are checked against the stored ones) with the leader's segmentation mask, and
each in-view leader is classified from the centroid of its mask's pixels: the camera sits at
the front point, so the centroid's column gives a bearing through the pinhole model
(PinholeCamera.bearing_of_column). Not-in-view images keep their label, so the scores bound
the bearing part alone. The centroid misses where the visible part of the robot is not
centred on its centre: close up (a near face or corner, a body cut by the frame's edge) and
behind partial occlusion. Ground truth throughout: an analysis, never a run-time estimator.
"""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from common.config import FovguardConfig
from common.labels import BearingClasses
from sim import dataset
from sim.camera import RawImage
from sim.world import World


def centroid_class(raw: RawImage, leader_body: int, world: World, classes: BearingClasses) -> int:
    """Class of the bearing of the leader mask's pixel centroid; not-in-view without pixels."""
    cols = np.nonzero(raw.seg == leader_body)[1]
    if len(cols) == 0:
        return classes.not_in_view
    return classes.label(world.camera.bearing_of_column(float(cols.mean()) + 0.5))


def silhouette_predictions(meta: dict, n: int, cfg: FovguardConfig,
                           labels: np.ndarray, progress: bool = True) -> np.ndarray:
    """Centroid classes of the first n images of the dataset described by meta (its env,
    split and seed), whose stored labels are `labels`; raises ValueError when the re-rendered
    labels differ (the dataset was made with another configuration or code)."""
    try:
        env, split, seed, total = str(meta["env"]), str(meta["split"]), int(meta["seed"]), int(meta["n"])
    except (KeyError, TypeError, ValueError):
        raise ValueError("dataset meta.json lacks its env, split, seed or n: not made by `fovguard dataset`") from None
    classes = BearingClasses.from_config(cfg.camera, cfg.estimator)
    pred = np.empty(n, np.int64)
    with dataset.dataset_world(env, cfg) as world, \
            tqdm(total=n, unit="img", desc="silhouette bound", disable=not progress) as bar:
        for chunk, start in enumerate(range(0, n, dataset.CHUNK)):
            rng, targets = dataset.chunk_plan(seed, split, chunk, start, min(dataset.CHUNK, total - start),
                                              classes.n_outputs)
            renders = dataset.labelled_renders(world, classes, cfg, rng, targets[: n - start])
            for j, (_, raw, label) in enumerate(renders, start):
                if label != labels[j]:
                    raise ValueError(f"image {j} re-renders with label {label}, stored {labels[j]}: "
                                     "the dataset was made with another configuration or version")
                pred[j] = label if label == classes.not_in_view else \
                    centroid_class(raw, world.bodies[0], world, classes)
                bar.update()
    return pred
