"""A smooth 0-to-1 band used to shape alpha and phi near the tank bounds (paper footnote 2)."""

from __future__ import annotations

import math


def cosine_band(u: float) -> float:
    """0 for u <= 0, 1 for u >= 1, and (1 - cos(pi u)) / 2 between: C1-continuous, monotone."""
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return 0.5 * (1.0 - math.cos(math.pi * u))
