"""numpy's results on the law's short vectors, bit for bit, per element: dot, maximum, minimum, clip.

The law runs on 3-vectors, where each numpy call costs more than its arithmetic (docs/performance.md).
Elementwise +, -, *, / and sqrt are IEEE operations, the same per element as in numpy; these four are
the ones whose numpy rules need spelling out. Like every function of the law, they are plain
Python that numba can also compile (`register_jitable`), so common/law/compiled.py runs a tick of
them as one compiled call.
"""

from __future__ import annotations

from numba.extending import register_jitable


@register_jitable
def dot(a, b) -> float:
    """a @ b of two 3-vectors: the products added to 0.0 in index order, as numpy's (BLAS) dot adds them
    (so a sum of -0.0 products is +0.0)."""
    s = 0.0
    for i in range(len(a)):
        s += a[i] * b[i]
    return s


@register_jitable
def maximum(a: float, b: float) -> float:
    """np.maximum on two floats, signed zeros included: a NaN propagates, b when they compare equal."""
    return a if a > b or a != a else b


@register_jitable
def minimum(a: float, b: float) -> float:
    """np.minimum on two floats, signed zeros included: a NaN propagates, b when they compare equal."""
    return a if a < b or a != a else b


@register_jitable
def clip(v: float, lo: float, hi: float) -> float:
    """np.clip on one float, signed zeros included: a NaN propagates, v when it equals a bound."""
    if v != v:
        return v
    v = lo if v < lo else v
    return hi if v > hi else v
