"""Helpers shared by the tests: `from conftest import SHORT, free_port, wait_until`."""

from __future__ import annotations

import time
from typing import Callable

from deploy.processes import free_port

__all__ = ["SHORT", "free_port", "wait_until"]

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
