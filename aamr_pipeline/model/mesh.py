"""Terrain meshes: two triangles per grid cell, simplification (a right-triangulated
irregular network of the grid, or quadric decimation of its mesh), repair, and the
vertical error of the simplified mesh against the full one (model.mesh_error).

World coordinates stay float64; a simplifier that works in float32 (pymartini,
meshoptimizer, Open3D) only ever sees heights or coordinates with a local origin
subtracted, and the RTIN's vertices are taken back from the grid in float64. Repair
and the vertical error are numpy: the model stage does not need Open3D (whose import
alone costs seconds).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from ..grid import HeightGrid
from .mesh_error import surface_at_nodes as surface_at_nodes
from .mesh_error import vertical_error

# The simplifiers `[terrain] simplifier` names (config.TerrainConfig).
SIMPLIFIERS = ("rtin", "meshoptimizer", "fast-simplification", "open3d")
# The shares of the triangles each simplifier tries, smallest first. meshoptimizer keeps
# its vertices on the grid's nodes, so it needs more triangles for the same error than a
# simplifier that places them freely: on tiles of a 1 km run, 7.5 % with meshoptimizer
# gave a vertical RMS of 1.4-1.6 mm and a max of 2 cm, where fast-simplification at 5 %
# (about 6 % kept) gave 1.3 mm and 4 cm, missing 0.7 % of the nodes at the border.
FRACTIONS = {
    "meshoptimizer": (0.075, 0.10),
    "fast-simplification": (0.05, 0.075, 0.10),
    "open3d": (0.05, 0.075, 0.10),
}
# The vertical tolerances (m) the RTIN tries, largest first, until the vertical RMS is
# within the bound; the first is `[terrain] simplify_tolerance_m`, each next one half
# the last.
RTIN_TRIES = 4
# The largest block the RTIN meshes at once (nodes per side, 2^k + 1): a grid wider than
# that is cut into blocks that share their edge nodes.
RTIN_MAX_BLOCK = 1025
# fast-simplification keeps the mesh in one global state of its extension module.
_FAST_SIMPLIFICATION = threading.Lock()


def grid_triangles(grid: HeightGrid):
    """Vertices (ny*nx, 3) at the grid nodes and two triangles per cell whose four nodes
    are valid, counter-clockwise seen from above (normals up) for any grid yaw."""
    ny, nx = grid.shape
    X, Y = grid.node_xy()
    Z = np.nan_to_num(grid.heights.astype(float), nan=0.0)
    verts = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    ok = grid.valid_mask()
    cell_ok = ok[:-1, :-1] & ok[:-1, 1:] & ok[1:, :-1] & ok[1:, 1:]
    jj, ii = np.nonzero(cell_ok)
    v00 = jj * nx + ii
    v01 = v00 + 1
    v10 = v00 + nx
    v11 = v10 + 1
    tris = np.concatenate([np.column_stack([v00, v01, v11]), np.column_stack([v00, v11, v10])])
    return verts, tris


def compact(verts, tris):
    """Drop vertices no triangle uses; reindex."""
    used = np.zeros(len(verts), dtype=bool)
    used[tris.ravel()] = True
    new_index = np.cumsum(used) - 1
    return verts[used], new_index[tris]


def grid_mesh(grid: HeightGrid):
    """The full mesh of a grid (:func:`grid_triangles`, unused nodes dropped) and each
    vertex's node (flat index into the grid, row-major)."""
    verts, tris = grid_triangles(grid)
    used = np.zeros(len(verts), dtype=bool)
    used[tris.ravel()] = True
    new_index = np.cumsum(used) - 1
    return verts[used], new_index[tris], np.flatnonzero(used)


@dataclass
class MeshReport:
    triangles_full: int
    triangles_simplified: int
    target_fraction: float  # the share of the triangles asked for (the share kept: RTIN)
    vertical_rms_m: float
    vertical_max_m: float
    repaired: dict
    tolerance_m: float | None = None  # the RTIN's vertical tolerance


_MARTINI = threading.local()


def _martini(size: int):
    """pymartini's triangle hierarchy for blocks of ``size`` nodes a side, made once per
    thread: every tile a Martini creates shares its index grid, which ``get_mesh``
    clears and refills, so tiles meshed in two threads at once must not share one."""
    made = getattr(_MARTINI, "by_size", None)
    if made is None:
        made = _MARTINI.by_size = {}
    if size not in made:
        from pymartini import Martini

        made[size] = Martini(size)
    return made[size]


def rtin_block_size(shape: tuple[int, int], largest: int = RTIN_MAX_BLOCK) -> int:
    """Nodes per side of the RTIN's blocks, 2^k + 1: the smallest that spans the grid's
    shorter side (so that a grid along a lane is cut into few square blocks), at least
    17, at most ``largest``."""
    n = 16
    while n < min(shape) - 1 and 2 * n + 1 <= largest:
        n *= 2
    return n + 1


def rtin_blocks(grid: HeightGrid, z0: float = 0.0, largest: int = RTIN_MAX_BLOCK):
    """The grid cut into square blocks of :func:`rtin_block_size` nodes that share their
    edge nodes, each with its RTIN error hierarchy (pymartini, heights less ``z0`` in
    float32): a list of (first row, first column, tile). A node without a height (and
    the padding beyond the grid) is given a height far above the rest, so that every
    triangle that reaches it is refined down to the grid's own triangles, which are
    then dropped: the simplified mesh covers the valid nodes only, holes included."""
    ny, nx = grid.shape
    size = rtin_block_size(grid.shape, largest)
    step = size - 1
    ok = grid.valid_mask()
    local = np.where(ok, grid.heights - z0, 0.0)
    far = np.float32(np.max(np.abs(local)) + 1e3)
    martini = _martini(size)
    blocks = []
    for r0 in range(0, max(ny - 1, 1), step):
        for c0 in range(0, max(nx - 1, 1), step):
            sub = ok[r0 : r0 + size, c0 : c0 + size]
            if not sub.any():
                continue
            block = np.full((size, size), far, dtype=np.float32)
            block[: sub.shape[0], : sub.shape[1]] = np.where(
                sub, local[r0 : r0 + size, c0 : c0 + size], far
            )
            blocks.append((r0, c0, martini.create_tile(block.ravel())))
    return blocks


def rtin_mesh(grid: HeightGrid, blocks, tolerance_m: float):
    """The RTIN's mesh of ``blocks`` (:func:`rtin_blocks`) at a vertical tolerance:
    vertices at grid nodes (world coordinates, float64 heights from the grid), triangles
    counter-clockwise seen from above. Blocks meet at their shared edge nodes; where one
    side is refined further than the other the edge has T-junctions, whose gap is within
    the tolerance."""
    ny, nx = grid.shape
    ok = grid.valid_mask().ravel()
    parts = []
    for r0, c0, tile in blocks:
        v, t = tile.get_mesh(tolerance_m)
        row = v[:, 1].astype(np.int64) + r0
        col = v[:, 0].astype(np.int64) + c0
        node = np.where((row < ny) & (col < nx), row * nx + col, -1)[t.astype(np.int64)]
        keep = (node >= 0).all(axis=1)
        keep[keep] = ok[node[keep]].all(axis=1)
        parts.append(node[keep])
    nodes = np.concatenate(parts) if parts else np.zeros((0, 3), dtype=np.int64)
    used = np.zeros(ny * nx, dtype=bool)
    used[nodes.ravel()] = True
    index = np.cumsum(used) - 1
    X, Y = grid.node_xy()
    kept = np.flatnonzero(used)
    verts = np.column_stack(
        [X.ravel()[kept], Y.ravel()[kept], grid.heights.ravel()[kept].astype(float)]
    )
    tris = index[nodes]
    _, nz = _areas2(verts, tris)
    down = nz < 0
    tris[down] = tris[down][:, [0, 2, 1]]
    return verts, tris


def _o3d_mesh(verts_local, tris):
    import open3d as o3d

    m = o3d.geometry.TriangleMesh()
    m.vertices = o3d.utility.Vector3dVector(verts_local)
    m.triangles = o3d.utility.Vector3iVector(tris.astype(np.int32))
    return m


def _areas2(verts, tris):
    """Twice each triangle's area and the z of its (unnormalised) normal."""
    e1 = verts[tris[:, 1]] - verts[tris[:, 0]]
    e2 = verts[tris[:, 2]] - verts[tris[:, 0]]
    n = np.cross(e1, e2)
    return np.linalg.norm(n, axis=1), n[:, 2]


def _non_manifold(tris, area2):
    """Triangles to drop so that no edge has more than two: on each such edge the
    smallest ones go, one per edge and round (Open3D's remove_non_manifold_edges)."""
    keep = np.ones(len(tris), dtype=bool)
    while True:
        live = np.flatnonzero(keep)
        t = tris[live]
        e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
        key = e[:, 0] * (int(tris.max()) + 1) + e[:, 1]
        _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        bad = np.flatnonzero(cnt[inv] > 2)
        if bad.size == 0:
            return ~keep
        edge, tri = inv[bad], live[np.tile(np.arange(len(live)), 3)[bad]]
        order = np.lexsort((area2[tri], edge))
        edge, tri = edge[order], tri[order]
        smallest = tri[np.concatenate([[True], edge[1:] != edge[:-1]])]
        keep[smallest] = False


def repair(verts, tris):
    """Remove degenerate (a repeated vertex, zero area), duplicated and non-manifold
    triangles and the vertices no triangle uses, flip the ones facing down. Returns
    (verts, tris, counts of what was changed)."""
    v = np.asarray(verts, dtype=float)
    t = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    area2, _ = _areas2(v, t)
    ok = (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2]) & (area2 > 0)
    n_degenerate = int(np.count_nonzero(~ok))
    t, area2 = t[ok], area2[ok]
    st = np.sort(t, axis=1)
    order = np.lexsort(st.T[::-1])
    st = st[order]
    new = np.concatenate([[True], (st[1:] != st[:-1]).any(axis=1)]) if len(st) else []
    first = np.sort(order[new])
    n_duplicated = len(t) - len(first)
    t, area2 = t[first], area2[first]
    drop = _non_manifold(t, area2) if len(t) else np.zeros(0, dtype=bool)
    t = t[~drop]
    v, t = compact(v, t)
    _, nz = _areas2(v, t)
    down = nz < 0
    t[down] = t[down][:, [0, 2, 1]]
    return (
        v,
        t,
        {
            "degenerate": n_degenerate,
            "duplicated": n_duplicated,
            "non_manifold": int(np.count_nonzero(drop)),
            "flipped": int(down.sum()),
        },
    )


def _decimate(local, tris, fraction: float, method: str):
    target = max(4, int(len(tris) * fraction))
    if method == "meshoptimizer":
        import meshoptimizer

        # Edge collapses onto existing vertices (the simplified mesh's vertices are
        # nodes of the full one); the border is locked, so that the mesh keeps the
        # corridor's outline and two tiles meet where their grids do. No error limit:
        # the vertical error is measured afterwards.
        idx = np.ascontiguousarray(tris, dtype=np.uint32).ravel()
        out = np.empty_like(idx)
        n = meshoptimizer.simplify(
            out,
            idx,
            np.ascontiguousarray(local, dtype=np.float32),
            target_index_count=3 * target,
            target_error=1.0,
            options=meshoptimizer.SIMPLIFY_LOCK_BORDER,
        )
        return local, out[:n].reshape(-1, 3).astype(np.int64)
    if method == "fast-simplification":
        import fast_simplification

        # agg=3: measured on the bundled sample as 9x faster than Open3D with a lower
        # vertical RMS (1.6 vs 1.9 mm at 5 %), a larger worst case at the mesh border.
        with _FAST_SIMPLIFICATION:
            v, t = fast_simplification.simplify(
                local, tris.astype(np.int64), target_reduction=1.0 - fraction, agg=3
            )
        return np.asarray(v, dtype=float), np.asarray(t)
    m = _o3d_mesh(local, tris)
    s = m.simplify_quadric_decimation(target_number_of_triangles=target)
    return np.asarray(s.vertices), np.asarray(s.triangles)


def _errors(grid: HeightGrid, verts, nodes, v, t) -> tuple[float, float]:
    """Vertical RMS and max of mesh (v, t) against the full mesh (verts at nodes)."""
    err = vertical_error(grid, verts, nodes, v, t)
    hit = np.isfinite(err)
    if not hit.any():
        return float("inf"), float("inf")
    return float(np.sqrt(np.mean(err[hit] ** 2))), float(np.max(np.abs(err[hit])))


def simplify_rtin(grid: HeightGrid, verts, tris, nodes, z0=0.0, tolerance_m=0.01, max_rms_m=0.01):
    """The RTIN of ``grid`` (pymartini) at ``tolerance_m``, halved up to
    :data:`RTIN_TRIES` times until the vertical RMS against the full mesh (verts, tris
    and nodes from :func:`grid_mesh`) is within ``max_rms_m``. Its vertices are nodes
    of the grid; it needs no repair (no degenerate, duplicated or non-manifold
    triangle). Returns (verts, tris) in world coordinates and a :class:`MeshReport`."""
    if len(tris) == 0:
        return verts, tris, MeshReport(0, 0, 0.0, 0.0, 0.0, {})
    blocks = rtin_blocks(grid, z0)
    tol = tolerance_m
    for _ in range(RTIN_TRIES):
        v, t = rtin_mesh(grid, blocks, tol)
        rms, mx = _errors(grid, verts, nodes, v, t)
        if rms <= max_rms_m:
            break
        tol /= 2
    report = MeshReport(len(tris), len(t), len(t) / len(tris), rms, mx, {}, tol)
    return v, t, report


def simplify(
    grid: HeightGrid,
    verts,
    tris,
    nodes,
    z0: float = 0.0,
    fractions=None,
    max_rms_m: float = 0.01,
    method: str = "rtin",
    tolerance_m: float = 0.01,
):
    """The full mesh of ``grid`` (verts, tris and nodes from :func:`grid_mesh`)
    simplified by ``method``, one of :data:`SIMPLIFIERS`: "rtin" is
    :func:`simplify_rtin` at ``tolerance_m``; the others are quadric decimations to the
    smallest of ``fractions`` of the triangles (default :data:`FRACTIONS` of the
    method) whose vertical RMS error against the full mesh is within ``max_rms_m``,
    then repaired. The simplifier works about the local origin (grid node (0, 0),
    height ``z0``).

    Returns (verts, tris) in world coordinates and a :class:`MeshReport`.
    """
    if method not in SIMPLIFIERS:
        raise ValueError(f"unknown simplifier {method!r} ({', '.join(SIMPLIFIERS)})")
    if method == "rtin":
        return simplify_rtin(grid, verts, tris, nodes, z0, tolerance_m, max_rms_m)
    fractions = FRACTIONS[method] if fractions is None else fractions
    if len(tris) == 0:
        return verts, tris, MeshReport(0, 0, 0.0, 0.0, 0.0, {})
    origin = np.array([grid.x0, grid.y0, z0])
    local = verts - origin
    best = None
    for f in fractions:
        dv, dt = _decimate(local, tris, f, method)
        v, t, fixed = repair(dv, dt)
        rms, mx = _errors(grid, verts, nodes, v + origin, t)
        best = (v, t, MeshReport(len(tris), len(t), f, rms, mx, fixed))
        if rms <= max_rms_m:
            break
    assert best is not None  # fractions is not empty
    v, t, report = best
    return v + origin, t, report
