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

from ..grid import HeightGrid
from .ground_grid import _Bands, _cv2, _half, _window_sums
from .ground_grid import cell_statistics as cell_statistics
from .ground_grid import corridor_mask as corridor_mask
from .ground_grid import grid_extent as grid_extent
from .ground_reject import _opening, step_test
from .ground_reject import band_blocks as band_blocks
from .ground_reject import residual_bands as residual_bands
from .ground_reject import slope_test as slope_test
from .ground_reject import unverified_islands as unverified_islands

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
        _reject(ground, label, p)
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


def _reject(ground: np.ndarray, label: np.ndarray, p: GroundParams) -> None:
    """The rejection tests (model.ground_reject) on the lowest-return surface
    ``ground``, one after the other: each labels its cells in ``label`` and clears them
    from ``ground`` (in place) before the next one runs."""
    size = max(3, int(round(p.window_m / p.cell_m)) | 1)
    above = (ground - _opening(ground, size)) > p.max_above_m
    label[above] = REJECTED_ABOVE
    ground[above] = np.nan
    # Step test: a cell above all of its valid 8-neighbours by more than max_step.
    step = step_test(ground, p)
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

    S = _window_sums(_cell_moments(bands, pidx, dx, dy, z, w), p.fit_sigma_cells, p.cell_m)
    return _solve_planes(S, bands.core, p, z_ref)


def _cell_moments(bands: _Bands, pidx, dx, dy, z, w) -> dict:
    """The NumPy reference of the per-cell moments of :func:`_local_planes` (packed,
    the halos copied): weighted bincounts of the returns at ``pidx``."""

    def cells(v):
        return bands.sums(pidx, v)

    wz, wdx, wdy = w * z, w * dx, w * dy
    return {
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


def _solve_planes(S: dict, core: np.ndarray, p: GroundParams, z_ref: float):
    """The NumPy reference of the solve of :func:`_local_planes`: the planes (a, b, c)
    of the window sums ``S`` on the cells of ``core`` with enough returns, by cofactors;
    heights back about ``z_ref``."""
    on = np.flatnonzero(core & (S["N"].ravel() >= p.fit_min_weight))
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
    size = core.size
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
