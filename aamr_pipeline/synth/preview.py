"""A Rerun recording of a synthetic dataset's ground truth, to look at before any stage
has run: the true terrain, the laser returns coloured by label, the trajectory, and the
true theta(l) as time series."""

from __future__ import annotations

import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from ..errors import DataError
from ..io import atomic_path
from ..report.recording import height_colours

LABEL_COLOURS = {
    "ground": (150, 110, 70),
    "vegetation": (60, 170, 60),
    "obstacle": (200, 60, 40),
}


def write_preview(dataset: Path | str, out: Path | str, max_points: int = 400_000) -> Path:
    """Write ``out`` (.rrd) for the dataset folder ``dataset`` (which needs truth/)."""
    import rerun as rr

    ds = Path(dataset)
    truth = ds / "truth"
    _check_truth(truth)
    meta = tomllib.loads((ds / "dataset.toml").read_text())
    name = meta.get("dataset", {}).get("name", ds.name)
    out = Path(out)
    rec = rr.RecordingStream("aamr-pipeline", recording_id=f"dataset-preview:{name}")
    blueprint = _blueprint()
    # rerun's stubs: RecordingStream.is_enabled is a module function set as a method
    if not rec.is_enabled():  # type: ignore[misc]
        raise DataError(f"{out}: Rerun logging is disabled in this environment (RERUN=off?)")
    with atomic_path(out) as tmp:
        rec.save(tmp, default_blueprint=blueprint)
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        _log_terrain(rec, truth)
        _log_returns(rec, truth, max_points)
        traj = pd.read_parquet(truth / "trajectory.parquet")
        rec.log(
            "world/trajectory",
            rr.LineStrips3D([traj[["x", "y", "z"]].to_numpy()], colors=(240, 200, 30), radii=0.02),
            static=True,
        )
        _send_planes(rec, truth, traj)
        _send_vehicle(rec, traj)
        rec.flush()
        rec.disconnect()
    return out


def _check_truth(truth: Path) -> None:
    for name in ("terrain.npz", "returns.parquet", "trajectory.parquet", "planes.parquet"):
        if not (truth / name).is_file():
            raise DataError(
                f"{truth / name}: missing (a preview needs a synthetic dataset's truth/)"
            )


def _blueprint():
    """The 3D truth view beside the theta(l) time series."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="truth"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="plots/terrain_roll_deg", name="terrain roll [deg]"),
                rrb.TimeSeriesView(origin="plots/terrain_pitch_deg", name="terrain pitch [deg]"),
                rrb.TimeSeriesView(origin="plots/terrain_h_m", name="terrain height [m]"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def _log_terrain(rec, truth: Path) -> None:
    """The true terrain as a mesh at 5x its grid cell, coloured by height."""
    import rerun as rr

    from ..grid import HeightGrid
    from ..model.mesh import grid_triangles

    path = truth / "terrain.npz"
    try:
        with np.load(path, allow_pickle=False) as z:
            grid = HeightGrid(
                z["heights"][::5, ::5].astype(float),
                float(z["origin"][0]),
                float(z["origin"][1]),
                float(z["cell"]) * 5,
                yaw=float(z["yaw"]),
            )
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as err:
        raise DataError(f"{path}: not a terrain grid of `aamr synth` ({err})") from None
    verts, tris = grid_triangles(grid)
    rec.log(
        "world/terrain/truth",
        rr.Mesh3D(
            vertex_positions=verts,
            triangle_indices=tris,
            vertex_colors=height_colours(verts[:, 2]),
        ),
        static=True,
    )


def _log_returns(rec, truth: Path, max_points: int) -> None:
    """The laser returns (misses left out), thinned to ``max_points``, one entity a label."""
    import rerun as rr

    ret = pq.read_table(truth / "returns.parquet", columns=["label", "x", "y", "z"]).to_pandas()
    ret = ret[ret.label != "miss"]
    step = max(1, int(np.ceil(len(ret) / max_points)))
    ret = ret.iloc[::step]
    for label, colour in LABEL_COLOURS.items():
        sel = ret[ret.label == label]
        rec.log(
            f"world/returns/{label}",
            rr.Points3D(sel[["x", "y", "z"]].to_numpy(), colors=colour, radii=0.01),
            static=True,
        )


def _send_planes(rec, truth: Path, traj: pd.DataFrame) -> None:
    """The valid true theta(l) (roll, pitch, height) as time series from the first pose."""
    import rerun as rr

    planes = pd.read_parquet(truth / "planes.parquet")
    planes = planes[planes.valid]
    t = planes.t.to_numpy() - traj.t.iloc[0]
    for col, path, scale in (
        ("roll", "plots/terrain_roll_deg", 180 / np.pi),
        ("pitch", "plots/terrain_pitch_deg", 180 / np.pi),
        ("h", "plots/terrain_h_m", 1.0),
    ):
        rec.send_columns(
            path,
            indexes=[rr.TimeColumn("time", duration=t)],
            columns=rr.Scalars.columns(scalars=planes[col].to_numpy() * scale),
        )


def _send_vehicle(rec, traj: pd.DataFrame) -> None:
    import rerun as rr

    pos = traj[["x", "y", "z"]].to_numpy()
    rec.send_columns(
        "world/vehicle",
        indexes=[rr.TimeColumn("time", duration=traj.t.to_numpy() - traj.t.iloc[0])],
        columns=rr.Points3D.columns(positions=pos),
    )
