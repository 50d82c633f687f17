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

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from fovguard.common.config import WORLDS, FovguardConfig
from fovguard.common.labels import BearingClasses
from fovguard.common.shards import SPLITS

if TYPE_CHECKING:  # pybullet: imported once meta.json is checked (it prints a line on stderr)
    from fovguard.sim.camera import RawImage
    from fovguard.sim.world import World


def centroid_class(raw: RawImage, leader_body: int, world: World, classes: BearingClasses) -> int:
    """Class of the bearing of the leader mask's pixel centroid; not-in-view without pixels."""
    cols = np.nonzero(raw.seg == leader_body)[1]
    if len(cols) == 0:
        return classes.not_in_view
    return classes.label(world.camera.bearing_of_column(float(cols.mean()) + 0.5))


def render_plan(meta: dict, source: str | Path = "dataset meta.json") -> tuple[str, str, int, int, float]:
    """(env, split, seed, n, robot-ahead share) that sim.dataset rendered the dataset of meta from (a
    meta without robot_ahead is of the generator before robots ahead: share 0); ValueError naming
    `source` (the meta.json path) and the key when one is missing or not what `fovguard dataset` writes."""
    missing = [key for key in ("env", "split", "seed", "n") if key not in meta]
    if missing:
        raise ValueError(f"{source} lacks its env, split, seed or n ({', '.join(missing)}): "
                         "not made by `fovguard dataset`")
    env, split, seed, total = (meta[key] for key in ("env", "split", "seed", "n"))
    if env not in WORLDS:
        raise ValueError(f"{source}: env is {env!r:.40}, not a world (one of {', '.join(WORLDS)})")
    if split not in SPLITS:
        raise ValueError(f"{source}: split is {split!r:.40}, expected one of {', '.join(SPLITS)}")
    for key, v in (("seed", seed), ("n", total)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"{source}: {key} is {v!r:.40}, expected a non-negative integer")
    ahead = meta.get("robot_ahead", {"share": 0.0})
    share = ahead.get("share") if isinstance(ahead, dict) else None
    if isinstance(share, bool) or not isinstance(share, (int, float)) or not 0.0 <= share <= 1.0:
        raise ValueError(f"{source}: robot_ahead is {ahead!r:.60}, expected {{\"share\": a number in [0, 1], ...}}")
    return env, split, seed, total, float(share)


def silhouette_predictions(meta: dict, n: int, cfg: FovguardConfig, labels: np.ndarray, progress: bool = True,
                           source: str | Path = "dataset meta.json") -> np.ndarray:
    """Centroid classes of the first n images of the dataset described by meta (its env,
    split and seed; `source` names its meta.json in errors), whose stored labels are `labels`;
    raises ValueError when meta.json cannot be re-rendered or the re-rendered labels differ
    (the dataset was made with another configuration or code)."""
    env, split, seed, total, share = render_plan(meta, source)
    from fovguard.sim import dataset  # pybullet: after the check of meta.json

    classes = BearingClasses.from_config(cfg.camera, cfg.estimator)
    pred = np.empty(n, np.int64)
    with dataset.dataset_world(env, cfg) as world, \
            tqdm(total=n, unit="img", desc="silhouette bound", disable=not progress) as bar:
        for chunk, start in enumerate(range(0, n, dataset.CHUNK)):
            rng, targets = dataset.chunk_plan(seed, split, chunk, start, min(dataset.CHUNK, total - start),
                                              classes.n_outputs)
            renders = dataset.labelled_renders(world, classes, cfg, rng, targets[: n - start], share)
            for j, (_, raw, label) in enumerate(renders, start):
                if label != labels[j]:
                    raise ValueError(f"image {j} re-renders with label {label}, stored {labels[j]}: "
                                     "the dataset was made with another configuration or version")
                pred[j] = label if label == classes.not_in_view else \
                    centroid_class(raw, world.bodies[dataset.LEADER], world, classes)
                bar.update()
    return pred
