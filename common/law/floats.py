"""numpy's results on the law's short vectors, bit for bit, in plain floats: dot, maximum, minimum, clip.

The law runs on 3-vectors, where each numpy call costs more than its arithmetic (docs/performance.md).
Elementwise +, -, *, / and sqrt are IEEE operations, the same in floats as in numpy; these four are the
ones whose numpy rules need spelling out.
"""

from __future__ import annotations

from collections.abc import Sequence


def dot(a: Sequence[float], b: Sequence[float]) -> float:
    """a @ b of two 3-vectors: the products added to 0.0 in index order, as numpy's (BLAS) dot adds them
    (so a sum of -0.0 products is +0.0)."""
    s = 0.0
    for x, y in zip(a, b, strict=True):
        s += x * y
    return s


def maximum(a: float, b: float) -> float:
    """np.maximum on two floats, signed zeros included: a NaN propagates, b when they compare equal."""
    return a if a > b or a != a else b


def minimum(a: float, b: float) -> float:
    """np.minimum on two floats, signed zeros included: a NaN propagates, b when they compare equal."""
    return a if a < b or a != a else b


def clip(v: float, lo: float, hi: float) -> float:
    """np.clip on one float, signed zeros included: a NaN propagates, v when it equals a bound."""
    if v != v:
        return v
    v = lo if v < lo else v
    return hi if v > hi else v
