"""The local planes' per-cell work compiled (numba): the returns' moments summed into
their cells in one pass, and the 3x3 normal equations solved cell by cell.

model.ground's NumPy code (nine weighted bincounts, then the cofactor solve over the
cells with enough returns) written out return by return and cell by cell, with the same
operations in the same order and without fast-math: the sums and the planes equal the
NumPy path's to the last bit (tests/test_model.py compares them), which stays the
reference (``[compute] kernels = "numpy"``, model.ground.GroundParams.kernels). The
NumPy path makes some twenty temporaries of every return or
cell per call.

Compiled on first use and cached on disk (numba's cache, beside this file or under
NUMBA_CACHE_DIR).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def moments(pidx, dx, dy, z, w, size):
    """Per-cell sums (rows: w, w dx, w dy, w dx^2, w dx dy, w dy^2, w z, w z dx,
    w z dy) over the returns at cell ``pidx`` (in the returns' order, as bincount)."""
    out = np.zeros((9, size))
    for i in range(pidx.size):
        k = pidx[i]
        wi = w[i]
        wz = wi * z[i]
        wdx = wi * dx[i]
        wdy = wi * dy[i]
        out[0, k] += wi
        out[1, k] += wdx
        out[2, k] += wdy
        out[3, k] += wdx * dx[i]
        out[4, k] += wdx * dy[i]
        out[5, k] += wdy * dy[i]
        out[6, k] += wz
        out[7, k] += wz * dx[i]
        out[8, k] += wz * dy[i]
    return out


@numba.njit(cache=True, nogil=True)
def plane_solve(n_, sx_, sy_, sxx_, sxy_, syy_, sz_, sxz_, syz_, core, min_weight, cell4, z_ref):
    """The plane z = a X + b Y + c at every cell of ``core`` whose window weight is at
    least ``min_weight``, from its window sums (float32, flat); NaN elsewhere and where
    the determinant is below 1e-6 n^3 cell^4."""
    size = core.size
    a = np.full(size, np.nan)
    b = np.full(size, np.nan)
    c = np.full(size, np.nan)
    for i in range(size):
        if not core[i] or not n_[i] >= min_weight:
            continue
        n = np.float64(n_[i])
        sx = np.float64(sx_[i])
        sy = np.float64(sy_[i])
        sxx = np.float64(sxx_[i])
        sxy = np.float64(sxy_[i])
        syy = np.float64(syy_[i])
        rz = np.float64(sz_[i])
        rxz = np.float64(sxz_[i])
        ryz = np.float64(syz_[i])
        c11 = syy * n - sy * sy
        c12 = sx * sy - sxy * n
        c13 = sxy * sy - sx * syy
        c22 = sxx * n - sx * sx
        c23 = sxy * sx - sxx * sy
        c33 = sxx * syy - sxy * sxy
        det = sxx * c11 + sxy * c12 + sx * c13
        if not abs(det) > 1e-6 * n**3.0 * cell4:
            continue
        inv = 1.0 / det
        a[i] = (c11 * rxz + c12 * ryz + c13 * rz) * inv
        b[i] = (c12 * rxz + c22 * ryz + c23 * rz) * inv
        c[i] = (c13 * rxz + c23 * ryz + c33 * rz) * inv + z_ref
    return a, b, c
