"""Helpers shared by the tests: `from conftest import SHORT, calibration_doc, free_port, wait_until`."""

from __future__ import annotations

import time
from typing import Callable

import numpy as np
import pytest

from fovguard.common.calibration import FORMAT, calibration_settings, default_edges
from fovguard.common.config import FovguardConfig
from fovguard.deploy.processes import CLI, free_port

__all__ = ["CLI", "SHORT", "calibration_doc", "free_port", "wait_until"]  # and the fixture `model`

# An 8 s mission (3 s behind, 5 s at 0.6 rad) at the 160x120 camera: the runtime tests' chains.
SHORT = """
[camera]
width_px = 160
height_px = 120
[[scenario.stages]]
duration_s = 3.0
L_d_m = 1.5
alpha_d_rad = 0.0
[[scenario.stages]]
duration_s = 5.0
L_d_m = 1.5
alpha_d_rad = 0.6
"""


def wait_until(pred: Callable[[], object], timeout: float = 5.0, every: float = 0.02) -> bool:
    """Poll pred every `every` seconds until it is true or `timeout` seconds pass; its last value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end and not pred():
        time.sleep(every)
    return bool(pred())


def calibration_doc(seed: int = 0, sha256: str = "ab" * 32, cfg: FovguardConfig | None = None) -> dict:
    """A valid calibration file's contents (common/calibration.py) for cfg's default bins, with random
    quantiles in no order (q_phi 0.01-0.12 rad, q_L 0.02-0.5 m; the head scene's drawn after the chain's)
    and every bin its own group."""
    cfg = cfg or FovguardConfig()
    rng = np.random.default_rng(seed)
    r_edges, p_edges = default_edges(cfg)
    rows, cols = len(r_edges) - 1, len(p_edges) - 1
    grid = lambda f: [[f(i, j) for j in range(cols)] for i in range(rows)]  # noqa: E731

    def table() -> dict:
        return {"n": grid(lambda i, j: 300), "group": grid(lambda i, j: i * cols + j),
                "q_phi_rad": grid(lambda i, j: float(rng.uniform(0.01, 0.12))),
                "q_L_m": grid(lambda i, j: float(rng.uniform(0.02, 0.5))),
                "mlp_n": grid(lambda i, j: 280), "mlp_q_phi_rad": grid(lambda i, j: float(rng.uniform(0.02, 0.2))),
                "merges": [], "data": [{"env": "oval", "seeds": [1000, 1001], "frames_per_drive": 900, "scores": 2400}]}

    chain = table()
    return {
        "format": FORMAT, "model": "m.pt", "model_sha256": sha256, "alpha": 0.05, "min_scores": 50,
        "settings": calibration_settings(cfg), "range_edges_m": list(r_edges), "abs_phi_edges_rad": list(p_edges),
        "head": table(), "chain": chain,
    }


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """An untrained model file for the default config (its MLP reads random classes; seeded: with this
    seed a 90-frame drive gives a score on nearly every frame). A test module may define its own."""
    import torch

    from fovguard.agents.perception.mlp import BearingMLP
    from fovguard.agents.perception.model_io import save_model, settings_from_config

    torch.manual_seed(2)
    path = tmp_path_factory.mktemp("model") / "m.pt"
    save_model(path, BearingMLP(88, 22), settings_from_config(FovguardConfig()), {"note": "untrained"})
    return path
