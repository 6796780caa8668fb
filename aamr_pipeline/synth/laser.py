"""The push-broom LMS 291 ray-cast into the true scene (Open3D RaycastingScene).

Each beam is cast from the mounted laser pose at the beam's own time. Open3D works in
float32, so every mesh and ray is shifted by a local float64 origin first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..grid import HeightGrid
from ..model.mesh import grid_triangles

GROUND, VEGETATION, OBSTACLE, MISS = 0, 1, 2, 3
LABELS = ["ground", "vegetation", "obstacle", "miss"]


@dataclass
class RayHits:
    t_hit: np.ndarray  # range along the unit ray, inf on a miss
    kind: np.ndarray  # GROUND / VEGETATION / OBSTACLE / MISS
    normal: np.ndarray  # (N, 3) surface normal at the hit (z up for the ground)


class Scene:
    """Terrain plus trunks plus canopies, ready for batch ray casts."""

    def __init__(self, terrain: HeightGrid, trunks, canopies, origin_xyz):
        import open3d as o3d

        self.origin = np.asarray(origin_xyz, dtype=float)
        self._scene = o3d.t.geometry.RaycastingScene()
        self._kinds: dict[int, int] = {}
        parts = [(grid_triangles(terrain), GROUND), (trunks, OBSTACLE), (canopies, VEGETATION)]
        for (verts, tris), kind in parts:
            if len(tris) == 0:
                continue
            # open3d's stubs ask for the dtype and device that default to the array's and CPU
            gid = self._scene.add_triangles(
                o3d.core.Tensor((verts - self.origin).astype(np.float32)),  # type: ignore[call-overload]
                o3d.core.Tensor(np.asarray(tris, dtype=np.uint32)),  # type: ignore[call-overload]
            )
            self._kinds[int(gid)] = kind

    def cast(self, origins, directions) -> RayHits:
        import open3d as o3d

        rays = np.hstack([origins - self.origin, directions]).astype(np.float32)
        ans = self._scene.cast_rays(o3d.core.Tensor(rays))  # type: ignore[call-overload]
        t = ans["t_hit"].numpy().astype(float)
        gid = ans["geometry_ids"].numpy().astype(np.int64)
        normal = ans["primitive_normals"].numpy().astype(float)
        kind = np.full(t.shape, MISS, dtype=np.int8)
        for g, k in self._kinds.items():
            kind[gid == g] = k
        kind[~np.isfinite(t)] = MISS
        return RayHits(t, kind, normal)
