"""Numbers in messages: a value shown beside the threshold it failed must not read as equal to it."""

from __future__ import annotations

import math

__all__ = ["beside"]


def beside(value: float, limit: float, digits: int = 2) -> str:
    """``value`` with ``digits`` decimals, or as many more as it takes (up to 8) for the text
    to differ from ``limit``'s: a rejection reason ``conditioning 0.0198 < 0.02`` rather than
    ``conditioning 0.020 < 0.02``, which reads as false. Non-finite values as Python prints them."""
    value, limit = float(value), float(limit)
    if not math.isfinite(value):
        return str(value)
    for d in range(int(digits), 9):
        text = f"{value:.{d}f}"
        if value == limit or float(text) != limit:
            return text
    return repr(value)
