"""The contact model's second-order recursion compiled (numba), as
``scipy.signal.lfilter(b, a, x)`` for a filter of order 2: importing scipy.signal costs
0.8 s of every command that simulates, and the recursion runs on every horizon the
PFC's sensor preview holds, a few dozen samples, where a Python loop would cost more
than the step. Compiled on first use and cached on disk (numba's cache)."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _second_order(b0, b1, b2, a1, a2, x, y):
    z0 = 0.0
    z1 = 0.0
    for k in range(x.size):
        xk = x[k]
        yk = b0 * xk + z0
        z0 = b1 * xk + z1 - a1 * yk
        z1 = b2 * xk - a2 * yk
        y[k] = yk


def second_order(b, a, x) -> np.ndarray:
    """y with a0 y[k] = b0 x[k] + b1 x[k-1] + b2 x[k-2] - a1 y[k-1] - a2 y[k-2], at rest
    before the first sample (direct form II transposed, as lfilter)."""
    b = np.asarray(b, dtype=float) / a[0]
    a = np.asarray(a, dtype=float) / a[0]
    x = np.ascontiguousarray(x, dtype=float)
    y = np.empty_like(x)
    _second_order(b[0], b[1], b[2], a[1], a[2], x, y)
    return y
