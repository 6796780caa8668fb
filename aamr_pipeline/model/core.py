"""The model stage's computation that other stages share (the export's classes, the
replay's ground model): the ground's parameters from the config, the registered cloud
read back, the tiles a run is modelled in, the returns near a stretch of the path."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
from scipy import ndimage

from ..config import AamrConfig
from ..errors import DataError
from ..rundir import RunDir
from .contacts import (
    uniform_l_grid,
)
from .ground import GroundParams


def ground_params(cfg: AamrConfig, reject: bool = True) -> GroundParams:
    t = cfg.terrain
    return GroundParams(
        cell_m=t.dem_cell_m,
        window_m=t.opening_window_m,
        max_above_m=t.max_above_ground_m,
        max_step_m=t.max_step_m,
        fill_passes=t.fill_passes,
        fill_min_neighbours=t.fill_min_neighbours,
        smooth_cells=t.smooth_cells,
        max_slope=t.max_ground_slope,
        slope_reach_m=t.slope_reach_m,
        island_min_m2=t.island_min_m2,
        island_gap_m=t.island_gap_m,
        reject=reject,
        estimator=t.ground_estimator,
        fit_sigma_cells=t.fit_sigma_cells,
        fit_band_sigma=t.fit_band_sigma,
        fit_band_min_m=t.fit_band_min_m,
        fit_band_lines=t.fit_band_lines,
        level_lines=t.level_scan_lines,
        level_highpass_lines=t.level_highpass_lines,
        kernels=cfg.compute.kernels,
    )


@dataclass
class Cloud:
    """The registered returns (ENU, float64, finite) and the trajectory."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    t: np.ndarray
    scan: np.ndarray
    traj: pd.DataFrame
    source: Path


def read_cloud(run: RunDir) -> Cloud:
    """points.parquet and trajectory.parquet, checked: not empty, every point finite."""
    src = run.path("ingest/points.parquet")
    pts = run.read_table("ingest/points.parquet", columns=["t", "x", "y", "z", "scan"])
    traj = run.read_table("ingest/trajectory.parquet")
    if len(pts) == 0:
        raise DataError(f"{src}: the cloud is empty")
    x, y, z = (pts[c].to_numpy() for c in ("x", "y", "z"))  # contiguous columns
    bad = ~(np.isfinite(x) & np.isfinite(y) & np.isfinite(z))
    if bad.any():
        raise DataError(f"{src}: {int(bad.sum())} points have NaN or infinite coordinates")
    cloud = Cloud(x, y, z, pts["t"].to_numpy(), pts["scan"].to_numpy(), traj, src)
    # Arrow's allocator keeps the buffers the read decoded into: twice the cloud's
    # size on a 1 km run, for the rest of the stage.
    pa.default_memory_pool().release_unused()
    return cloud


# Returns are stored in scan order, so a run of this many of them covers a few metres of
# the path: the boxes of such runs let a tile test only the returns that can be in it.
_BOX_RUN = 1 << 16


def _run_boxes(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
    """(xmin, xmax, ymin, ymax) of each run of _BOX_RUN consecutive returns."""
    n = -(-x.size // _BOX_RUN) * _BOX_RUN
    pad = lambda v: np.concatenate([v, np.full(n - v.size, v[-1])]).reshape(-1, _BOX_RUN)  # noqa: E731
    px, py = pad(x), pad(y)
    return px.min(axis=1), px.max(axis=1), py.min(axis=1), py.max(axis=1)


def _in_box(
    cloud: Cloud, boxes: tuple[np.ndarray, ...], bx0: float, bx1: float, by0: float, by1: float
) -> np.ndarray:
    """Indices (ascending) of the returns in the box [bx0, bx1] x [by0, by1]."""
    xlo, xhi, ylo, yhi = boxes
    runs = np.flatnonzero((xhi >= bx0) & (xlo <= bx1) & (yhi >= by0) & (ylo <= by1))
    parts = []
    for r in runs:
        a, b = r * _BOX_RUN, min((r + 1) * _BOX_RUN, cloud.x.size)
        x, y = cloud.x[a:b], cloud.y[a:b]
        parts.append(a + np.flatnonzero((x >= bx0) & (x <= bx1) & (y >= by0) & (y <= by1)))
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)


def near_stretch(
    x: np.ndarray,
    y: np.ndarray,
    path: tuple[np.ndarray, np.ndarray, np.ndarray],
    la: float,
    lb: float,
    half_width_m: float,
    cell_m: float = 0.25,
) -> tuple[np.ndarray, np.ndarray]:
    """Which of the points (x, y) lie within about ``half_width_m`` of the path and
    nearest to it at l in [la, lb]: ``path`` is (l, x, y), sampled densely (INS
    records) and reaching ``half_width_m`` beyond both ends. The path's cells on a grid
    of ``cell_m``, each point's distance to the nearest one and that one's l (Euclidean
    distance transform); a point up to two cells farther, or nearest just outside
    [la, lb], may be kept, none nearer is lost. Returns that mask and the mask of the
    distance test alone."""
    pl, px, py = path
    # On the lattice of cell_m: every tile's grid and the one grid bin the path alike.
    x0 = np.floor(min(x.min(), px.min()) / cell_m - 1.0) * cell_m
    y0 = np.floor(min(y.min(), py.min()) / cell_m - 1.0) * cell_m
    nx = int((max(x.max(), px.max()) - x0) / cell_m) + 2
    ny = int((max(y.max(), py.max()) - y0) / cell_m) + 2
    l_at = np.full((ny, nx), np.nan)
    l_at[((py - y0) / cell_m).astype(np.int64), ((px - x0) / cell_m).astype(np.int64)] = pl
    dist, (iy, ix) = ndimage.distance_transform_edt(
        np.isnan(l_at), sampling=cell_m, return_indices=True
    )
    l_at = l_at[iy, ix]
    jy = ((y - y0) / cell_m).astype(np.int64)
    jx = ((x - x0) / cell_m).astype(np.int64)
    l_near = l_at[jy, jx]
    lateral = dist[jy, jx] <= half_width_m + 2 * cell_m
    return lateral & (l_near >= la - 2 * cell_m) & (l_near <= lb + 2 * cell_m), lateral


def plan_tiles(cloud: Cloud, cfg: AamrConfig, cell_m: float) -> list[tuple[Tile, np.ndarray]]:
    """The stretches modelled as one grid each, with the returns each one uses (their
    indices, ascending): one grid over the corridor of a short run; tiles along the path
    of a long one."""
    tc = cfg.terrain
    traj = cloud.traj
    l_traj, tx, ty = (traj[c].to_numpy() for c in ("l", "x", "y"))
    l_grid = uniform_l_grid(l_traj[0], l_traj[-1], tc.plane_step_m)
    w = tc.corridor_half_width_m
    cells = ((np.ptp(tx) + 2 * w) * (np.ptp(ty) + 2 * w)) / cell_m**2
    if cells <= tc.max_single_grid_cells:
        # The corridor as the tiles draw it (their line groups hold the same returns).
        _, keep = near_stretch(cloud.x, cloud.y, (l_traj, tx, ty), -np.inf, np.inf, w)
        if not keep.any():
            raise DataError(f"{cloud.source}: no return lies within {w} m of the trajectory")
        return [(Tile(l_grid, None), np.flatnonzero(keep))]
    boxes = _run_boxes(cloud.x, cloud.y)
    edges = np.arange(l_grid[0], l_grid[-1] + tc.tile_length_m, tc.tile_length_m)
    tiles = []
    for la, lb in zip(edges[:-1], edges[1:], strict=True):
        sel_l = l_grid[(l_grid >= la - 1e-9) & (l_grid < lb - 1e-9)]
        if sel_l.size == 0:
            continue
        near = (l_traj >= la - 1.0) & (l_traj <= lb + 1.0)
        bx0, bx1 = tx[near].min() - w, tx[near].max() + w
        by0, by1 = ty[near].min() - w, ty[near].max() + w
        cells = (bx1 - bx0) * (by1 - by0) / cell_m**2
        if cells > tc.max_single_grid_cells:
            raise DataError(
                f"{cloud.source.with_name('trajectory.parquet')}: near l in [{la:.1f}, "
                f"{lb:.1f}] m the trajectory spans {bx1 - bx0:.0f} x {by1 - by0:.0f} m, a "
                f"ground grid of {cells:.3g} cells (limit {tc.max_single_grid_cells:.3g}); "
                "a jump in the INS positions?"
            )
        sel = _in_box(cloud, boxes, bx0, bx1, by0, by1)
        # The box also holds the ground of the stretches before and after this one (all
        # of it where the path runs diagonally): a tile's returns are those nearest to
        # its own stretch, a metre more at either end, and the rest of their line groups.
        if sel.size:
            ext = (l_traj >= la - 2.0 - w) & (l_traj <= lb + 2.0 + w)
            path = (l_traj[ext], tx[ext], ty[ext])
            near, lateral = near_stretch(cloud.x[sel], cloud.y[sel], path, la - 1.0, lb + 1.0, w)
            lines = tc.fit_band_lines
            if lines and near.any():
                # Whole groups of scan lines: a group's ground band is its own returns'
                # (model.ground.residual_bands), the same in every tile that holds it.
                g = cloud.scan[sel] // lines
                near = lateral & np.isin(g, np.unique(g[near]))
            sel = sel[near]
        if sel.size == 0:
            raise DataError(
                f"{cloud.source}: no return near the trajectory for l in "
                f"[{sel_l[0]:.2f}, {sel_l[-1]:.2f}] m"
            )
        tiles.append((Tile(sel_l, (la, lb)), sel))
    return tiles


@dataclass
class Tile:
    l: np.ndarray  # the l grid this tile answers for
    l_range: tuple[float, float] | None


# Tiles modelled at once (threads); more than the machine's cores is no faster.
TILE_WORKERS = 2
