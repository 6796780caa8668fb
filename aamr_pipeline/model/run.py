"""`aamr model`: RUN/ingest/ -> RUN/model/ (dem.npz, terrain.ply, terrain_simplified.ply,
contacts.parquet, planes.parquet, manifest.json).

The stage folder is built under a temporary name and renamed when complete, manifest
last; a failure leaves any previous RUN/model/ as it was.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
import pandas as pd

from ..config import AamrConfig, to_plain
from ..cores import cores
from ..errors import DataError
from ..io import write_ply_meshes
from ..results import ModelResult
from ..rundir import RunDir, StageWriter, dem_writer, stage_config
from .contacts import (
    bridge_gaps,
    first_seen_grid,
    observed_at,
    plane_sequence,
    planes_from_contacts,
    wheel_first_seen,
)
from .core import (
    TILE_WORKERS,
    Cloud,
    Tile,
    ground_params,
    plan_tiles,
    read_cloud,
)
from .ground import Dem, GroundParams, build_dem, grid_extent
from .mesh import MeshReport, grid_mesh, simplify


def _missing_ranges(l: np.ndarray, ok: np.ndarray) -> list[tuple[float, float]]:
    bad = ~ok
    if not bad.any():
        return []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], bad.astype(int), [0]])))
    return [(float(l[a]), float(l[b - 1])) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def model_config(cfg: AamrConfig, window=None, reject: bool = True) -> dict:
    """What the model stage records as its config (and its fingerprint covers)."""
    win = list(window) if window is not None else None
    return stage_config("model", to_plain(cfg), reject=reject, window_l_m=win)


def checked_window(window) -> tuple[float, float] | None:
    """The analysed window (START, END) in metres of l, refused unless both are finite
    and END > START."""
    if window is None:
        return None
    a, b = (float(v) for v in window)
    if not (math.isfinite(a) and math.isfinite(b)):
        raise DataError(f"--window: START and END must be finite numbers of metres, got {a},{b}")
    if not b > a:
        raise DataError(f"--window: END must be greater than START, got {a:g},{b:g}")
    return a, b


def analysed_window(run: RunDir, cfg: AamrConfig, window) -> tuple[float, float] | None:
    """The window: the caller's, else the dataset's (dataset.toml), else the config's;
    None where none sets one (then :func:`known_stretch`)."""
    ds = run.verified("ingest").get("dataset_spec", {}).get("analysis", {}).get("window_l_m")
    win = window or ds or cfg.simulation.window_l_m
    return None if win is None else cast("tuple[float, float]", tuple(win))  # a Vec2


def known_stretch(planes: pd.DataFrame, cloud: Cloud) -> tuple[float, float]:
    """The longest stretch of l whose planes are all valid: the analysed window where
    nothing sets one."""
    l, ok = planes.l.to_numpy(), planes.valid.to_numpy().astype(bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]])))
    runs = [(a, b - 1) for a, b in zip(edges[::2], edges[1::2], strict=True) if b - 1 > a]
    if not runs:
        raise DataError(
            f"{cloud.source}: the ground under the footprint is known nowhere along the "
            "trajectory (no stretch of valid planes to analyse)"
        )
    a, b = max(runs, key=lambda r: l[r[1]] - l[r[0]])
    return float(l[a]), float(l[b])


def check_sees_ground(run: RunDir, cfg: AamrConfig) -> None:
    """Refuse a cloud whose laser never looks down at the ground (a horizontal laser sees
    walls, not ground): fewer than [ingest] min_down_share of its returns come from beams
    below the vehicle's horizontal (ingest counts them)."""
    man = run.verified("ingest")
    counts = man.get("counts", {})
    down, n = counts.get("returns_looking_down"), counts.get("points", 0)
    if down is None or n == 0 or down >= cfg.ingest.min_down_share * n:
        return
    mount = man.get("extrinsics", {}).get("T_vehicle_laser", {}).get("rpy_deg")
    toml = man.get("inputs", {}).get("dataset/dataset.toml", {}).get("path", "dataset.toml")
    raise DataError(
        f"{run.path('ingest/points.parquet')}: the laser never sees the ground: {down} of "
        f"{n} returns ({down / n:.1%}) come from beams below the vehicle's horizontal "
        f"(sensors.laser.mount_rpy_deg {mount} in {toml}); a push-broom laser must look "
        "down at the ground ahead"
    )


def check_window(planes: pd.DataFrame, win, cloud: Cloud, step_m: float) -> None:
    """The analysed window must be covered by the trajectory and by valid planes."""
    l_traj = cloud.traj.l.to_numpy()
    in_win = (planes.l >= win[0] - 1e-9) & (planes.l <= win[1] + 1e-9)
    if not in_win.any() or planes.l.min() > win[0] + step_m or planes.l.max() < win[1] - step_m:
        raise DataError(
            f"{cloud.source.with_name('trajectory.parquet')}: the trajectory covers l in "
            f"[{l_traj[0]:.2f}, {l_traj[-1]:.2f}] m, not the analysed window "
            f"[{win[0]:g}, {win[1]:g}] m (--window, or [analysis] window_l_m in dataset.toml)"
        )
    missing = _missing_ranges(planes.l[in_win].to_numpy(), planes.valid[in_win].to_numpy())
    if missing:
        where = ", ".join(f"[{a:.2f}, {b:.2f}]" for a, b in missing[:5])
        raise DataError(
            f"{cloud.source}: the ground under the footprint is not known over l = "
            f"{where} m of the analysed window [{win[0]:g}, {win[1]:g}] m "
            "(no data, or an occlusion shadow longer than [terrain] bridge_max_m)"
        )


def bridge(planes: pd.DataFrame, parts, cfg: AamrConfig) -> tuple[pd.DataFrame, list[float]]:
    """Occlusion gaps under the wheels bridged (:func:`bridge_gaps`, up to
    ``[terrain] bridge_max_m``), the planes refitted where a wheel was bridged, and
    observed_at; the tiles' contacts are replaced by the bridged ones (``bridged``
    added). Returns the planes and the lengths of the bridged gaps."""
    keys = ("cx", "cy", "cz", "valid", "first_seen")
    c = {k: np.concatenate([q.contacts[k] for q in parts]) for k in keys}
    l = planes.l.to_numpy()
    cz, ok, first, bridged, gaps = bridge_gaps(
        l, c["cz"], c["valid"], c["first_seen"], cfg.terrain.bridge_max_m
    )
    rows = bridged.any(axis=1)
    if rows.any():
        poses = {k: planes[k].to_numpy()[rows] for k in ("t", "x", "y", "yaw")}
        fixed = planes_from_contacts(l[rows], poses, cfg.footprint.wheels_xy_m, cz[rows], ok[rows])
        for col in ("h", "roll", "pitch", "nx", "ny", "nz", "valid"):
            planes.loc[rows, col] = fixed[col].to_numpy()
    bits = (bridged * (1 << np.arange(bridged.shape[1]))).sum(axis=1)
    planes["bridged"] = bits.astype(np.int16)
    obs = observed_at(first)
    planes["observed_at"] = np.where(np.isfinite(obs), obs, np.nan)
    at = 0
    for q in parts:
        n = len(q.planes)
        q.contacts.update(cz=cz[at : at + n], valid=ok[at : at + n], bridged=bridged[at : at + n])
        at += n
    return planes, gaps


def contacts_table(planes: pd.DataFrame, parts, n_wheels: int) -> pd.DataFrame:
    """One row per plane and wheel: where the wheel touches the ground."""
    keys = ("cx", "cy", "cz", "valid", "bridged")
    c = {k: np.concatenate([q.contacts[k] for q in parts]) for k in keys}
    return pd.DataFrame(
        {
            "l": np.repeat(planes.l.to_numpy(), n_wheels),
            "t": np.repeat(planes.t.to_numpy(), n_wheels),
            "wheel": np.tile(np.arange(n_wheels, dtype=np.int16), len(planes)),
            "x": c["cx"].ravel(),
            "y": c["cy"].ravel(),
            "z": c["cz"].ravel(),
            "valid": c["valid"].ravel(),
            "bridged": c["bridged"].ravel(),
        }
    )


def mesh_summary(parts, tc) -> tuple[dict, list[str]]:
    """The meshes' sizes and the simplified mesh's vertical error, over the tiles."""
    reports = [q.report for q in parts]
    n_full = sum(r.triangles_full for r in reports)
    n_simple = sum(r.triangles_simplified for r in reports)
    w_rms = np.sqrt(sum(r.vertical_rms_m**2 * r.triangles_full for r in reports) / max(n_full, 1))
    warnings = []
    if w_rms > tc.simplify_max_rms_m:
        warnings.append(
            f"simplified mesh vertical RMS {w_rms:.4f} m exceeds {tc.simplify_max_rms_m} m"
        )
    return {
        "simplifier": tc.simplifier,
        "triangles_full": n_full,
        "triangles_simplified": n_simple,
        "kept_fraction": n_simple / max(n_full, 1),
        "vertical_rms_m": float(w_rms),
        "vertical_max_m": float(max(r.vertical_max_m for r in reports)),
        "tolerance_m": min((r.tolerance_m for r in reports if r.tolerance_m), default=None),
        "repaired": {
            k: sum(r.repaired.get(k, 0) for r in reports)
            for k in ("degenerate", "duplicated", "non_manifold", "flipped")
        },
    }, warnings


def write_outputs(out: StageWriter, parts, planes, contacts) -> None:
    """The two meshes, contacts and planes (dem.npz is written as the tiles finish)."""
    write_ply_meshes(out.path("terrain.ply"), [(q.verts, q.tris) for q in parts])
    write_ply_meshes(out.path("terrain_simplified.ply"), [(q.s_verts, q.s_tris) for q in parts])
    out.table("contacts.parquet", contacts)
    out.table("planes.parquet", planes)


def run_model(
    run_dir: Path | str,
    cfg: AamrConfig,
    window: tuple[float, float] | None = None,
    reject: bool = True,
) -> ModelResult:
    """Model the terrain of ``run_dir/ingest``; returns the manifest."""
    window, run = checked_window(window), RunDir(run_dir)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    inputs = run.input_records("model")
    check_sees_ground(run, cfg)
    timings["verify_s"] = time.perf_counter() - t0
    cloud = read_cloud(run)
    timings["read_s"] = time.perf_counter() - t0
    p = ground_params(cfg, reject)
    tiles = plan_tiles(cloud, cfg, p.cell_m)
    l_ranges = [tile.l_range or (np.nan, np.nan) for tile, _ in tiles]
    with run.writer("model") as out:
        # dem.npz is deflated on a thread of its own while the tiles are modelled, each
        # tile's grid as soon as it and the ones before it are done.
        with (
            dem_writer(out.path("dem.npz"), p.cell_m, l_ranges) as add_dem,
            ThreadPoolExecutor(max_workers=1) as dem_pool,
        ):
            written = []

            def done(k: int, q: _TileResult) -> None:
                written.append(dem_pool.submit(add_dem, k, q.dem.layers()))

            t1 = time.perf_counter()
            parts = _model_tiles(tiles, cloud, cfg, p, timings, done)
            timings["tiles_s"] = time.perf_counter() - t1
            planes = pd.concat([q.planes for q in parts], ignore_index=True)
            planes, gaps = bridge(planes, parts, cfg)
            win, warnings_win = _window(run, cfg, window, planes, cloud)
            check_window(planes, win, cloud, cfg.terrain.plane_step_m)
            contacts = contacts_table(planes, parts, len(cfg.footprint.wheels_xy_m))
            mesh, warnings = mesh_summary(parts, cfg.terrain)
            warnings = warnings_win + warnings
            t1 = time.perf_counter()
            write_outputs(out, parts, planes, contacts)
            for f in written:
                f.result()
        timings["write_s"] = time.perf_counter() - t1
        length = float(np.ptp(cloud.traj.l.to_numpy()))
        timings["total_s"] = time.perf_counter() - t0
        man = out.finish(
            inputs,
            model_config(cfg, window, reject),
            {"planes": int(len(planes)), "planes_valid": int(planes.valid.sum())},
            timings,
            warnings,
            window_l_m=list(win),
            dem=dem_summary(parts, p.cell_m),
            mesh=mesh,
            planes=planes_summary(planes, gaps, cfg.terrain.bridge_max_m),
            seconds_per_metre={k: v / max(length, 1e-9) for k, v in timings.items()},
        )
        return ModelResult.of(man)


def _window(run: RunDir, cfg: AamrConfig, window, planes: pd.DataFrame, cloud: Cloud):
    """The analysed window (:func:`analysed_window`, else :func:`known_stretch`) and
    the warning that says so where none was set."""
    win = analysed_window(run, cfg, window)
    if win is not None:
        return win, []
    win = known_stretch(planes, cloud)
    return win, [
        f"analysed window not set (--window, [analysis] window_l_m in "
        f"dataset.toml, [simulation] window_l_m): the longest stretch of known "
        f"ground, l in [{win[0]:.2f}, {win[1]:.2f}] m"
    ]


def dem_summary(parts, cell_m: float) -> dict:
    """The manifest's record of the tiles' ground grids."""
    dems = [q.dem for q in parts]
    return {
        "tiles": len(dems),
        "cell_m": cell_m,
        "shapes": [list(d.heights.shape) for d in dems],
        "cells": {k: sum(d.label_counts()[k] for d in dems) for k in dems[0].label_counts()},
        "returns_used": int(sum(q.n_points for q in parts)),
    }


def planes_summary(planes: pd.DataFrame, gaps: list[float], bridge_max_m: float) -> dict:
    """The manifest's record of the planes and the occlusion gaps bridged under them."""
    return {
        "count": int(len(planes)),
        "valid": int(planes.valid.sum()),
        "l_range_m": [float(planes.l.min()), float(planes.l.max())],
        "bridged": int(np.count_nonzero(planes.bridged)),
        "bridged_gaps": len(gaps),
        "longest_bridged_gap_m": float(max(gaps, default=0.0)),
        "bridge_max_m": bridge_max_m,
    }


@dataclass
class _TileResult:
    tile: Tile
    dem: Dem
    planes: pd.DataFrame
    contacts: dict
    verts: np.ndarray
    tris: np.ndarray
    s_verts: np.ndarray
    s_tris: np.ndarray
    report: MeshReport
    n_points: int


def _add(timings: dict, key: str, t0: float) -> None:
    timings[key] = timings.get(key, 0.0) + time.perf_counter() - t0


def _model_tiles(tiles, cloud: Cloud, cfg: AamrConfig, p: GroundParams, timings: dict, done=None):
    """Every tile modelled, two at a time: numpy, scipy.ndimage, OpenCV and the
    simplifier release the GIL for most of a tile's work. ``timings`` adds up each step
    over the tiles (so over both threads). ``done(k, result)``, if given, is called
    for the tiles in order as they are done."""

    def one(item):
        tile, sel = item
        c, own = cloud, {}
        r = _model_tile(
            tile, c.x[sel], c.y[sel], c.z[sel], c.t[sel], c.scan[sel], c.traj, cfg, p, own
        )
        return r, own

    workers = max(1, min(TILE_WORKERS, len(tiles), cores()))
    results = []
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for k, (r, own) in enumerate(pool.map(one, tiles)):
            if done is not None:
                done(k, r)
            results.append(r)
            for key, v in own.items():
                timings[key] = timings.get(key, 0.0) + v
    return results


def _model_tile(
    tile: Tile, x, y, z, tp, scan, traj, cfg: AamrConfig, p: GroundParams, timings: dict
) -> _TileResult:
    """Ground grid, meshes, contacts, planes and observed_at of one stretch of the run."""
    fp, tc = cfg.footprint, cfg.terrain
    t0 = time.perf_counter()
    x0, y0, shape = grid_extent(x, y, p.cell_m)
    dem = build_dem(x, y, z, x0, y0, shape, p, scan)
    grid = dem.grid()
    _add(timings, "grid_s", t0)
    t0 = time.perf_counter()
    verts, tris, nodes = grid_mesh(grid)
    _add(timings, "mesh_s", t0)
    t0 = time.perf_counter()
    z0 = float(np.nanmedian(dem.heights)) if verts.size else 0.0
    s_verts, s_tris, report = simplify(
        grid,
        verts,
        tris,
        nodes,
        z0,
        max_rms_m=tc.simplify_max_rms_m,
        method=tc.simplifier,
        tolerance_m=tc.simplify_tolerance_m,
    )
    _add(timings, "simplify_s", t0)
    t0 = time.perf_counter()
    planes, c = plane_sequence(
        traj,
        grid,
        fp.wheels_xy_m,
        fp.wheel_radius_m,
        fp.wheel_width_m,
        tile.l,
        min_coverage=tc.min_wheel_coverage,
        along_m=tc.contact_along_m,
    )
    _add(timings, "contacts_planes_s", t0)
    t0 = time.perf_counter()
    h_at, ok_at = grid.sample(x, y)
    ground_pts = ok_at & (z - h_at < p.max_above_m)
    first = first_seen_grid(x[ground_pts], y[ground_pts], tp[ground_pts], x0, y0, p.cell_m, shape)
    wf = wheel_first_seen(
        first,
        x0,
        y0,
        p.cell_m,
        c["cx"],
        c["cy"],
        planes.yaw.to_numpy(),
        fp.wheel_radius_m,
        fp.wheel_width_m,
    )
    c["first_seen"] = wf
    _add(timings, "observed_s", t0)
    return _TileResult(tile, dem, planes, c, verts, tris, s_verts, s_tris, report, int(x.size))
