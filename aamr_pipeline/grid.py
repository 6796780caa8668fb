"""A height grid sampled bilinearly: the type the model's ground grid, the synthetic
terrain's truth, the export's DEM and the replay's ground model share."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike


@dataclass(frozen=True)
class HeightGrid:
    """Heights on a regular grid: ``heights[iy, ix]`` at the node
    (x0, y0) + ix cell (cos yaw, sin yaw) + iy cell (-sin yaw, cos yaw) (ENU m).

    ``yaw`` is 0 for an ENU-aligned grid (the model stage's DEM) and the lane azimuth
    for the generator's lane-aligned truth. NaN (or ``valid`` False) marks no-data.
    """

    heights: np.ndarray
    x0: float
    y0: float
    cell_m: float
    valid: np.ndarray | None = None
    yaw: float = 0.0

    @property
    def shape(self) -> tuple[int, int]:
        return self.heights.shape

    def valid_mask(self) -> np.ndarray:
        finite: np.ndarray = np.isfinite(self.heights)
        return finite if self.valid is None else (finite & self.valid)

    def node_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """ENU x, y of every node, each (ny, nx)."""
        ny, nx = self.shape
        i = np.arange(nx) * self.cell_m
        j = np.arange(ny) * self.cell_m
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        X = self.x0 + c * i[None, :] - s * j[:, None]
        Y = self.y0 + s * i[None, :] + c * j[:, None]
        return X, Y

    def grid_coords(self, x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Fractional (ix, iy) of ENU points."""
        dx = np.asarray(x, dtype=float) - self.x0
        dy = np.asarray(y, dtype=float) - self.y0
        if self.yaw == 0.0:
            return dx / self.cell_m, dy / self.cell_m
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return (c * dx + s * dy) / self.cell_m, (-s * dx + c * dy) / self.cell_m

    def sample(self, x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Bilinear heights at (x, y) (float64) and validity (all four nodes valid)."""
        ny, nx = self.heights.shape
        fx, fy = self.grid_coords(x, y)
        ix = np.floor(fx).astype(np.int64)
        iy = np.floor(fy).astype(np.int64)
        inside = (ix >= 0) & (iy >= 0) & (ix < nx - 1) & (iy < ny - 1)
        ixc = np.clip(ix, 0, max(nx - 2, 0))
        iyc = np.clip(iy, 0, max(ny - 2, 0))
        tx = fx - ixc
        ty = fy - iyc
        if nx < 2 or ny < 2:  # no cell: indices past the grid, so that the gathers raise
            ixc, iyc = ixc + nx, iyc + ny
        # Flat indices of the four nodes (cheaper to gather than pairs of indices).
        k00 = iyc * nx + ixc
        k10 = k00 + nx
        h = self.heights.ravel()
        z00 = h[k00].astype(float)
        z01 = h[k00 + 1].astype(float)
        z10 = h[k10].astype(float)
        z11 = h[k10 + 1].astype(float)
        z = (z00 * (1 - tx) + z01 * tx) * (1 - ty) + (z10 * (1 - tx) + z11 * tx) * ty
        ok = inside & np.isfinite(z)
        if self.valid is not None:
            v = self.valid.ravel()
            ok &= v[k00] & v[k00 + 1] & v[k10] & v[k10 + 1]
        return np.where(ok, z, np.nan), ok
