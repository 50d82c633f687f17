"""World registry: each world is built from primitives and generated textures and defines the
leader's route. `oval` is the training world (daylight race track), `outdoor` the test world
(residential street at night, never used for training)."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from fovguard.common.config import WORLDS, FovguardConfig

if TYPE_CHECKING:
    from fovguard.sim.worlds.scene import Builder, WorldSpec


def build_world(env: str, builder: "Builder", cfg: FovguardConfig) -> "WorldSpec":
    """Add world `env`'s scenery to the builder's client; ValueError for an unknown name.

    The world modules (and pybullet) are imported here, so that naming the worlds is cheap."""
    if env not in WORLDS:
        raise ValueError(f"unknown world {env!r}; choose one of {', '.join(WORLDS)}")
    return importlib.import_module(f"fovguard.sim.worlds.{env}").build(builder, cfg)
