"""Savitzky-Golay filtering in NumPy, as ``scipy.signal.savgol_filter``: importing
scipy.signal costs 0.8 s of every command that would use it (ingest's travelled
distance, the contact model's path derivatives)."""

from __future__ import annotations

import math

import numpy as np


def savgol(v, window: int, order: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """The Savitzky-Golay filter of ``v`` along its first axis: a polynomial of
    ``order`` fitted to each odd ``window`` of samples (``window`` <= len(v)), its
    ``deriv``-th derivative at the window's centre (samples ``delta`` apart). The first
    and last ``window // 2`` samples take the polynomial fitted to the first and last
    window, as ``scipy.signal.savgol_filter(v, window, order, deriv, delta, axis=0)``
    with its default edges (mode "interp")."""
    v = np.asarray(v, dtype=float)
    n, half = v.shape[0], window // 2
    u = np.arange(-half, half + 1, dtype=float)
    # Row j of the pseudo-inverse of the window's Vandermonde matrix: the weights that
    # give the fitted polynomial's coefficient of u^j.
    pinv = np.linalg.pinv(np.vander(u, order + 1, increasing=True))
    scale = 1.0 / delta**deriv
    windows = np.lib.stride_tricks.sliding_window_view(v, window, axis=0)  # (n-w+1, ..., w)
    out = np.empty_like(v)
    out[half : n - half] = (windows @ pinv[deriv]) * (math.factorial(deriv) * scale)
    # The deriv-th derivative of sum_j c_j u^j at the edge samples' u.
    powers = np.arange(order + 1)
    falling = np.array([math.perm(j, deriv) if j >= deriv else 0 for j in powers], dtype=float)
    for rows, first, at in ((slice(0, half), 0, u[:half]), (slice(n - half, n), -1, u[-half:])):
        coef = windows[first] @ pinv.T  # (..., order + 1): the edge window's polynomial
        D = falling * at[:, None] ** np.maximum(powers - deriv, 0)  # (half, order + 1)
        out[rows] = np.moveaxis(coef @ D.T, -1, 0) * scale
    return out
