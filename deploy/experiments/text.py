"""Numbers as the experiments' tables write them."""

from __future__ import annotations

import math


def number(x: object, digits: int = 3, unit: str = "", missing: str = "n/a") -> str:
    """A table cell: a float with `digits` decimals and `unit`; `missing` for None or a non-finite float;
    anything else as str(x)."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return missing
    return f"{x:.{digits}f}{unit}" if isinstance(x, float) else str(x)
