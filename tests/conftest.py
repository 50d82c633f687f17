"""Helpers shared by the tests: `from conftest import free_port, wait_until`."""

from __future__ import annotations

import time
from typing import Callable

from deploy.processes import free_port

__all__ = ["free_port", "wait_until"]


def wait_until(pred: Callable[[], object], timeout: float = 5.0, every: float = 0.02) -> bool:
    """Poll pred every `every` seconds until it is true or `timeout` seconds pass; its last value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end and not pred():
        time.sleep(every)
    return bool(pred())
