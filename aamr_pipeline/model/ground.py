"""Ground extraction: the returns cleared of grass and trunks, and the ground's height
at every cell from the ground returns around it.

Pure functions, arrays in and arrays out (ENU m, float64):

1. Bin the returns into cells (``cell_m``, 5 cm by default): per cell the count, the
   lowest return and the spread (highest minus lowest return).
2. Vegetation and obstacles: the lowest return of a cell standing more than
   ``max_above_m`` over the morphological opening (erosion then dilation with a flat
   ``window_m`` window) of the lowest-return surface is not ground — grass tufts and
   trunks are narrower than the window, while slopes and bumps wider than it survive
   an opening unchanged.
3. Steps: a cell more than ``max_step_m`` above every valid neighbour is rejected
   (trunk bases, posts). Slopes (:func:`slope_test`): a cell higher above some ground
   within ``slope_reach_m`` than ``max_step_m`` plus ``max_slope`` times the distance
   is rejected (a canopy or grass patch wider than the window whose own ground was not
   seen, at the ends of a run). Islands (:func:`unverified_islands`): a small island of
   data far from the rest has nothing to test it against and is labelled unverified
   (no height).
4. Holes: cells without data are filled from their neighbours only where at least
   ``fill_min_neighbours`` of the 8 neighbours have data, ``fill_passes`` times — gaps of
   up to ``fill_passes`` cells between scan lines are bridged, occlusion shadows are not.
   Filled cells are labelled. A light Gaussian smoothing (``smooth_cells``) gives the
   first surface, which decides which returns may be ground.
5. Heights (``estimator = "fit"``, :func:`fit_ground`): scan lines levelled against
   their neighbours, then a robust Gaussian-weighted local plane through the ground
   returns around every cell, refitted without the returns above its band, and a
   residual pass (twicing). ``estimator = "lowest"`` keeps the first surface.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

from .contacts import HeightGrid

# Cell labels in the `label` layer.
EMPTY, GROUND, FILLED, REJECTED_ABOVE, REJECTED_STEP, UNVERIFIED = 0, 1, 2, 3, 4, 5
LABEL_NAMES = {
    EMPTY: "empty",
    GROUND: "ground",
    FILLED: "filled",
    REJECTED_ABOVE: "rejected_above_ground",
    REJECTED_STEP: "rejected_step",
    UNVERIFIED: "unverified",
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
    max_slope: float = 0.7  # the slope test (0: none), :func:`slope_test`
    slope_reach_m: float = 4.0
    island_min_m2: float = 2.0  # the island test (0: none), :func:`unverified_islands`
    island_gap_m: float = 1.0
    reject: bool = True  # False: keep every lowest return (for comparisons)
    estimator: str = "fit"  # "fit": local planes through the ground returns; "lowest"
    fit_sigma_cells: float = 1.0  # Gaussian window of the local planes (sigma, cells)
    fit_iterations: int = 3
    fit_band_sigma: float = 2.5  # ground: at most this many robust sigmas above the plane
    fit_band_min_m: float = 0.005  # ... and at least this band
    fit_band_lines: int = 120  # robust sigma per group of this many scan lines; 0: grid-wide
    fit_min_weight: float = 0.5  # Gaussian-weighted returns in a window (1 at its centre)
    fit_twicing: bool = True  # add the residuals' own planes (cancels curvature bias)
    level_lines: bool = True  # level the scan lines (needs each return's scan index)
    level_prior_returns: float = 20.0
    level_sigma_cells: float = 3.0
    level_iterations: int = 3
    level_highpass_lines: float = 3.0  # keep the line-to-line part of the offsets
    # The local planes' moments and solve compiled (model.ground_kernels, numba), the
    # same to the last bit, or "numpy" (the reference) ([compute] kernels). Loading numba
    # in a command that has not loaded it costs more than the compiled planes save on
    # one grid (`aamr model` of the bundled sample alone took 1.43x as long); the
    # replay's ground model, which redoes grids many times a second, gains.
    kernels: str = "compiled"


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
    """Per-cell count, lowest and highest return, and where the lowest one lies (the
    first of equally low ones in the input's order); vectorised, unbuffered minimum and
    maximum per cell. Returns (counts, lowest, highest, x_low, y_low)."""
    ny, nx = shape
    size = nx * ny
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    ix = np.floor((x - x0) / cell_m + 0.5).astype(np.int64)
    iy = np.floor((y - y0) / cell_m + 0.5).astype(np.int64)
    inside = (ix >= 0) & (iy >= 0) & (ix < nx) & (iy < ny)
    cid = (iy * nx + ix)[inside]
    zz = np.asarray(z, dtype=float)[inside]
    xx, yy = x[inside], y[inside]
    counts = np.bincount(cid, minlength=size).astype(np.int32)
    low = np.full(size, np.inf)
    np.minimum.at(low, cid, zz)
    high = np.full(size, -np.inf)
    np.maximum.at(high, cid, zz)
    at_low = np.flatnonzero(zz == low[cid])
    first = np.full(size, cid.size)
    np.minimum.at(first, cid[at_low], at_low)
    has = counts > 0
    out = [np.full(size, np.nan) for _ in range(4)]
    out[0][has] = low[has]
    out[1][has] = high[has]
    out[2][has] = xx[first[has]]
    out[3][has] = yy[first[has]]
    lowest, highest, x_low, y_low = (a.reshape(shape) for a in out)
    return counts.reshape(shape), lowest, highest, x_low, y_low


def _opening(z: np.ndarray, size: int) -> np.ndarray:
    """Grey opening of a surface with holes (NaN): erosion then dilation, flat window."""
    ero = ndimage.minimum_filter(np.where(np.isnan(z), np.inf, z), size=size, mode="nearest")
    ero = np.where(np.isinf(ero), -np.inf, ero)
    return ndimage.maximum_filter(ero, size=size, mode="nearest")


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


def _cv2():
    """OpenCV, one thread per call: the model stage runs its tiles on threads of its
    own."""
    import cv2

    if cv2.getNumThreads() != 1:
        cv2.setNumThreads(1)
    return cv2


def _gaussian_taps(sigma_cells: float) -> np.ndarray:
    """The normalised Gaussian taps of scipy.ndimage.gaussian_filter (out to 4 sigma)."""
    radius = int(4.0 * sigma_cells + 0.5)
    i = np.arange(-radius, radius + 1, dtype=float)
    g = np.exp(-0.5 / sigma_cells**2 * i**2)
    return g / g.sum()


def _fill_and_smooth(ground: np.ndarray, label: np.ndarray, p: GroundParams) -> np.ndarray:
    """Bounded hole filling (labels FILLED in place) and smoothing over data cells."""
    cv2 = _cv2()

    def box(a):  # the sum over the 3x3 neighbourhood, zero beyond the grid
        return cv2.filter2D(a, cv2.CV_64F, k, borderType=cv2.BORDER_CONSTANT)

    ground = ground.copy()
    k = np.ones((3, 3))
    for _ in range(p.fill_passes):
        have = np.isfinite(ground)
        num = box(np.where(have, ground, 0.0))
        den = box(have.astype(float))
        fill = ~have & (den >= p.fill_min_neighbours) & (label != REJECTED_STEP)
        fill &= label != UNVERIFIED
        if not fill.any():
            break
        ground = np.where(fill, num / np.maximum(den, 1.0), ground)
        label[fill & ((label == EMPTY) | (label == REJECTED_ABOVE))] = FILLED
    if p.smooth_cells <= 0:
        return ground
    have = np.isfinite(ground)
    g = _gaussian_taps(p.smooth_cells)

    def smooth(a):
        return cv2.sepFilter2D(a, cv2.CV_64F, g, g, borderType=cv2.BORDER_CONSTANT)

    num = smooth(np.where(have, ground, 0.0))
    den = smooth(have.astype(float))
    return np.where(have, num / np.maximum(den, 1e-12), np.nan)


def finish(steps):
    """Run a generator of steps (:func:`build_dem_steps`) to its end; its result."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


def build_dem(
    x, y, z, x0: float, y0: float, shape: tuple[int, int], p: GroundParams, line=None
) -> Dem:
    """The ground grid of the returns (x, y, z) over ``shape`` cells from (x0, y0)."""
    return finish(build_dem_steps(x, y, z, x0, y0, shape, p, line))


def build_dem_steps(
    x, y, z, x0: float, y0: float, shape: tuple[int, int], p: GroundParams, line=None
):
    """:func:`build_dem` as a generator: it yields between its steps (the first
    surface, each iteration of the fit) and returns the Dem, so that a loop with a
    deadline can spread one grid over several cycles (replay.ground)."""
    counts, lowest, highest, x_low, y_low = cell_statistics(x, y, z, x0, y0, p.cell_m, shape)
    yield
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
        if p.max_slope > 0:
            high = slope_test(ground, p)
            label[high] = REJECTED_ABOVE
            ground[high] = np.nan
        if p.island_min_m2 > 0:
            alone = unverified_islands(ground, p)
            label[alone] = UNVERIFIED
            ground[alone] = np.nan
    # The lowest return lies anywhere in its cell; on a slope that is up to
    # slope * cell / 2 off the cell centre's height. Move it to the centre along the
    # local gradient of a first estimate, then fill and smooth again.
    yield
    first = _fill_and_smooth(ground, label.copy(), p)
    yield
    gy, gx = np.gradient(first, p.cell_m)
    ny, nx = shape
    xc = x0 + np.arange(nx)[None, :] * p.cell_m
    yc = y0 + np.arange(ny)[:, None] * p.cell_m
    corr = np.nan_to_num(gx * (xc - x_low)) + np.nan_to_num(gy * (yc - y_low))
    heights = _fill_and_smooth(ground + corr, label, p)
    if p.estimator == "fit":
        yield
        heights = yield from fit_ground_steps(x, y, z, x0, y0, heights, p, line)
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


def _half(sigma_cells: float) -> int:
    """How many cells either side the taps of :func:`_kernel` reach."""
    return max(1, int(np.ceil(2.5 * sigma_cells)))


def _kernel(sigma_cells: float, power: int) -> np.ndarray:
    """Taps g(i) i^power of a Gaussian truncated at 2.5 sigma (i in cells)."""
    half = _half(sigma_cells)
    i = np.arange(-half, half + 1, dtype=float)
    return np.exp(-0.5 * (i / sigma_cells) ** 2) * i**power


def _window_sums(m: dict, sigma_cells: float, c: float | np.float32) -> dict:
    """The Gaussian-window sums of the returns' moments around every cell centre.

    ``m`` holds per-cell sums of w, w dx, w dy, w dx^2, w dx dy, w dy^2, w z, w z dx,
    w z dy (offsets from each return's own cell centre). Around a cell, a return of
    the cell (i, j) cells away lies at X = dx + i c, Y = dy + j c, so each window sum
    is a sum of separable correlations with the taps g(i) i^p (x along axis 1) times
    g(j) j^q (y along axis 0), zero beyond the array (OpenCV's filter2D, a few times
    faster than scipy.ndimage.correlate1d); the x passes that share a y pass are added
    first. The sums are float32 (three times faster than float64): the moments are of
    offsets within a window and of heights about a reference near them
    (:func:`_local_planes`), so the rounding stays below a micrometre.
    """
    cv2 = _cv2()
    k = [_kernel(sigma_cells, n).astype(np.float32) for n in range(3)]
    kx = [t[None, :] for t in k]
    ky = [t[:, None] for t in k]
    m = {key: np.asarray(v, dtype=np.float32) for key, v in m.items()}
    c = np.float32(c)

    def X(a, p):
        return cv2.filter2D(a, cv2.CV_32F, kx[p], borderType=cv2.BORDER_CONSTANT)

    def Y(a, q):
        return cv2.filter2D(a, cv2.CV_32F, ky[q], borderType=cv2.BORDER_CONSTANT)

    n0 = X(m["n"], 0)
    sy0 = X(m["sy"], 0)
    sz0 = X(m["sz"], 0)
    sxn = X(m["sx"], 0) + c * X(m["n"], 1)  # x-moment about the target column
    return {
        "N": Y(n0, 0),
        "SX": Y(sxn, 0),
        "SY": Y(sy0, 0) + c * Y(n0, 1),
        "SXX": Y(X(m["sxx"], 0) + 2 * c * X(m["sx"], 1) + c * c * X(m["n"], 2), 0),
        "SYY": Y(X(m["syy"], 0), 0) + 2 * c * Y(sy0, 1) + c * c * Y(n0, 2),
        "SXY": Y(X(m["sxy"], 0) + c * X(m["sy"], 1), 0) + c * Y(sxn, 1),
        "SZ": Y(sz0, 0),
        "SXZ": Y(X(m["sxz"], 0) + c * X(m["sz"], 1), 0),
        "SYZ": Y(X(m["syz"], 0), 0) + c * Y(sz0, 1),
    }


class _Bands:
    """The cells within ``half`` cells of a return, packed as bands of rows.

    The grid's rows are cut into bands of ``rows`` rows. A band with returns in its
    rows or within ``half`` rows of them keeps the columns from ``half`` left of the
    leftmost of those returns to ``half`` right of the rightmost one, plus a halo of
    ``half`` rows of its neighbours above and below. The bands lie side by side in
    rows of bands about :data:`_PACKED_WIDTH` columns wide, stacked into one array
    (zero where there is no return); each band's first and last ``half`` columns are
    zeros that keep it apart from the next. A correlation whose taps reach at most
    ``half`` cells gives on each band's own rows exactly what it gives on the whole
    grid. A bounding-box grid of a diagonal stretch of the path is mostly empty, so
    the bands hold a fraction of its cells; ``rows`` is the one of :data:`_BAND_ROWS`
    (or the whole grid) that gives the fewest cells.
    """

    def __init__(self, cid: np.ndarray, shape: tuple[int, int], half: int):
        ny, nx = shape
        has = np.bincount(cid, minlength=ny * nx).reshape(shape) > 0
        # numpy's stubs: any(axis=...) of an array of unknown rank might be a scalar
        occupied: np.ndarray = has.any(axis=1)  # type: ignore[assignment]
        lo = np.where(occupied, np.argmax(has, axis=1), nx)
        hi = np.where(occupied, nx - 1 - np.argmax(has[:, ::-1], axis=1), -1)
        best = None
        for rows in [r for r in _BAND_ROWS if half <= r < ny] + [ny]:
            ext = [slice(max(s - half, 0), s + rows + half) for s in range(0, ny, rows)]
            band = np.array([k for k, e in enumerate(ext) if occupied[e].any()], dtype=np.int64)
            c0 = np.array([lo[ext[k]].min() - half for k in band], dtype=np.int64)
            c1 = np.array([hi[ext[k]].max() + half for k in band], dtype=np.int64)
            size = (rows + 2 * half) * int((c1 - c0 + 1).sum())
            if best is None or size < best[0]:
                best = (size, rows, band, c0, c1 - c0 + 1)
        assert best is not None  # the last candidate, ny rows, is always tried
        _, self.rows, self.band, self.c0, self.width = best
        self.half, self.nx, self.shape = half, nx, shape
        # Rows of bands: each band's first packed row and column.
        n_rows = self.rows + 2 * half
        limit = max(_PACKED_WIDTH, int(self.width.max()))
        self.row0 = np.zeros(self.band.size, dtype=np.int64)
        self.col0 = np.zeros(self.band.size, dtype=np.int64)
        g, at = 0, 0
        for k, w in enumerate(self.width):
            if at + w > limit:
                g, at = g + 1, 0
            self.row0[k], self.col0[k] = g * n_rows, at
            at += w
        width = max(int((self.col0 + self.width)[self.row0 == r].max()) for r in set(self.row0))
        self.packed = ((g + 1) * n_rows, width)
        self._index = np.full(-(-ny // self.rows), -1)
        self._index[self.band] = np.arange(self.band.size)
        # Each band's own rows inside the grid, and their cells' flat index in the grid.
        core = np.zeros(self.packed, dtype=bool)
        cell = np.full(self.packed, -1, dtype=np.int64)
        i = np.arange(half, half + self.rows)[:, None]
        for k in range(self.band.size):
            j = np.arange(self.width[k])[None, :]
            row = self.band[k] * self.rows - half + i
            col = self.c0[k] + j
            inside = (row < ny) & (col >= 0) & (col < nx)
            region = (
                slice(self.row0[k] + half, self.row0[k] + half + self.rows),
                slice(self.col0[k], self.col0[k] + self.width[k]),
            )
            core[region] = inside
            cell[region] = np.where(inside, row * nx + col, -1)
        self.core = core.ravel()
        self.cell = cell.ravel()

    def of_cells(self, cid: np.ndarray) -> np.ndarray:
        """The packed index (flat) of the grid cells ``cid`` (flat) in their own band."""
        r, c = np.divmod(cid, self.nx)
        b = r // self.rows
        k = self._index[b]
        row = self.row0[k] + r - b * self.rows + self.half
        return row * self.packed[1] + self.col0[k] + c - self.c0[k]

    def sums(self, pidx: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """Per-cell sums (packed) of ``weights`` over the returns at packed indices
        ``pidx``, the halos copied from the neighbouring bands' own rows."""
        out = np.bincount(pidx, weights=weights, minlength=self.core.size)
        return self.halos(out.reshape(self.packed))

    def halos(self, out: np.ndarray) -> np.ndarray:
        """``out`` (per-cell sums on the bands' own rows, packed, any leading axes) with
        each band's halo rows copied from its neighbours' own rows, in place."""
        h, rows = self.half, self.rows
        for k in range(1, self.band.size):
            if self.band[k] != self.band[k - 1] + 1:
                continue
            # k's top halo is k-1's last rows and k-1's bottom halo is k's first rows;
            # the returns there lie within both bands' columns.
            s0 = max(self.c0[k], self.c0[k - 1])
            s1 = min(self.c0[k] + self.width[k], self.c0[k - 1] + self.width[k - 1])
            if s1 <= s0:
                continue
            a = slice(self.col0[k] + s0 - self.c0[k], self.col0[k] + s1 - self.c0[k])
            b = slice(
                self.col0[k - 1] + s0 - self.c0[k - 1], self.col0[k - 1] + s1 - self.c0[k - 1]
            )
            ra, rb = self.row0[k], self.row0[k - 1]
            out[..., ra : ra + h, a] = out[..., rb + rows : rb + rows + h, b]
            out[..., rb + rows + h : rb + rows + 2 * h, b] = out[..., ra + h : ra + 2 * h, a]
        return out

    def to_grid(self, values: np.ndarray) -> np.ndarray:
        """Packed values (flat) on the grid, NaN on the cells the bands do not hold."""
        out = np.full(self.shape[0] * self.shape[1], np.nan)
        out[self.cell[self.core]] = values[self.core]
        return out.reshape(self.shape)


# Band heights :class:`_Bands` tries (rows).
_BAND_ROWS = (16, 24, 32, 48, 64, 96, 128, 192, 256)
# About how wide :class:`_Bands` packs its rows of bands (columns): OpenCV filters
# arrays a thousand or two columns wide fastest, two to four times faster than a few
# thousand.
_PACKED_WIDTH = 1536


def _local_planes(bands: _Bands, pidx, dx, dy, z, w, p: GroundParams, compiled=None):
    """Weighted least-squares plane z = a X + b Y + c around every cell centre through
    the returns of the cells within the Gaussian window (X, Y from the centre).

    ``pidx`` is each return's cell in ``bands`` (:meth:`_Bands.of_cells`), dx, dy its
    offset from that cell's centre. Per-cell moments of the returns are moved to each
    target cell's centre by expanding X = dx + i cell, Y = dy + j cell, so every window
    sum is a separable convolution (:func:`_window_sums`). The 3x3 normal equations
    are solved in closed form (cofactors of the symmetric matrix) on the cells with
    enough returns only. Returns (a, b, c), flat over the packed bands, NaN where the
    window's Gaussian-weighted count of returns is below ``fit_min_weight`` (a return
    at the centre counts 1), where they do not span a plane and off the bands' own
    rows. ``compiled`` (default: ``p.kernels`` is "compiled"): the moments and the solve in
    model.ground_kernels (numba), the same to the last bit; False: the NumPy reference.
    """

    # Heights about a reference within the returns' range: the window sums are float32.
    z_ref = 0.5 * (float(np.min(z)) + float(np.max(z))) if z.size else 0.0
    z = z - z_ref
    if p.kernels == "compiled" if compiled is None else compiled:
        from .ground_kernels import moments, plane_solve

        sums = moments(pidx, dx, dy, z, w, bands.core.size)
        sums = bands.halos(sums.reshape((9, *bands.packed))).astype(np.float32)
        S = _window_sums(dict(zip(_MOMENTS, sums, strict=True)), p.fit_sigma_cells, p.cell_m)
        # mypy cannot match a star argument of unknown length against a jitted signature
        return plane_solve(  # type: ignore[call-arg]
            *(S[key].ravel() for key in _WINDOW_SUMS),
            bands.core,
            p.fit_min_weight,
            p.cell_m**4,
            z_ref,
        )

    def cells(v):
        return bands.sums(pidx, v)

    wz, wdx, wdy = w * z, w * dx, w * dy
    m = {
        "n": cells(w),
        "sx": cells(wdx),
        "sy": cells(wdy),
        "sxx": cells(wdx * dx),
        "sxy": cells(wdx * dy),
        "syy": cells(wdy * dy),
        "sz": cells(wz),
        "sxz": cells(wz * dx),
        "syz": cells(wz * dy),
    }
    S = _window_sums(m, p.fit_sigma_cells, p.cell_m)
    on = np.flatnonzero(bands.core & (S["N"].ravel() >= p.fit_min_weight))
    g = {key: v.ravel()[on].astype(np.float64) for key, v in S.items()}
    n, sx, sy, sxx, sxy, syy = (g[key] for key in ("N", "SX", "SY", "SXX", "SXY", "SYY"))
    # Cofactors of [[sxx, sxy, sx], [sxy, syy, sy], [sx, sy, n]] (symmetric).
    c11 = syy * n - sy * sy
    c12 = sx * sy - sxy * n
    c13 = sxy * sy - sx * syy
    c22 = sxx * n - sx * sx
    c23 = sxy * sx - sxx * sy
    c33 = sxx * syy - sxy * sxy
    det = sxx * c11 + sxy * c12 + sx * c13
    good = np.abs(det) > 1e-6 * n**3 * p.cell_m**4
    inv = np.where(good, 1.0 / np.where(good, det, 1.0), np.nan)
    rz, rxz, ryz = g["SZ"], g["SXZ"], g["SYZ"]
    size = bands.core.size
    a, b, c = (np.full(size, np.nan) for _ in range(3))
    a[on] = (c11 * rxz + c12 * ryz + c13 * rz) * inv
    b[on] = (c12 * rxz + c22 * ryz + c23 * rz) * inv
    c[on] = (c13 * rxz + c23 * ryz + c33 * rz) * inv + z_ref
    return a, b, c


def load_compiled_kernels() -> None:
    """The local planes' compiled moments and solve (``kernels = "compiled"``) loaded
    now (from numba's cache, or compiled once) so that the first grid does not pay for
    it: the replay's ground model, before its loop starts."""
    from .ground_kernels import moments, plane_solve

    one = np.zeros(1)
    moments(np.zeros(1, dtype=np.int64), one, one, one, one, 1)
    f = np.zeros(1, dtype=np.float32)
    plane_solve(f, f, f, f, f, f, f, f, f, np.zeros(1, dtype=bool), 0.5, 1.0, 0.0)


# The per-cell moments (model.ground_kernels.moments' rows) and the window sums, in the
# compiled solve's order.
_MOMENTS = ("n", "sx", "sy", "sxx", "sxy", "syy", "sz", "sxz", "syz")
_WINDOW_SUMS = ("N", "SX", "SY", "SXX", "SXY", "SYY", "SZ", "SXZ", "SYZ")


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


def _level_lines(cid, dx, dy, z, line, shape, p: GroundParams, blocks=None):
    """z with every scan line moved by its mean residual against wider local planes
    (``level_sigma_cells``), iterated; a line's own share of the planes is small there."""
    _, lid = np.unique(line, return_inverse=True)
    wide = replace(p, fit_sigma_cells=p.level_sigma_cells)
    bands = _Bands(cid, shape, _half(wide.fit_sigma_cells))
    pidx = bands.of_cells(cid)
    yield
    w = np.ones(z.size)
    for _ in range(p.level_iterations):
        a, b, c = _local_planes(bands, pidx, dx, dy, z, w, wide)
        r = z - (c[pidx] + a[pidx] * dx + b[pidx] * dy)
        fin = np.isfinite(r)
        band = residual_bands(r, fin & (w > 0), blocks, wide)
        w = (fin & (np.abs(r) <= band)).astype(float)
        num = np.bincount(lid, weights=np.where(w > 0, r, 0.0))
        den = np.bincount(lid, weights=w) + p.level_prior_returns
        off = num / den
        # Keep what changes from line to line: the terrain's own misfit to the planes
        # varies slowly along the run, the INS's high-rate noise does not.
        off = off - ndimage.gaussian_filter1d(off, p.level_highpass_lines, mode="nearest")
        z = z - off[lid]
        yield
    return z


def fit_ground(x, y, z, x0: float, y0: float, first: np.ndarray, p: GroundParams, line=None):
    """:func:`fit_ground_steps` run to its end."""
    return finish(fit_ground_steps(x, y, z, x0, y0, first, p, line))


def fit_ground_steps(x, y, z, x0: float, y0: float, first: np.ndarray, p: GroundParams, line=None):
    """Heights at the cell centres from the ground returns around them.

    ``first`` is the surface of the lowest returns (rejected, filled, smoothed); the
    returns within ``max_above_m`` above it are the candidates. A Gaussian-weighted
    local plane through them is fitted around every cell; returns more than the band
    (``fit_band_sigma`` robust sigmas of the residuals, at least ``fit_band_min_m``)
    above their cell's plane are dropped (grass blades, the lower edge of a trunk) and
    the planes refitted, ``fit_iterations`` times. A last pass fits the residuals and
    adds them (twicing), which removes the smoothing's bias on curved ground to second
    order. Cells the fit cannot answer keep ``first``.

    ``line`` (the scan index of every return, optional) levels the scan lines: a
    push-broom line is registered with one interpolated INS pose, so the INS's
    high-rate position noise lifts or lowers the whole line; each iteration moves
    every line by the mean residual of its in-band returns against the planes of its
    neighbours (shrunk towards 0 for lines with few returns, ``level_prior_returns``).
    """
    shape = first.shape
    ny, nx = shape
    grid = HeightGrid(first, x0, y0, p.cell_m)
    h0, ok0 = grid.sample(x, y)
    cand = ok0 & (z - h0 < p.max_above_m) & (z - h0 > -3 * p.max_above_m) if p.reject else ok0
    xs, ys, zs = (np.asarray(v, dtype=float)[cand] for v in (x, y, z))
    if xs.size < 3:
        return first
    fx = (xs - x0) / p.cell_m
    fy = (ys - y0) / p.cell_m
    ix = np.clip(np.floor(fx + 0.5).astype(np.int64), 0, nx - 1)
    iy = np.clip(np.floor(fy + 0.5).astype(np.int64), 0, ny - 1)
    dx = (fx - ix) * p.cell_m
    dy = (fy - iy) * p.cell_m
    cid = iy * nx + ix
    blocks = band_blocks(None if line is None else np.asarray(line)[cand], p)
    yield
    if line is not None and p.level_lines:
        zs = yield from _level_lines(cid, dx, dy, zs, np.asarray(line)[cand], shape, p, blocks)
    bands = _Bands(cid, shape, _half(p.fit_sigma_cells))
    pidx = bands.of_cells(cid)
    w = np.ones(xs.size)
    for _ in range(max(1, p.fit_iterations)):
        a, b, c = _local_planes(bands, pidx, dx, dy, zs, w, p)
        r = zs - (c[pidx] + a[pidx] * dx + b[pidx] * dy)
        fin = np.isfinite(r)
        if not fin.any():
            return first
        band = residual_bands(r, fin & (w > 0), blocks, p) if p.reject else np.inf
        w = (fin & (r <= band)).astype(float)
        yield
    if p.fit_twicing:  # the residuals' own local planes, added back
        r0 = np.where(np.isfinite(r), r, 0.0)
        _, _, cr = _local_planes(bands, pidx, dx, dy, r0, w, p)
        c = c + np.nan_to_num(cr)
    out = bands.to_grid(c)
    return np.where(np.isfinite(out) & np.isfinite(first), out, first)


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
