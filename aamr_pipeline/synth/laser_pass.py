"""The laser pass of `aamr synth`: the scans ray-cast chunk by chunk (synth.scanner) and
written as they go, scans.parquet and truth/returns.parquet, with when the ground
under each l's wheels was first seen (for observed_at of theta(l))."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from ..config import AamrConfig, VehicleSensorsConfig
from ..io import ChunkedParquetWriter
from ..model.contacts import first_seen_grid, wheel_first_seen
from .laser import GROUND, LABELS
from .scanner import (
    LaserTally,
    beam_model,
    cast_chunk,
    chunk_rays,
    grass_returns,
    measure,
    note_ground_ahead,
    scan_stamps,
)
from .scenarios import World, _rng

SCAN_SCHEMA = pa.schema(
    [
        ("stamp", pa.float64()),
        ("angle_min", pa.float64()),
        ("angle_increment", pa.float64()),
        ("time_increment", pa.float64()),
        ("range_min", pa.float64()),
        ("range_max", pa.float64()),
        ("ranges", pa.list_(pa.float32())),
        ("intensities", pa.list_(pa.float32())),
    ]
)
RETURNS_SCHEMA = pa.schema(
    [
        ("scan", pa.int32()),
        ("beam", pa.int16()),
        ("t", pa.float64()),
        ("label", pa.dictionary(pa.int8(), pa.string())),
        ("x", pa.float64()),
        ("y", pa.float64()),
        ("z", pa.float64()),
    ]
)


def laser_pass(
    tmp: Path,
    world: World,
    poses: dict,
    sensors: VehicleSensorsConfig,
    planes_l: dict,
    robot: AamrConfig,
    progress,
) -> dict:
    """Ray-cast the scans chunk by chunk, writing scans.parquet and truth/returns.parquet."""
    opts = world.opts
    lc = sensors.laser
    beams = beam_model(lc)
    geo = beams["geo"]
    n_scans, stamps_true, stamps_unix = scan_stamps(poses, beams, lc)
    scans_per_chunk = max(1, int(round(opts.chunk_s / geo["scan_period_s"])))
    tree_s, _ = world.lane.to_lane(world.trees.x, world.trees.y)
    tally = LaserTally()
    label_dict = pa.array(LABELS, pa.string())
    with (
        ChunkedParquetWriter(tmp / "scans.parquet", SCAN_SCHEMA) as scans_w,
        ChunkedParquetWriter(tmp / "truth" / "returns.parquet", RETURNS_SCHEMA) as ret_w,
    ):
        for ci, a in enumerate(range(0, n_scans, scans_per_chunk)):
            b = min(n_scans, a + scans_per_chunk)
            tb, origins, dirs, R_v = chunk_rays(poses, beams, stamps_true[a:b])
            hits = cast_chunk(world, tree_s, origins, dirs)
            t_hit, kind = grass_returns(world, hits, origins, dirs, _rng(opts.seed, 1000 + ci))
            rng_noise = _rng(opts.seed, 5000 + ci)
            meas, intensity, true_pts = measure(
                lc, opts.noise, hits, t_hit, kind, origins, dirs, rng_noise, tally
            )
            tally.counts += np.bincount(kind, minlength=4)
            note_ground_ahead(tally, beams["bearings"], b - a, kind, R_v, true_pts, origins)
            # Ground first seen, for observed_at of theta(l).
            gmask = kind == GROUND
            _update_first_seen(
                planes_l, true_pts[gmask], tb[gmask], robot.terrain.dem_cell_m, robot.footprint
            )
            scans_w.write(_scan_table(stamps_unix[a:b], geo, lc, meas, intensity))
            ret_w.write(_returns_table(a, b, geo["n_beams"], tb, kind, true_pts, label_dict))
            if progress is not None:
                progress(b, n_scans)
    return _laser_summary(n_scans, geo["n_beams"], tally, planes_l)


def _scan_table(stamps_unix, geo: dict, lc, meas, intensity) -> pa.Table:
    nb = stamps_unix.size
    n_beams = geo["n_beams"]
    return pa.table(
        {
            "stamp": stamps_unix,
            "angle_min": np.full(nb, geo["angle_min"]),
            "angle_increment": np.full(nb, geo["angle_increment"]),
            "time_increment": np.full(nb, geo["time_increment"]),
            "range_min": np.full(nb, lc.range_min_m),
            "range_max": np.full(nb, lc.range_max_m),
            "ranges": _list_array(meas.astype(np.float32), nb, n_beams),
            "intensities": _list_array(intensity.astype(np.float32), nb, n_beams),
        },
        schema=SCAN_SCHEMA,
    )


def _returns_table(a, b, n_beams, tb, kind, true_pts, label_dict) -> pa.Table:
    return pa.table(
        {
            "scan": np.repeat(np.arange(a, b, dtype=np.int32), n_beams),
            "beam": np.tile(np.arange(n_beams, dtype=np.int16), b - a),
            "t": tb,
            "label": pa.DictionaryArray.from_arrays(pa.array(kind, pa.int8()), label_dict),
            "x": true_pts[:, 0],
            "y": true_pts[:, 1],
            "z": true_pts[:, 2],
        },
        schema=RETURNS_SCHEMA,
    )


def _laser_summary(n_scans: int, n_beams: int, tally: LaserTally, planes_l: dict) -> dict:
    fwd = np.concatenate(tally.ground_fwd) if tally.ground_fwd else np.zeros(0)
    noise_rms = float(np.sqrt(tally.noise_sq / tally.n_noise)) if tally.n_noise else 0.0
    return {
        "scans": int(n_scans),
        "beams_per_scan": int(n_beams),
        "returns": int(n_scans * n_beams),
        "labels": {name: int(c) for name, c in zip(LABELS, tally.counts, strict=True)},
        "dropouts": int(tally.n_dropout),
        "range_noise_rms_m": noise_rms,
        "ground_ahead_of_laser_m": float(np.median(fwd)) if fwd.size else float("nan"),
        "wheel_first": planes_l["first"],
    }


def _update_first_seen(planes_l: dict, pts, t, cell: float, fp) -> None:
    """Fold one chunk's ground returns into each l's per-wheel first-seen time."""
    if len(t) == 0:
        return
    x0 = np.floor(pts[:, 0].min() / cell) * cell
    y0 = np.floor(pts[:, 1].min() / cell) * cell
    shape = (int((pts[:, 1].max() - y0) / cell) + 2, int((pts[:, 0].max() - x0) / cell) + 2)
    first = first_seen_grid(pts[:, 0], pts[:, 1], t, x0, y0, cell, shape)
    sel = (planes_l["x"] > x0 - 1) & (planes_l["x"] < x0 + shape[1] * cell + 1)
    sel &= (planes_l["y"] > y0 - 1) & (planes_l["y"] < y0 + shape[0] * cell + 1)
    if not sel.any():
        return
    wf = wheel_first_seen(
        first,
        x0,
        y0,
        cell,
        planes_l["cx"][sel],
        planes_l["cy"][sel],
        planes_l["yaw"][sel],
        fp.wheel_radius_m,
        fp.wheel_width_m,
    )
    planes_l["first"][sel] = np.minimum(planes_l["first"][sel], wf)


def _list_array(values: np.ndarray, n_rows: int, n_per_row: int) -> pa.ListArray:
    offsets = np.arange(0, (n_rows + 1) * n_per_row, n_per_row, dtype=np.int32)
    return pa.ListArray.from_arrays(pa.array(offsets), pa.array(values))
