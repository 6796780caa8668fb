"""Terrain meshes: the full grid mesh, repair, the simplified mesh's vertical error
(against an exact plane and against Open3D's ray casting) and the simplifiers."""

from __future__ import annotations

import numpy as np
import pytest

from aamr_pipeline.grid import HeightGrid
from aamr_pipeline.model.mesh import (
    SIMPLIFIERS,
    _decimate,
    grid_mesh,
    repair,
    rtin_block_size,
    rtin_blocks,
    rtin_mesh,
    simplify,
    simplify_rtin,
    surface_at_nodes,
    vertical_error,
)


def bumpy_grid(n: int = 120, cell: float = 0.05, holes: bool = True) -> HeightGrid:
    """A smooth terrain with a bump and a ridge, a hole and a ragged edge."""
    x0, y0 = 1000.0, -2000.0  # far from the origin, as ENU grids are
    j, i = np.mgrid[0:n, 0:n] * cell
    z = 0.05 * i - 0.02 * j + 0.3 * np.exp(-((i - 3) ** 2 + (j - 3) ** 2) / 0.5)
    z += 0.05 * np.sin(2 * i) + 12.0
    if holes:
        z[40:55, 60:70] = np.nan
        z[:, :10][np.add.outer(np.arange(n), np.arange(10)) % 7 == 0] = np.nan
    return HeightGrid(z, x0, y0, cell)


def test_grid_mesh_covers_the_valid_cells_with_upward_triangles():
    g = bumpy_grid()
    verts, tris, nodes = grid_mesh(g)
    X, Y = g.node_xy()
    assert np.allclose(verts[:, 0], X.ravel()[nodes])
    assert np.allclose(verts[:, 2], g.heights.ravel()[nodes])
    e1 = verts[tris[:, 1]] - verts[tris[:, 0]]
    e2 = verts[tris[:, 2]] - verts[tris[:, 0]]
    assert (np.cross(e1, e2)[:, 2] > 0).all()
    ok = np.isfinite(g.heights)
    cells = ok[:-1, :-1] & ok[:-1, 1:] & ok[1:, :-1] & ok[1:, 1:]
    assert len(tris) == 2 * cells.sum()


def test_surface_at_nodes_is_exact_on_planes_and_empty_outside():
    # Two triangles of a tilted plane over nodes (0..4, 0..3), one triangle seen from
    # above (a fold's lower sheet) under the higher one.
    u = np.array([0.0, 4.0, 4.0, 0.0, 0.5, 3.5, 3.5])
    w = np.array([0.0, 0.0, 3.0, 3.0, 0.5, 0.5, 2.5])
    z = 1.0 + 0.1 * u - 0.2 * w
    z[4:] -= 0.5
    tris = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6]])
    s = surface_at_nodes(u, w, z, tris, (6, 7))
    jj, ii = np.mgrid[0:6, 0:7]
    inside = (ii <= 4) & (jj <= 3)
    assert np.allclose(s[inside], (1.0 + 0.1 * ii - 0.2 * jj)[inside], atol=1e-12)
    assert np.isnan(s[~inside]).all()
    # Fractional vertices: only the nodes inside the triangle (edges included) are hit.
    u, w = np.array([0.5, 3.0, 0.5]), np.array([0.5, 0.5, 3.0])
    s = surface_at_nodes(u, w, np.zeros(3), np.array([[0, 1, 2]]), (5, 5))
    hit = np.argwhere(np.isfinite(s))
    assert {(int(j), int(i)) for j, i in hit} == {(1, 1), (1, 2), (2, 1)}


def test_vertical_error_matches_open3d_ray_casting():
    o3d = pytest.importorskip("open3d")
    g = bumpy_grid()
    verts, tris, nodes = grid_mesh(g)
    origin = np.array([g.x0, g.y0, 12.0])
    # fast-simplification moves vertices off the nodes: the general case.
    v, t, _ = repair(*_decimate(verts - origin, tris, 0.05, "fast-simplification"))
    v = v + origin
    err = vertical_error(g, verts, nodes, v, t)
    # The same by vertical rays, as the stage measured it with Open3D.
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor((v - origin).astype(np.float32)), o3d.core.Tensor(t.astype(np.uint32))
    )
    rays = np.zeros((len(verts), 6), dtype=np.float32)
    rays[:, :2] = (verts - origin)[:, :2]
    rays[:, 2] = 10.0
    rays[:, 5] = -1.0
    hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(float)
    ref = (verts - origin)[:, 2] - (10.0 - hit)
    both = np.isfinite(ref) & np.isfinite(err)
    assert both.sum() > 0.9 * len(verts)
    assert np.abs(err[both] - ref[both]).max() < 1e-4
    # Float32 rays miss a few nodes on the mesh's edges; no node is missed here alone.
    assert (np.isfinite(ref) & ~np.isfinite(err)).sum() <= 0.001 * len(verts)


def test_repair_counts_what_it_removes_and_flips():
    v = np.array(
        [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [2, 0, 0], [0.5, 0.5, 0.1], [0.5, 0.5, -0.1]],
        float,
    )
    tris = np.array(
        [
            [0, 1, 2],  # kept
            [1, 2, 3],  # kept, facing down: flipped
            [2, 1, 0],  # the first one again (reversed): duplicated
            [0, 0, 1],  # degenerate: a repeated vertex
            [0, 1, 4],  # degenerate: no area (collinear)
            [1, 2, 5],  # a third and fourth (smaller) one on edge 1-2: non-manifold
            [2, 1, 6],
        ]
    )
    rv, rt, fixed = repair(v, tris)
    assert fixed["degenerate"] == 2 and fixed["duplicated"] == 1
    assert fixed["non_manifold"] == 2
    assert len(rt) == 2
    e1 = rv[rt[:, 1]] - rv[rt[:, 0]]
    e2 = rv[rt[:, 2]] - rv[rt[:, 0]]
    assert (np.cross(e1, e2)[:, 2] > 0).all() and fixed["flipped"] == 1
    assert len(rv) == 4  # unreferenced vertices dropped


@pytest.mark.parametrize("method", SIMPLIFIERS)
def test_simplify_keeps_the_vertical_error_small(method):
    g = bumpy_grid()
    verts, tris, nodes = grid_mesh(g)
    v, t, report = simplify(g, verts, tris, nodes, z0=12.0, method=method)
    assert report.triangles_full == len(tris) and report.triangles_simplified == len(t)
    # fast-simplification stops short of its target on a mesh this small and ragged.
    assert len(t) <= (0.10 if method == "meshoptimizer" else 0.15) * len(tris)
    assert report.vertical_rms_m < 0.005 and report.vertical_max_m < 0.1
    err = vertical_error(g, verts, nodes, v, t)
    assert np.isclose(np.sqrt(np.nanmean(err**2)), report.vertical_rms_m)
    if method == "meshoptimizer":
        # Edge collapses onto existing vertices: every vertex is a node of the grid,
        # and the locked border keeps the outline, so every node is under the mesh.
        assert np.isin(v[:, :2].view("f8,f8"), verts[:, :2].view("f8,f8")).all()
        assert np.isfinite(err).all()


def test_simplify_of_an_empty_mesh():
    g = HeightGrid(np.full((5, 5), np.nan), 0.0, 0.0, 0.05)
    verts, tris, nodes = grid_mesh(g)
    v, t, report = simplify(g, verts, tris, nodes)
    assert len(t) == 0 and report.triangles_full == 0


def _covered(g: HeightGrid, v, t) -> np.ndarray:
    """Which nodes of g the mesh (v, t) lies over."""
    u, w = g.grid_coords(v[:, 0], v[:, 1])
    return np.isfinite(surface_at_nodes(u, w, v[:, 2], t, g.shape))


@pytest.mark.parametrize("yaw", [0.0, 0.7])
def test_rtin_of_a_plane_is_its_two_corner_triangles(yaw):
    """A plane is met exactly by the coarsest triangles of the hierarchy: two for the
    one block, vertices at the four corner nodes, no vertical error anywhere."""
    j, i = np.mgrid[0:65, 0:65] * 0.05
    g = HeightGrid(100.0 + 0.2 * i - 0.1 * j, 1000.0, -2000.0, 0.05, yaw=yaw)
    verts, tris, nodes = grid_mesh(g)
    v, t, report = simplify_rtin(g, verts, tris, nodes, z0=100.0, tolerance_m=1e-4)
    assert len(t) == 2 and len(v) == 4
    assert report.vertical_rms_m < 1e-9 and report.vertical_max_m < 1e-9
    assert _covered(g, v, t).all()
    e1, e2 = v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]
    assert (np.cross(e1, e2)[:, 2] > 0).all()


def test_rtin_keeps_holes_and_covers_every_node_with_a_height():
    """Vertices are grid nodes with a height (exactly the grid's, float64); every node
    of the full mesh lies under the simplified one, and no node without a height does:
    the hole and the ragged edge stay open."""
    g = bumpy_grid()
    verts, tris, nodes = grid_mesh(g)
    v, t, report = simplify_rtin(g, verts, tris, nodes, z0=12.0, tolerance_m=0.005)
    X, Y = g.node_xy()
    ok = g.valid_mask()
    known = np.column_stack([X[ok], Y[ok], g.heights[ok]])
    assert np.isin(v.view("f8,f8,f8").ravel(), known.view("f8,f8,f8").ravel()).all()
    err = vertical_error(g, verts, nodes, v, t)
    assert np.isfinite(err).all()
    assert report.vertical_max_m == pytest.approx(np.abs(err).max())
    assert not _covered(g, v, t)[~g.valid_mask()].any()
    assert report.tolerance_m == 0.005 and report.repaired == {}
    assert len(t) < 0.25 * len(tris)


def test_rtin_blocks_meet_at_shared_nodes():
    """A grid along a lane (far longer than wide) is cut into square blocks: the mesh of
    several blocks covers every node as the one of a single block does, and a finer
    tolerance gives a smaller error."""
    j, i = np.mgrid[0:40, 0:300] * 0.05
    z = 0.08 * np.sin(1.3 * i) * np.cos(2.1 * j) + 0.02 * i
    g = HeightGrid(z, 0.0, 0.0, 0.05)
    assert rtin_block_size(g.shape) == 65 and rtin_block_size((5, 5)) == 17
    verts, tris, nodes = grid_mesh(g)
    errs = []
    for tol in (0.01, 0.002):
        v, t, report = simplify_rtin(g, verts, tris, nodes, tolerance_m=tol, max_rms_m=1.0)
        assert np.isfinite(vertical_error(g, verts, nodes, v, t)).all()
        errs.append(report.vertical_rms_m)
    assert errs[1] < 0.5 * errs[0] and errs[0] < 0.01


def test_rtin_blocks_made_in_two_threads_share_no_index_grid():
    """Tiles are modelled in a thread pool. A pymartini tile's mesh clears and refills
    an index grid that every tile of one hierarchy shares, clearing it with the GIL
    released: two tiles meshed in two threads at once with one hierarchy overrun their
    buffers. Blocks made in one thread share it (one hierarchy per thread and size);
    blocks made in two threads do not, and their meshes are those made one by one."""
    import threading

    rng = np.random.default_rng(3)
    grids = [HeightGrid(rng.normal(12.0, 0.01, (600, 600)), 0.0, 0.0, 0.05) for _ in range(2)]
    alone = [rtin_mesh(g, rtin_blocks(g, z0=12.0), 0.02) for g in grids]
    made, meshes = [None, None], [None, None]

    def mesh(k):
        made[k] = rtin_blocks(grids[k], z0=12.0)
        meshes[k] = rtin_mesh(grids[k], made[k], 0.02)

    threads = [threading.Thread(target=mesh, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    index = [np.asarray(blocks[0][2].indices_view) for blocks in made]
    same_thread = np.asarray(rtin_blocks(grids[0], z0=12.0)[0][2].indices_view)
    assert not np.shares_memory(index[0], index[1])
    assert np.shares_memory(same_thread, np.asarray(rtin_blocks(grids[1])[0][2].indices_view))
    for (v0, t0), (v1, t1) in zip(alone, meshes, strict=True):
        assert np.array_equal(v0, v1) and np.array_equal(t0, t1)
