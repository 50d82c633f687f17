"""World registry: each world is built from primitives and generated textures and defines the
leader's route. `oval` is the training world (daylight race track), `outdoor` the test world
(residential street at night, never used for training)."""

from __future__ import annotations

from typing import Callable

from common.config import FovguardConfig
from sim.worlds import oval, outdoor
from sim.worlds.scene import Builder, WorldSpec

BUILDERS: dict[str, Callable[[Builder, FovguardConfig], WorldSpec]] = {"oval": oval.build, "outdoor": outdoor.build}
ENVS: tuple[str, ...] = tuple(BUILDERS)


def build_world(env: str, builder: Builder, cfg: FovguardConfig) -> WorldSpec:
    """Add world `env`'s scenery to the builder's client; ValueError for an unknown name."""
    if env not in BUILDERS:
        raise ValueError(f"unknown world {env!r}; choose one of {', '.join(ENVS)}")
    return BUILDERS[env](builder, cfg)
