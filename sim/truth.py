"""Ground truth per rendered frame: poses, every pair's (L, alpha, phi), the leaders' pixel boxes.

For labels, metrics and the explicit oracle estimator only; nothing here is a sensor.
World frame, metres, radians; pair i is (leader i-1, follower i), pairs[0] is None.
"""

from __future__ import annotations

from dataclasses import dataclass

from fovguard.common.geometry import PairState, Pose, pair_state
from fovguard.common.labels import BearingClasses
from fovguard.sim.world import World


@dataclass(frozen=True)
class FrameTruth:
    stamp: float  # simulation time [s]
    poses: list[Pose]
    pairs: list[PairState | None]  # pairs[i] for follower i; None for robot 0
    boxes: list[tuple[int, int, int, int] | None]  # leader box in robot i's last frame, or None
    labels: list[int | None]  # bearing class of pair i (BearingClasses.label), None for robot 0


def pair_states(poses: list[Pose], d: float) -> list[PairState | None]:
    """PairState of every pair of a chain; index 0 is None (robot 0 has no leader)."""
    return [None] + [pair_state(poses[i - 1], poses[i], d) for i in range(1, len(poses))]


def frame_truth(world: World, classes: BearingClasses) -> FrameTruth:
    """Truth for the world's current poses. Boxes and occlusion come from each follower's last
    rendered frame when it shows the current poses; otherwise the box is None and the label is
    decided by geometry alone (angle and depth range, occlusion unknown)."""
    poses = world.poses()
    pairs = pair_states(poses, world.cfg.controller.d_m)
    boxes: list[tuple[int, int, int, int] | None] = [None]
    labels: list[int | None] = [None]
    for i in range(1, len(poses)):
        fresh = world.rendered(i)
        box = world.leader_box(i) if fresh else None
        boxes.append(box)
        labels.append(classes.label(pairs[i].phi, pairs[i].L, visible=box is not None or not fresh))
    return FrameTruth(world.stamp, poses, pairs, boxes, labels)
