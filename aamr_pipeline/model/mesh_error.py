"""The vertical error of a simplified terrain mesh against the full one: the height of
a mesh over the grid's nodes, exact in float64, as a vertical ray cast from above would
find it (numpy: the model stage does not need Open3D)."""

from __future__ import annotations

import numpy as np

from ..grid import HeightGrid


def surface_at_nodes(u, w, z, tris, shape, chunk: int = 1 << 20):
    """The height of a mesh over each node of a grid, as a vertical ray cast from above
    would find it (the highest triangle over the node, edges included); NaN where no
    triangle lies over it. The mesh's vertices at fractional node coordinates (u, w)
    (HeightGrid.grid_coords) and heights z.

    Exact in float64 and vectorised: each triangle is cut by the grid rows it crosses,
    each cut gives the nodes of that row inside the triangle, and each node takes the
    height of the triangle's plane there (``chunk`` nodes at a time).
    """
    ny, nx = shape
    out = np.full(ny * nx, -np.inf)
    t = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    if len(t) == 0:
        return np.full(shape, np.nan)
    tu, tw, tz = u[t], w[t], z[t]
    seen, planes = _triangle_planes(tu, tw, tz)
    cut, row, lo, hi = _row_cuts(tu, tw, seen, ny)
    eps = 1e-9
    i0 = np.maximum(np.ceil(lo - eps), 0)
    i1 = np.minimum(np.floor(hi + eps), nx - 1)
    n = np.where(np.isfinite(i0) & np.isfinite(i1), np.maximum(i1 - i0 + 1, 0), 0)
    n = n.astype(np.int64)
    i0 = np.where(n > 0, i0, 0).astype(np.int64)
    _raise_nodes(out, nx, planes, cut, row, i0, n, chunk)
    out[np.isinf(out)] = np.nan
    return out.reshape(shape)


def _triangle_planes(tu, tw, tz):
    """Which triangles are seen from above (not edge-on) and the plane z = a + b u + c w
    of each: (seen, (a, b, c))."""
    d1u, d1w, dz1 = tu[:, 1] - tu[:, 0], tw[:, 1] - tw[:, 0], tz[:, 1] - tz[:, 0]
    d2u, d2w, dz2 = tu[:, 2] - tu[:, 0], tw[:, 2] - tw[:, 0], tz[:, 2] - tz[:, 0]
    det = d1u * d2w - d2u * d1w
    # A triangle seen edge-on from above (det 0) hides nothing its neighbours do not.
    seen = np.abs(det) > 1e-12
    det = np.where(seen, det, 1.0)
    # Its plane z = a + b u + c w.
    b = (dz1 * d2w - dz2 * d1w) / det
    c = (d1u * dz2 - d2u * dz1) / det
    a = tz[:, 0] - b * tu[:, 0] - c * tw[:, 0]
    return seen, (a, b, c)


def _row_cuts(tu, tw, seen, ny: int):
    """The cuts of the seen triangles by the grid rows 0..ny-1 they cross: each cut's
    triangle and row, and the span of u it covers on that row (lo, hi; edges along the
    row included)."""
    eps = 1e-9
    j0 = np.maximum(np.ceil(tw.min(axis=1) - eps), 0).astype(np.int64)
    j1 = np.minimum(np.floor(tw.max(axis=1) + eps), ny - 1).astype(np.int64)
    rows = np.where(seen, np.maximum(j1 - j0 + 1, 0), 0)
    cut = np.repeat(np.arange(len(tu)), rows)  # one cut per (triangle, row crossed)
    row = j0[cut] + (np.arange(cut.size) - np.repeat(np.cumsum(rows) - rows, rows))
    lo = np.full(cut.size, np.inf)
    hi = np.full(cut.size, -np.inf)
    for p, q in ((0, 1), (1, 2), (2, 0)):
        up, wp, uq, wq = tu[cut, p], tw[cut, p], tu[cut, q], tw[cut, q]
        dw = wq - wp
        level = np.abs(dw) < 1e-12
        s = (row - wp) / np.where(level, 1.0, dw)
        cross = ~level & (s >= -eps) & (s <= 1 + eps)
        x = np.where(cross, up + np.clip(s, 0, 1) * (uq - up), np.nan)
        lo, hi = np.fmin(lo, x), np.fmax(hi, x)
        on = level & (np.abs(row - wp) <= eps)  # an edge along the row
        lo = np.where(on, np.fmin(lo, np.minimum(up, uq)), lo)
        hi = np.where(on, np.fmax(hi, np.maximum(up, uq)), hi)
    return cut, row, lo, hi


def _raise_nodes(out, nx: int, planes, cut, row, i0, n, chunk: int) -> None:
    """Each node of each cut (``n`` from column ``i0``) raises ``out`` (flat) to its
    triangle's plane there, ``chunk`` nodes at a time."""
    a, b, c = planes
    live = np.flatnonzero(n)
    ends = np.cumsum(n[live])
    k0 = 0
    while k0 < live.size:
        base = ends[k0 - 1] if k0 else 0
        k1 = max(int(np.searchsorted(ends, base + chunk, side="right")), k0 + 1)
        k = live[k0:k1]
        m = n[k]
        pc = np.repeat(k, m)
        ii = i0[pc] + (np.arange(int(m.sum())) - np.repeat(np.cumsum(m) - m, m))
        jj = row[pc]
        tt = cut[pc]
        np.maximum.at(out, jj * nx + ii, a[tt] + b[tt] * ii + c[tt] * jj)
        k0 = k1


def vertical_error(grid: HeightGrid, verts_a, nodes_a, verts_b, tris_b):
    """Vertical distance from each vertex of the full mesh of ``grid`` (``verts_a`` at
    the nodes ``nodes_a``, flat indices, as :func:`grid_mesh` gives them) down to the
    mesh (verts_b, tris_b), world coordinates; NaN where no triangle of it lies over
    the vertex."""
    u, w = grid.grid_coords(verts_b[:, 0], verts_b[:, 1])
    z_b = surface_at_nodes(u, w, verts_b[:, 2], tris_b, grid.shape).ravel()[nodes_a]
    return verts_a[:, 2] - z_b
