"""The simulated LMS 291, chunk by chunk of scans: its beams' geometry and timing, the
rays from the mounted laser at each beam's own time, the ray cast into the terrain
tile, trees and grass around them, and what the laser measures (range noise and
quantisation, dropouts, no-return value, intensity)."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..frames import euler_to_matrix, interpolate_poses
from ..sensors import beam_bearings, beam_directions, beam_time_offsets, scan_geometry
from ..timebase import gps_sow_to_unix
from .laser import GROUND, MISS, VEGETATION, Scene
from .poses import LEAP_S
from .scenarios import World
from .scene import tree_meshes
from .terrain import sample_grid

RAY_REACH_M = 14.0  # half-size of the ray-cast tile around a chunk's laser positions


def no_return_range(lc) -> float:
    """What the simulated laser writes for a beam with no echo: its no-return value,
    else range_max where it writes that, else infinity (REP 117)."""
    if lc.no_return_value_m is not None:
        return float(lc.no_return_value_m)
    return float(lc.range_max_m) if lc.no_return_at_range_max else np.inf


@dataclasses.dataclass
class LaserTally:
    """Counts over the laser pass, folded in chunk by chunk."""

    counts: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(4, dtype=np.int64))
    n_dropout: int = 0
    noise_sq: float = 0.0
    n_noise: int = 0
    ground_fwd: list = dataclasses.field(default_factory=list)


def beam_model(lc) -> dict:
    """The laser's scan geometry, beam bearings, time offsets, directions and mount."""
    geo = scan_geometry(lc)
    n_beams = geo["n_beams"]
    bearings = beam_bearings(n_beams, geo["angle_min"], geo["angle_increment"])
    offsets = beam_time_offsets(
        n_beams, geo["time_increment"], geo["interlace"], geo["mirror_period_s"]
    )
    return {
        "geo": geo,
        "bearings": bearings,
        "offsets": offsets,
        "dirs_laser": beam_directions(bearings),
        "R_vl": euler_to_matrix(*np.radians(lc.mount_rpy_deg)),
        "t_vl": np.asarray(lc.mount_xyz_m),
    }


def scan_stamps(poses: dict, beams: dict, lc) -> tuple[int, np.ndarray, np.ndarray]:
    """The number of scans, their true start times (GPS SOW) and the laser's own stamps
    (UNIX, with its time offset)."""
    t_fine = poses["t_fine"]
    period = beams["geo"]["scan_period_s"]
    # Scans start after and end before the INS log, as on a real vehicle.
    first = t_fine[0] + 0.5
    last = t_fine[-1] - 0.5 - beams["offsets"][-1]
    n_scans = int(np.floor((last - first) / period)) + 1
    stamps_true = first + np.arange(n_scans) * period
    stamps_unix = gps_sow_to_unix(stamps_true - lc.time_offset_s, poses["week"], LEAP_S)
    return n_scans, stamps_true, stamps_unix


def chunk_rays(poses: dict, beams: dict, stamps: np.ndarray):
    """Each beam's true time, the laser origin and the ray direction at it, and the
    vehicle attitude, for a chunk of scans."""
    tb = (stamps[:, None] + beams["offsets"][None, :]).ravel()
    p_v, R_v = interpolate_poses(poses["t_fine"], poses["p_fine"], poses["R_fine"], tb)
    origins = p_v + R_v @ beams["t_vl"]
    R_l = R_v @ beams["R_vl"]
    dirs = np.einsum("nij,nj->ni", R_l, np.tile(beams["dirs_laser"], (stamps.size, 1)))
    return tb, origins, dirs, R_v


def cast_chunk(world: World, tree_s: np.ndarray, origins, dirs):
    """Ray-cast a chunk against the terrain tile and the trees around its laser positions."""
    win = world.grid.window(origins[:, 0], origins[:, 1], RAY_REACH_M)
    tile = sample_grid(world.terrain, world.grid, win)
    s_lo = world.grid.s0 + win[0] * world.grid.cell_m - 2.0
    s_hi = world.grid.s0 + win[1] * world.grid.cell_m + 2.0
    trees = world.trees.select((tree_s > s_lo) & (tree_s < s_hi))
    trunk_all, canopy_all = tree_meshes(trees)
    local0 = np.array([origins[:, 0].mean(), origins[:, 1].mean(), origins[:, 2].mean()])
    scene = Scene(tile, trunk_all, canopy_all, local0)
    return scene.cast(origins, dirs)


def grass_returns(world: World, hits, origins, dirs, rng):
    """(t_hit, kind) with some ground rays stopped on grass blades 0-15 cm above the ground."""
    t_hit = hits.t_hit.copy()
    kind = hits.kind.copy()
    g = kind == GROUND
    hp = origins[g] + t_hit[g, None] * dirs[g]
    gh, gd = world.grass.at(hp[:, 0], hp[:, 1])
    blade = rng.random(g.sum()) < gd
    if blade.any():
        idx = np.flatnonzero(g)[blade]
        u = gh[blade] * rng.uniform(0.15, 1.0, blade.sum())
        t_blade, ok = _grass_hit(world.terrain, origins[idx], dirs[idx], t_hit[idx], u, gh[blade])
        t_hit[idx[ok]] = t_blade[ok]
        kind[idx[ok]] = VEGETATION
    return t_hit, kind


def measure(lc, noise, hits, t_hit, kind, origins, dirs, rng_noise, tally: LaserTally):
    """(measured range, intensity, true point) per beam. Beyond the range limit and
    dropped returns become misses in ``kind`` (changed in place)."""
    too_far = np.isfinite(t_hit) & (t_hit > lc.range_max_m)
    kind[too_far] = MISS
    hit = kind != MISS
    true_pts = origins + np.where(hit, t_hit, np.nan)[:, None] * dirs
    # Measured range: noise and quantisation, dropouts, no-return value.
    meas = t_hit.copy()
    if noise:
        e = rng_noise.standard_normal(meas.shape) * lc.range_noise_sigma_m
        meas = meas + e
        if lc.range_resolution_m > 0:
            meas = np.round(meas / lc.range_resolution_m) * lc.range_resolution_m
        drop = hit & (rng_noise.random(meas.shape) < lc.dropout_probability)
        tally.n_dropout += int(drop.sum())
        kind[drop] = MISS
        hit &= ~drop
        tally.noise_sq += float(np.sum((meas[hit] - t_hit[hit]) ** 2))
        tally.n_noise += int(hit.sum())
        true_pts[drop] = np.nan
    meas = np.where(hit, meas, no_return_range(lc))
    intensity = _intensity(kind, dirs, hits.normal, t_hit, rng_noise if noise else None)
    return meas, intensity, true_pts


def note_ground_ahead(tally: LaserTally, bearings, n_scans, kind, R_v, true_pts, origins):
    """How far ahead of the laser the beam plane meets the ground (centre beams)."""
    centre = np.tile(np.abs(bearings) < np.radians(5), n_scans) & (kind == GROUND)
    if centre.any():
        head = R_v[centre][:, :, 0].copy()
        head[:, 2] = 0.0
        head /= np.linalg.norm(head, axis=1, keepdims=True)
        fwd = np.einsum("ij,ij->i", true_pts[centre] - origins[centre], head)
        tally.ground_fwd.append(fwd)


def _grass_hit(terrain, origins, dirs, t_ground, u, height, iterations: int = 4):
    """Where a ray is ``u`` above the true ground before reaching it (a grass blade).

    Newton steps on h(t) = z_ray(t) - z_ground(x(t), y(t)) - u along the ray, from the
    ground hit. Returns (t, ok); ok False where the ray does not pass through the grass
    layer within 1 m before its ground hit (then the ground return stands).
    """

    def above(t):
        p = origins + t[:, None] * dirs
        return p[:, 2] - terrain.height(p[:, 0], p[:, 1])

    t = t_ground.copy()
    eps = 1e-3
    for _ in range(iterations):
        h = above(t) - u
        dh = (above(t + eps) - u - h) / eps
        dh = np.where(np.abs(dh) < 1e-3, -1e-3, dh)
        t = np.clip(t - h / dh, t_ground - 1.0, t_ground)
    final = above(t)
    ok = (np.abs(final - u) < 2e-3) & (final > 0.0) & (final <= height + 1e-9) & (t > 0)
    return t, ok


def _intensity(kind, dirs, normal, t_hit, rng):
    """A simple reflectivity model: material albedo times incidence, 0 for no echo."""
    albedo = np.array([140.0, 90.0, 170.0, 0.0])[kind]
    cos_inc = np.abs(np.einsum("ij,ij->i", dirs, np.nan_to_num(normal)))
    val = albedo * (0.3 + 0.7 * cos_inc)
    if rng is not None:
        val = val + rng.normal(0, 4.0, val.shape)
    return np.clip(np.where(kind == MISS, 0.0, val), 0, 255)
