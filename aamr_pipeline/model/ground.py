"""Ground extraction: a grid of the lowest returns, cleared of grass and trunks.

Pure functions, arrays in and arrays out (ENU m, float64):

1. Bin the returns into cells (``cell_m``, 5 cm by default): per cell the count, the
   lowest return and the spread (highest minus lowest return).
2. Vegetation and obstacles: the lowest return of a cell standing more than
   ``max_above_m`` over the morphological opening (erosion then dilation with a flat
   ``window_m`` window) of the lowest-return surface is not ground — grass tufts and
   trunks are narrower than the window, while slopes and bumps wider than it survive
   an opening unchanged.
3. Steps: a cell more than ``max_step_m`` above every valid neighbour is rejected
   (trunk bases, posts).
4. Holes: cells without data are filled from their neighbours only where at least
   ``fill_min_neighbours`` of the 8 neighbours have data, ``fill_passes`` times — gaps of
   up to ``fill_passes`` cells between scan lines are bridged, occlusion shadows are not.
   Filled cells are labelled.
5. Heights: a light Gaussian smoothing (``smooth_cells``) over data cells only, which
   averages the range noise that the max of a wheel's footprint would otherwise pick.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .contacts import HeightGrid

# Cell labels in the `label` layer.
EMPTY, GROUND, FILLED, REJECTED_ABOVE, REJECTED_STEP = 0, 1, 2, 3, 4
LABEL_NAMES = {
    EMPTY: "empty",
    GROUND: "ground",
    FILLED: "filled",
    REJECTED_ABOVE: "rejected_above_ground",
    REJECTED_STEP: "rejected_step",
}


@dataclass(frozen=True)
class GroundParams:
    cell_m: float = 0.05
    window_m: float = 0.40
    max_above_m: float = 0.05
    max_step_m: float = 0.15
    fill_passes: int = 4
    fill_min_neighbours: int = 2
    smooth_cells: float = 1.0
    reject: bool = True  # False: keep every lowest return (for comparisons)


@dataclass
class Dem:
    """The ground grid. heights[iy, ix] at (x0 + ix cell, y0 + iy cell) (cell centres)."""

    heights: np.ndarray  # float64, NaN where not valid
    counts: np.ndarray  # int32 returns per cell
    lowest: np.ndarray  # float64 lowest return per cell (NaN if none)
    spread: np.ndarray  # float32 highest minus lowest return
    label: np.ndarray  # uint8, see LABEL_NAMES
    x0: float
    y0: float
    cell_m: float

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.heights)

    def grid(self) -> HeightGrid:
        return HeightGrid(self.heights, self.x0, self.y0, self.cell_m)

    def layers(self) -> dict[str, np.ndarray]:
        """The grid as the layers of dem.npz (rundir.DEM_LAYERS)."""
        return {
            "heights": self.heights,
            "counts": self.counts,
            "spread": self.spread,
            "valid": self.valid,
            "label": self.label,
            "origin": np.array([self.x0, self.y0]),
        }

    def label_counts(self) -> dict[str, int]:
        return {LABEL_NAMES[k]: int(np.count_nonzero(self.label == k)) for k in LABEL_NAMES}


def cell_statistics(x, y, z, x0: float, y0: float, cell_m: float, shape: tuple[int, int]):
    """Per-cell count, lowest and highest return, and where the lowest one lies
    (vectorised: one sort). Returns (counts, lowest, highest, x_low, y_low)."""
    ny, nx = shape
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    ix = np.floor((x - x0) / cell_m + 0.5).astype(np.int64)
    iy = np.floor((y - y0) / cell_m + 0.5).astype(np.int64)
    inside = (ix >= 0) & (iy >= 0) & (ix < nx) & (iy < ny)
    cid = (iy * nx + ix)[inside]
    zz = np.asarray(z, dtype=float)[inside]
    xx, yy = x[inside], y[inside]
    order = np.lexsort((zz, cid))
    cs = cid[order]
    first = np.flatnonzero(np.concatenate([[True], cs[1:] != cs[:-1]])) if cs.size else cs
    last = np.concatenate([first[1:] - 1, [cs.size - 1]]) if cs.size else cs
    cells = cs[first]
    counts = np.zeros(nx * ny, dtype=np.int32)
    counts[cells] = (last - first + 1).astype(np.int32)
    out = [np.full(nx * ny, np.nan) for _ in range(4)]
    out[0][cells] = zz[order][first]
    out[1][cells] = zz[order][last]
    out[2][cells] = xx[order][first]
    out[3][cells] = yy[order][first]
    lowest, highest, x_low, y_low = (a.reshape(shape) for a in out)
    return counts.reshape(shape), lowest, highest, x_low, y_low


def _opening(z: np.ndarray, size: int) -> np.ndarray:
    """Grey opening of a surface with holes (NaN): erosion then dilation, flat window."""
    ero = ndimage.minimum_filter(np.where(np.isnan(z), np.inf, z), size=size, mode="nearest")
    ero = np.where(np.isinf(ero), -np.inf, ero)
    return ndimage.maximum_filter(ero, size=size, mode="nearest")


def _fill_and_smooth(ground: np.ndarray, label: np.ndarray, p: GroundParams) -> np.ndarray:
    """Bounded hole filling (labels FILLED in place) and smoothing over data cells."""
    ground = ground.copy()
    k = np.ones((3, 3))
    for _ in range(p.fill_passes):
        have = np.isfinite(ground)
        num = ndimage.convolve(np.where(have, ground, 0.0), k, mode="constant")
        den = ndimage.convolve(have.astype(float), k, mode="constant")
        fill = ~have & (den >= p.fill_min_neighbours) & (label != REJECTED_STEP)
        if not fill.any():
            break
        ground = np.where(fill, num / np.maximum(den, 1.0), ground)
        label[fill & ((label == EMPTY) | (label == REJECTED_ABOVE))] = FILLED
    if p.smooth_cells <= 0:
        return ground
    have = np.isfinite(ground)
    num = ndimage.gaussian_filter(np.where(have, ground, 0.0), p.smooth_cells, mode="constant")
    den = ndimage.gaussian_filter(have.astype(float), p.smooth_cells, mode="constant")
    return np.where(have, num / np.maximum(den, 1e-12), np.nan)


def build_dem(x, y, z, x0: float, y0: float, shape: tuple[int, int], p: GroundParams) -> Dem:
    counts, lowest, highest, x_low, y_low = cell_statistics(x, y, z, x0, y0, p.cell_m, shape)
    label = np.where(counts > 0, GROUND, EMPTY).astype(np.uint8)
    ground = lowest.copy()
    if p.reject:
        size = max(3, int(round(p.window_m / p.cell_m)) | 1)
        above = (ground - _opening(ground, size)) > p.max_above_m
        label[above] = REJECTED_ABOVE
        ground[above] = np.nan
        # Step test: a cell above all of its valid 8-neighbours by more than max_step.
        padded = np.where(np.isnan(ground), np.inf, ground)
        fp = np.ones((3, 3), dtype=bool)
        fp[1, 1] = False
        lowest_neighbour = ndimage.minimum_filter(padded, footprint=fp, mode="nearest")
        step = (
            np.isfinite(ground)
            & np.isfinite(lowest_neighbour)
            & (ground - lowest_neighbour > p.max_step_m)
        )
        label[step] = REJECTED_STEP
        ground[step] = np.nan
    # The lowest return lies anywhere in its cell; on a slope that is up to
    # slope * cell / 2 off the cell centre's height. Move it to the centre along the
    # local gradient of a first estimate, then fill and smooth again.
    first = _fill_and_smooth(ground, label.copy(), p)
    gy, gx = np.gradient(first, p.cell_m)
    ny, nx = shape
    xc = x0 + np.arange(nx)[None, :] * p.cell_m
    yc = y0 + np.arange(ny)[:, None] * p.cell_m
    corr = np.nan_to_num(gx * (xc - x_low)) + np.nan_to_num(gy * (yc - y_low))
    heights = _fill_and_smooth(ground + corr, label, p)
    return Dem(
        heights=heights,
        counts=counts,
        lowest=lowest,
        spread=(highest - lowest).astype(np.float32),
        label=label,
        x0=x0,
        y0=y0,
        cell_m=p.cell_m,
    )


def corridor_mask(x, y, traj_x, traj_y, half_width_m: float):
    """Returns within ``half_width_m`` of the trajectory (planar distance)."""
    from scipy.spatial import cKDTree

    step = max(1, int(len(traj_x) // 20000))
    tree = cKDTree(np.column_stack([traj_x[::step], traj_y[::step]]))
    d, _ = tree.query(np.column_stack([x, y]), distance_upper_bound=half_width_m)
    return np.isfinite(d)


def grid_extent(x, y, cell_m: float, pad_m: float = 0.5):
    x0 = np.floor((np.min(x) - pad_m) / cell_m) * cell_m
    y0 = np.floor((np.min(y) - pad_m) / cell_m) * cell_m
    nx = int(np.ceil((np.max(x) + pad_m - x0) / cell_m)) + 1
    ny = int(np.ceil((np.max(y) + pad_m - y0) / cell_m)) + 1
    return float(x0), float(y0), (ny, nx)
