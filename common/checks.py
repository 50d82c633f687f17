"""Checks of values that come from outside a process: each takes a decoded value and returns it typed, or
raises DecodeError with a one-line reason. Wire fields name their check in their annotation
(`robot: Annotated[int, count]`), so a message's fields and its validation have one source."""

from __future__ import annotations

import math
from typing import Any, Callable

from fovguard.common.config import MAX_ROBOTS


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected kind (one-line reason)."""


Check = Callable[[Any], Any]


def num(x: Any) -> float:
    """A finite number."""
    x = nan_ok(x)
    if not math.isfinite(x):
        raise DecodeError("non-finite number")
    return x


def nan_ok(x: Any) -> float:
    """A number, NaN and infinities allowed (a value that may be absent)."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise DecodeError(f"expected a number, got {type(x).__name__}")
    return float(x)


def count(x: Any) -> int:
    """A non-negative 63-bit integer."""
    if isinstance(x, bool) or not isinstance(x, int) or not 0 <= x < 2**63:
        raise DecodeError(f"expected a non-negative integer, got {x!r:.40}")
    return x


def flag(x: Any) -> bool:
    if not isinstance(x, bool):
        raise DecodeError(f"expected a boolean, got {type(x).__name__}")
    return x


def text(x: Any) -> str:
    """A string of at most 256 characters."""
    if not isinstance(x, str) or len(x) > 256:
        raise DecodeError("expected a short string")
    return x


def vec(n: int, item: Check) -> Check:
    """A list of n items, each passing `item`, as a tuple."""
    def check(x: Any) -> tuple:
        if not isinstance(x, (list, tuple)) or len(x) != n:
            raise DecodeError(f"expected a list of {n}")
        return tuple(item(v) for v in x)

    return check


def one_of(*options: str) -> Check:
    def check(x: Any) -> str:
        if x not in options:
            raise DecodeError(f"expected one of {options}, got {x!r:.40}")
        return x

    return check


def poses(x: Any) -> tuple:
    """1..MAX_ROBOTS finite (x, y, theta) triples."""
    if not isinstance(x, (list, tuple)) or not 1 <= len(x) <= MAX_ROBOTS:
        raise DecodeError(f"expected 1..{MAX_ROBOTS} poses")
    return tuple(vec(3, num)(p) for p in x)


def flags(x: Any) -> tuple:
    """Up to MAX_ROBOTS booleans."""
    if not isinstance(x, (list, tuple)) or len(x) > MAX_ROBOTS:
        raise DecodeError(f"expected up to {MAX_ROBOTS} booleans")
    return tuple(flag(v) for v in x)


def counters(x: Any) -> dict:
    """A map of at most 64 short names to integers or numbers."""
    if not isinstance(x, dict) or len(x) > 64:
        raise DecodeError("expected a map of at most 64 counters")
    return {text(k): v if isinstance(v, int) and not isinstance(v, bool) else nan_ok(v) for k, v in x.items()}


def checks_of(cls: type, skip: tuple[str, ...] = ()) -> dict[str, Check]:
    """Field name -> check of a dataclass whose fields are annotated `Annotated[type, check]`, in field order."""
    from dataclasses import fields
    from typing import get_type_hints

    hints = get_type_hints(cls, include_extras=True)
    out = {}
    for f in fields(cls):
        if f.name in skip:
            continue
        meta = getattr(hints[f.name], "__metadata__", ())
        if not meta or not callable(meta[0]):
            raise TypeError(f"{cls.__name__}.{f.name}: a wire field needs Annotated[type, check]")
        out[f.name] = meta[0]
    return out
