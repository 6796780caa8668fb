"""The export's ground grid as a Cloud-Optimised GeoTIFF (rasterio, GDAL in its
wheel): north-up in the projected CRS at the grid's cell size, the ground's height and
the returns per cell."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..geodesy import ProjectedFrame

NODATA = np.float32(-9999.0)


def dem_raster_grid(frame: ProjectedFrame, tiles: list[dict]):
    """The north-up raster over the tiles in the projected CRS, at their cell size:
    (west, north, cell, width, height), on a lattice of the cell."""
    cell = float(tiles[0]["cell"])
    es, ns = [], []
    for t in tiles:
        ny, nx = t["heights"].shape
        x0, y0 = t["origin"]
        xs = x0 + np.array([0, nx - 1, 0, nx - 1]) * cell
        ys = y0 + np.array([0, 0, ny - 1, ny - 1]) * cell
        e, n, _ = frame.from_enu(xs, ys, np.zeros(4))
        es.append(e)
        ns.append(n)
    e, n = np.concatenate(es), np.concatenate(ns)
    west = np.floor(e.min() / cell - 2) * cell
    north = np.ceil(n.max() / cell + 2) * cell
    width = int(np.ceil((e.max() - west) / cell)) + 3
    height = int(np.ceil((north - n.min()) / cell)) + 3
    return west, north, cell, width, height


def _tile_window(frame, t, west, north, cell):
    """The raster rows and columns (row0, col0, rows, cols) that can fall in a tile."""
    ny, nx = t["heights"].shape
    x0, y0 = t["origin"]
    c = float(t["cell"])
    xs = x0 + np.array([-1, nx, -1, nx]) * c
    ys = y0 + np.array([-1, -1, ny, ny]) * c
    e, n, _ = frame.from_enu(xs, ys, np.zeros(4))
    c0 = max(int(np.floor((e.min() - west) / cell)), 0)
    r0 = max(int(np.floor((north - n.max()) / cell)), 0)
    c1 = int(np.ceil((e.max() - west) / cell))
    r1 = int(np.ceil((north - n.min()) / cell))
    return r0, c0, r1 - r0 + 1, c1 - c0 + 1


def _sample_tile(frame: ProjectedFrame, t: dict, e: np.ndarray, n: np.ndarray):
    """The tile's ground under projected points (e, n): (z, the height in the frame's
    vertical CRS, and the returns in the nearest cell), NaN / 0 where it has none. The
    ellipsoidal height h is found by iteration: the ENU point of (e, n, h) must lie on
    the tile's bilinear surface (its ENU x, y move with h by the distance over the
    Earth's radius, so three passes settle it far below a micrometre); z is h in the
    frame's vertical CRS. Only points near a cell with ground are converted: an affine
    fit of the exact conversion at the points' corners picks them (its error over a
    tile is far below the two cells of margin)."""
    from scipy import ndimage

    from ..grid import HeightGrid

    heights = np.where(t["valid"], t["heights"], np.nan)
    grid = HeightGrid(heights, float(t["origin"][0]), float(t["origin"][1]), float(t["cell"]))
    out_h, out_c = np.full(e.shape, np.nan), np.zeros(e.shape)
    if e.size == 0:
        return out_h, out_c
    corners = (
        np.array([e.min(), e.max(), e.min(), e.max()]),
        np.array([n.min(), n.min(), n.max(), n.max()]),
    )
    cx, cy, _ = frame.to_enu(*corners, np.full(4, frame.origin.h_m))
    A = np.column_stack([corners[0] - e.min(), corners[1] - n.min(), np.ones(4)])
    (ax, *_), (ay, *_) = (np.linalg.lstsq(A, v, rcond=None) for v in (cx, cy))
    P = np.column_stack([e - e.min(), n - n.min(), np.ones(e.size)])
    fx, fy = grid.grid_coords(P @ ax, P @ ay)
    near = ndimage.binary_dilation(t["valid"], iterations=2)
    ix, iy = np.rint(fx).astype(np.int64), np.rint(fy).astype(np.int64)
    ny, nx = heights.shape
    cand = (ix >= 0) & (iy >= 0) & (ix < nx) & (iy < ny)
    cand[cand] = near[iy[cand], ix[cand]]
    k = np.flatnonzero(cand)
    lat, lon = frame.geodetic(e[k], n[k])
    h = np.full(k.size, frame.origin.h_m)
    for _ in range(3):
        x, y, z = frame.enu_of_geodetic(lat, lon, h)
        zd, ok = grid.sample(x, y)
        h = h + np.where(ok, zd - z, 0.0)
    jx = np.rint((x - grid.x0) / grid.cell_m).astype(np.int64)
    jy = np.rint((y - grid.y0) / grid.cell_m).astype(np.int64)
    inside = (jx >= 0) & (jy >= 0) & (jx < nx) & (jy < ny)
    counts = np.zeros(k.size)
    counts[inside] = t["counts"][jy[inside], jx[inside]]
    out_h[k] = np.where(ok, frame.height(lat, lon, h), np.nan)
    out_c[k] = counts
    return out_h, out_c


def write_dem_cog(path: Path, frame: ProjectedFrame, tiles: list[dict], scratch: Path) -> dict:
    """The ground grid as a Cloud-Optimised GeoTIFF, north-up in the projected CRS at
    the grid's cell size, its 3D CRS in GeoTIFF keys (ProjectedGeoKey and VerticalGeoKey;
    ProjectedFrame.geotiff_wkt): band 1 the ground's height (m; z), band 2 the
    returns in the grid cell nearest each pixel; no-data -9999 in both where the grid
    has no ground. Each model tile fills the pixels no earlier tile filled. Tiled
    (512), deflated, with overviews (GDAL's COG driver), written from a sparse scratch
    GeoTIFF one tile window at a time."""
    import rasterio

    grid = dem_raster_grid(frame, tiles)
    west, north, cell, width, height = grid
    profile = _scratch_profile(frame, *grid)
    valid = 0
    # GDAL's block cache stays small: each window is written once.
    with rasterio.Env(GDAL_CACHEMAX=256), rasterio.open(scratch, "w+", **profile) as dst:
        for t in tiles:
            valid += _fill_tile(dst, frame, t, grid)
        dst.set_band_description(1, f"ground height: {frame.vertical}")
        dst.set_band_description(2, "returns in the nearest grid cell")
        # From the open scratch: its CRS as given (read back from the file, GDAL takes
        # the 3D form, which its GeoTIFF writer does not encode).
        _to_cog(dst, path)
    return {
        "width": width,
        "height": height,
        "cell_m": cell,
        "valid_pixels": valid,
        "west": west,
        "north": north,
    }


def _scratch_profile(frame: ProjectedFrame, west, north, cell, width: int, height: int) -> dict:
    """The scratch GeoTIFF's profile: two float32 bands, tiled (512), deflated, sparse."""
    from affine import Affine

    return dict(
        driver="GTiff",
        width=width,
        height=height,
        count=2,
        dtype="float32",
        crs=frame.geotiff_wkt(),
        transform=Affine(cell, 0.0, west, 0.0, -cell, north),
        nodata=float(NODATA),
        tiled=True,
        blockxsize=512,
        blockysize=512,
        compress="deflate",
        sparse_ok=True,
        BIGTIFF="IF_SAFER",
    )


def _fill_tile(dst, frame: ProjectedFrame, t: dict, grid) -> int:
    """The pixels of the open scratch ``dst`` (its raster ``grid``, :func:`dem_raster_grid`)
    that no earlier tile filled, from the tile ``t`` where it has ground; how many."""
    from rasterio.windows import Window

    west, north, cell, width, height = grid
    r0, c0, rows, cols = _tile_window(frame, t, west, north, cell)
    rows, cols = min(rows, height - r0), min(cols, width - c0)
    if rows <= 0 or cols <= 0:
        return 0
    win = Window(c0, r0, cols, rows)
    have = dst.read(window=win)
    free = have[0] == NODATA
    rr, cc = np.nonzero(free)
    e = west + (c0 + cc + 0.5) * cell
    n = north - (r0 + rr + 0.5) * cell
    h, counts = _sample_tile(frame, t, e, n)
    got = np.isfinite(h)
    have[0][rr[got], cc[got]] = h[got]
    have[1][rr[got], cc[got]] = counts[got]
    dst.write(have, window=win)
    return int(got.sum())


def _to_cog(scratch, path: Path) -> None:
    from rasterio.shutil import copy as rio_copy

    rio_copy(
        scratch,
        path,
        driver="COG",
        COMPRESS="DEFLATE",
        PREDICTOR="3",
        BLOCKSIZE="512",
        OVERVIEW_RESAMPLING="AVERAGE",
        BIGTIFF="IF_SAFER",
        SPARSE_OK="TRUE",  # blocks without ground are not written (read as no-data)
        NUM_THREADS="ALL_CPUS",
    )
