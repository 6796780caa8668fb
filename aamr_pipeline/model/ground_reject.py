"""What is not ground: the tests of the cells' lowest returns (the opening's
vegetation and obstacles, the steps, the slopes, the unverified islands; labelled by
model.ground) and the band above the local planes within which a return is ground (a
robust sigma of the residuals per group of scan lines).

Pure functions, arrays in and arrays out (ENU m, float64).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

from .ground_grid import _cv2

if TYPE_CHECKING:
    from .ground import GroundParams


def _opening(z: np.ndarray, size: int) -> np.ndarray:
    """Grey opening of a surface with holes (NaN): erosion then dilation, flat window."""
    ero = ndimage.minimum_filter(np.where(np.isnan(z), np.inf, z), size=size, mode="nearest")
    ero = np.where(np.isinf(ero), -np.inf, ero)
    return ndimage.maximum_filter(ero, size=size, mode="nearest")


def step_test(ground: np.ndarray, p: GroundParams) -> np.ndarray:
    """The cells above all of their valid 8-neighbours by more than ``max_step_m``
    (trunk bases, posts)."""
    padded = np.where(np.isnan(ground), np.inf, ground)
    fp = np.ones((3, 3), dtype=bool)
    fp[1, 1] = False
    lowest_neighbour = ndimage.minimum_filter(padded, footprint=fp, mode="nearest")
    return (
        np.isfinite(ground)
        & np.isfinite(lowest_neighbour)
        & (ground - lowest_neighbour > p.max_step_m)
    )


# The blocks of the slope test (m).
_SLOPE_BLOCK_M = 0.2


def slope_test(ground: np.ndarray, p: GroundParams) -> np.ndarray:
    """The cells that stand higher above some ground within ``slope_reach_m`` than
    ``max_step_m`` plus a slope of ``max_slope`` over the distance between them: the
    canopy or the grass of a patch wider than the opening's window, whose own ground
    was not seen but the ground beside it was (the ends of a run, seen from one side).

    On blocks of about 20 cm (the median of their cells' lowest returns, which a lone
    low return does not move), the lowest cone of slope ``max_slope`` over the blocks
    (a chamfer propagation, which overestimates distances and so rejects no more than
    the exact cone would); each cell is compared with its block's cone, plus the
    slope over a block's diagonal."""
    k = max(1, int(round(_SLOPE_BLOCK_M / p.cell_m)))
    ny, nx = ground.shape
    by, bx = -(-ny // k), -(-nx // k)
    pad = np.full((by * k, bx * k), np.nan)
    pad[:ny, :nx] = ground
    blocks = pad.reshape(by, k, bx, k).transpose(0, 2, 1, 3).reshape(by * bx, k * k)
    have = np.isfinite(blocks).any(axis=1)
    med = np.full(by * bx, np.inf)
    if have.any():
        med[have] = np.nanmedian(blocks[have], axis=1)
    cone = med.reshape(by, bx)
    c = k * p.cell_m
    cross = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], dtype=bool)
    diag = np.array([[1, 0, 1], [0, 0, 0], [1, 0, 1]], dtype=bool)
    rise, rise_diag = p.max_slope * c, p.max_slope * c * np.sqrt(2.0)
    for _ in range(int(np.ceil(p.slope_reach_m / c))):
        a = ndimage.minimum_filter(cone, footprint=cross, mode="constant", cval=np.inf)
        b = ndimage.minimum_filter(cone, footprint=diag, mode="constant", cval=np.inf)
        lower = np.minimum(cone, np.minimum(a + rise, b + rise_diag))
        if np.array_equal(lower, cone):
            break
        cone = lower
    under = np.repeat(np.repeat(cone, k, axis=0), k, axis=1)[:ny, :nx]
    return np.isfinite(ground) & (ground - under > p.max_step_m + rise_diag)


def unverified_islands(ground: np.ndarray, p: GroundParams) -> np.ndarray:
    """The cells of islands of data (8-connected across gaps of up to ``fill_passes``
    cells) smaller than ``island_min_m2`` (or than the largest one) that lie farther
    than ``island_gap_m`` from every larger island: nothing around them tests them
    (the opening, the slope test), so their lowest returns may be a canopy or a trunk
    whose ground was never seen (under the trees beside the start of a run)."""
    have = np.isfinite(ground)
    if not have.any():
        return have
    reach = max(1, p.fill_passes // 2)
    joined = ndimage.binary_dilation(have, structure=np.ones((3, 3), bool), iterations=reach)
    lab, n = ndimage.label(joined, structure=np.ones((3, 3), int))
    lab = np.where(have, lab, 0)
    area = np.bincount(lab.ravel(), minlength=n + 1) * p.cell_m**2
    area[0] = 0.0
    big = area[lab] >= min(p.island_min_m2, area.max())
    small = have & ~big
    if not small.any():
        return small
    cv2 = _cv2()
    dist = cv2.distanceTransform((~big).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return small & (dist * p.cell_m > p.island_gap_m)


def _band(r: np.ndarray, p: GroundParams) -> float:
    """How far above its plane a return may lie and still be ground (one band for all
    of ``r``)."""
    sigma = 1.4826 * np.median(np.abs(r - np.median(r))) if r.size else 0.0
    return max(p.fit_band_min_m, p.fit_band_sigma * sigma)


def band_blocks(line, p: GroundParams) -> tuple[np.ndarray, int] | None:
    """Each return's group for the band's robust sigma: its scan line's group of
    ``fit_band_lines`` consecutive lines (a strip across the whole corridor, mostly
    ground even where grass grows), numbered 0..n-1 in line order; None: one group, the
    whole grid (no scan indices, or ``fit_band_lines`` 0). A group's sigma depends only
    on the returns of its lines, so a grid that holds a whole group gives its returns
    the bands a grid over the whole run gives them."""
    if line is None or not p.fit_band_lines > 0:
        return None
    key = np.asarray(line, dtype=np.int64) // int(p.fit_band_lines)
    _, gid = np.unique(key, return_inverse=True)
    return gid.ravel(), (int(gid.max()) + 1 if gid.size else 0)


_MEDIAN_BIN_M = 1e-4  # the grouped medians' resolution (a tenth of a millimetre)
_MEDIAN_SPAN_M = 0.25  # ... over residuals within this of zero (beyond: the end bins)


def _group_median(
    v: np.ndarray, g: np.ndarray, n: int, lo: float = -_MEDIAN_SPAN_M, q: float = 0.5
):
    """The median of ``v`` in each group 0..n-1 of ``g`` (NaN for an empty group), from
    a histogram of ``_MEDIAN_BIN_M`` bins over [lo, _MEDIAN_SPAN_M], linear within
    the bin: two bincounts instead of a sort (a tile holds half a million returns)."""
    nb = int(round((_MEDIAN_SPAN_M - lo) / _MEDIAN_BIN_M))
    bi = np.clip(((v - lo) / _MEDIAN_BIN_M).astype(np.int64), 0, nb - 1)
    hist = np.bincount(g * nb + bi, minlength=n * nb).reshape(n, nb)
    cum = np.cumsum(hist, axis=1)
    half = q * cum[:, -1]
    k = np.argmax(cum >= half[:, None], axis=1)
    rows = np.arange(n)
    before = np.where(k > 0, cum[rows, np.maximum(k - 1, 0)], 0)
    inside = hist[rows, k]
    frac = np.where(inside > 0, (half - before) / np.maximum(inside, 1), 0.5)
    return np.where(cum[:, -1] > 0, lo + (k + frac) * _MEDIAN_BIN_M, np.nan)


def residual_bands(r: np.ndarray, use: np.ndarray, blocks, p: GroundParams):
    """The band of every return: :func:`_band` of the residuals ``r[use]`` of its line
    group (``blocks``, :func:`band_blocks`), or of all of them when ``blocks`` is None.
    A group without a residual in use gets the least band."""
    if blocks is None:
        return _band(r[use], p)
    gid, n = blocks
    g, v = gid[use], r[use]
    med = _group_median(v, g, n)
    mad = _group_median(np.abs(v - med[g]), g, n, lo=0.0)
    sigma = np.nan_to_num(1.4826 * mad)
    return np.maximum(p.fit_band_min_m, p.fit_band_sigma * sigma)[gid]
