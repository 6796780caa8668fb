"""The ground's grid: its extent over the returns, the returns binned into its cells,
the corridor along the path, and the cells near the returns packed as bands of rows, on
which the local planes' window sums are correlations (model.ground).

Pure functions, arrays in and arrays out (ENU m, float64).
"""

from __future__ import annotations

import numpy as np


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


def _cv2():
    """OpenCV, one thread per call: the model stage runs its tiles on threads of its
    own."""
    import cv2

    if cv2.getNumThreads() != 1:
        cv2.setNumThreads(1)
    return cv2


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
    (model.ground._local_planes), so the rounding stays below a micrometre.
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
