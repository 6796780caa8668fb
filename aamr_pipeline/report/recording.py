"""The run's Rerun recording: one RecordingStream, saved to RUN/report/recording.rrd with
an embedded blueprint (blueprint.py) so that the viewer opens ready to use. Nothing is
spawned or served.

Frames: ``world`` holds what is expressed in world coordinates (cloud, meshes,
trajectory, contacts, planes, the PFC's coincident points under ``world/coincident``);
``world/robot/<name>`` carries that robot's pose, and only its body, legs and wheels,
expressed in the body frame, sit under it.

Timelines: ``time`` (seconds since the first INS record) and ``distance`` (travelled
distance l in millimetres: Rerun's sequence timelines are integers) hold every row;
``event`` (seconds, as ``time``) holds the moving rows within the event's window again,
the timeline the viewer opens on (blueprint.py).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from ..along import terrain_along, valid_planes
from ..errors import DataError
from ..frames import euler_to_matrix
from ..io import atomic_path
from ..table1 import colour, display_name, ordered
from .blueprint import EVENT_TIMELINE, blueprint, event_span, find_event

LABEL_COLOURS = {
    "ground": (150, 110, 70),
    "vegetation": (60, 170, 60),
    "obstacle": (200, 60, 40),
    "miss": (0, 0, 0),
}
MAX_CLOUD_POINTS = 400_000
ROBOT_EVERY = 5  # draw the robots at 10 Hz
# Without SeriesLines, Rerun colours a series by a hash of its path: controllers came out
# in near-identical blues. Each controller's series take its colour (table1.py); the
# terrain's roll is the one series that is not a controller's.
TERRAIN_SERIES_COLOUR = (230, 230, 230)
# (timeseries.parquet column, entity under plots/, scale to the plotted unit, legend
# suffix, line width): d and u on panels of their own (m, m/s), leg 2 drawn thicker.
SERIES_PLOTS = (
    ("roll", "roll", 180 / np.pi, "", 1.5),
    ("beta", "beta", 180 / np.pi, "", 1.5),
    ("dgamma", "dgamma", 180 / np.pi, "", 1.5),
    ("cost", "cost", 1.0, "", 1.5),
    ("d1", "legs/d/d1", 1.0, " d1", 1.0),
    ("d2", "legs/d/d2", 1.0, " d2", 2.5),
    ("u1", "legs/u/u1", 1.0, " u1", 1.0),
    ("u2", "legs/u/u2", 1.0, " u2", 2.5),
    ("solve_s", "solve_time_ms", 1e3, "", 1.5),
)


def height_colours(z: np.ndarray) -> np.ndarray:
    finite = z[np.isfinite(z)]  # np.percentile of these: nanpercentile's, 3x faster
    lo, hi = np.percentile(finite, [2, 98]) if finite.size else (0.0, 1.0)
    t = np.clip((z - lo) / max(hi - lo, 1e-6), 0, 1)
    return np.column_stack(
        [40 + 200 * t, 90 + 120 * (1 - np.abs(2 * t - 1)), 220 - 200 * t]
    ).astype(np.uint8)


def read_ply_mesh(path: Path):
    import trimesh

    try:
        # trimesh's stubs: load returns a Geometry, a Trimesh with force="mesh"
        m: trimesh.Trimesh = trimesh.load(path, process=False, force="mesh")  # type: ignore[assignment]
        return np.asarray(m.vertices, dtype=float), np.asarray(m.faces, dtype=np.int64)
    except (OSError, ValueError, KeyError, IndexError, AttributeError, TypeError) as err:
        raise DataError(f"{path}: not a readable PLY mesh ({err})") from None


@dataclass
class ReportData:
    """What the report draws, read through the run directory (report.run.load)."""

    traj: pd.DataFrame
    planes: pd.DataFrame
    contacts: pd.DataFrame
    ts: pd.DataFrame
    summary: dict
    width_m: float  # the robot's L, as simulated
    points: pd.DataFrame  # x, y, z, scan, beam
    meshes: dict[str, tuple[np.ndarray, np.ndarray]]  # "full", "simplified"
    labels: pd.DataFrame | None = None  # truth labels per (scan, beam), synthetic data


def _stream(name: str):
    import rerun as rr

    return rr.RecordingStream("aamr-pipeline", recording_id=f"run:{name}")


def _log_scene(rec, data: ReportData, summary_md: str, logged: dict) -> None:
    """Static: axes, the decimated cloud, both meshes, the trajectory, Table 1."""
    import rerun as rr

    traj = data.traj
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    o = traj[["x", "y", "z"]].to_numpy()[0]
    rec.log(
        "world/axes",
        rr.Arrows3D(
            origins=[o, o, o], vectors=np.eye(3), colors=[(255, 0, 0), (0, 255, 0), (0, 0, 255)]
        ),
        static=True,
    )
    pts = data.points.iloc[:: max(1, int(np.ceil(len(data.points) / MAX_CLOUD_POINTS)))]
    xyz = pts[["x", "y", "z"]].to_numpy()
    if data.labels is not None:
        lab = pts.merge(data.labels, on=["scan", "beam"], how="left")["label"].astype(str)
        cols = np.array([LABEL_COLOURS.get(v, (120, 120, 120)) for v in lab], dtype=np.uint8)
    else:
        cols = height_colours(xyz[:, 2])
    rec.log("world/cloud", rr.Points3D(xyz, colors=cols, radii=0.008), static=True)
    logged["world/cloud"] = len(xyz)
    for name, (v, f) in data.meshes.items():
        rec.log(
            f"world/terrain/{name}",
            rr.Mesh3D(
                vertex_positions=v, triangle_indices=f, vertex_colors=height_colours(v[:, 2])
            ),
            static=True,
        )
        logged[f"world/terrain/{name}"] = len(f)
    rec.log(
        "world/trajectory",
        rr.LineStrips3D([traj[["x", "y", "z"]].to_numpy()], colors=(240, 200, 30), radii=0.01),
        static=True,
    )
    rec.log("summary", rr.TextDocument(summary_md, media_type=rr.MediaType.MARKDOWN), static=True)


def _log_terrain(rec, data: ReportData, idx, logged: dict) -> None:
    """Over time: the wheel contacts of the footprint and the terrain plane's patch."""
    import rerun as rr

    pl = valid_planes(data.planes).iloc[::ROBOT_EVERY]
    c = data.contacts[data.contacts.valid & data.contacts.l.isin(pl.l)]
    groups = c.groupby("l", sort=True)
    lc = np.array(sorted(groups.groups))
    rec.send_columns(
        "world/contacts",
        indexes=idx(groups.t.first().to_numpy(), lc),
        columns=rr.Points3D.columns(
            positions=c.sort_values("l")[["x", "y", "z"]].to_numpy()
        ).partition(groups.size().to_numpy()),
    )
    logged["world/contacts"] = int(len(lc))
    R = euler_to_matrix(pl.roll.to_numpy(), pl.pitch.to_numpy(), pl.yaw.to_numpy())
    corners = np.array(
        [[0.7, 0.7, 0], [0.7, -0.7, 0], [-0.7, -0.7, 0], [-0.7, 0.7, 0], [0.7, 0.7, 0]]
    )
    patch = pl[["x", "y", "h"]].to_numpy()[:, None, :] + np.einsum("nij,kj->nki", R, corners)
    rec.send_columns(
        "world/terrain/plane",
        indexes=idx(pl.t, pl.l),
        columns=rr.LineStrips3D.columns(strips=list(patch)).partition(np.ones(len(pl), dtype=int)),
    )
    logged["world/terrain/plane"] = len(pl)


def robot_poses(s: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """The body poses the simulator computed (timeseries.parquet rows): positions (N, 3)
    and rotations (N, 3, 3) from the stored ZYX angles."""
    p = s[["x", "y", "z"]].to_numpy()
    return p, euler_to_matrix(s.roll.to_numpy(), s.pitch.to_numpy(), s.yaw.to_numpy())


def _log_robot(rec, name: str, s: pd.DataFrame, L: float, idx, logged: dict) -> None:
    """One controller's robot: its pose per step, a static body, legs that follow d1,
    d2 and wheels at the contact points, as simulated."""
    import rerun as rr

    sd = s.iloc[::ROBOT_EVERY]
    p, R = robot_poses(sd)
    base, rgb, ix = f"world/robot/{name}", colour(name), idx(sd.t, sd.l)
    rec.send_columns(base, indexes=ix, columns=rr.Transform3D.columns(translation=p, mat3x3=R))
    rec.log(
        f"{base}/body",
        rr.Boxes3D(
            half_sizes=[[0.35, L / 2, 0.08]], colors=rgb, fill_mode=rr.components.FillMode.Solid
        ),
        static=True,
    )
    legs = [
        np.array([[0, L / 2, 0], [0, L / 2, -a], [0, -L / 2, -b], [0, -L / 2, 0]])
        for a, b in zip(sd.d1, sd.d2, strict=True)
    ]
    rec.send_columns(
        f"{base}/legs",
        indexes=ix,
        columns=rr.LineStrips3D.columns(strips=legs).partition(np.ones(len(legs), dtype=int)),
    )
    rec.log(f"{base}/legs", rr.LineStrips3D.from_fields(colors=rgb), static=True)
    wheels = np.stack([legs_[[1, 2]] for legs_ in legs]).reshape(-1, 3)
    rec.send_columns(
        f"{base}/wheels",
        indexes=ix,
        columns=rr.Points3D.columns(positions=wheels).partition(np.full(len(sd), 2)),
    )
    rec.log(f"{base}/wheels", rr.Points3D.from_fields(radii=0.06, colors=rgb), static=True)
    logged[base] = len(sd)


def _log_coincident(rec, name: str, s: pd.DataFrame, data: ReportData, idx, logged) -> None:
    """A PFC's coincident points, on the previewed terrain ahead of the robot: world
    coordinates, so under ``world/coincident`` (no robot's transform above them). On the
    terrain's surface: drawn as large as the wheels, so that they show through the mesh."""
    import rerun as rr

    sd = s.iloc[::ROBOT_EVERY]
    cp = sd.coincident.to_numpy()
    if not len(cp) or not any(len(v) for v in cp):
        return
    T = float(np.median(np.diff(s.t)))
    tt = np.concatenate([t0 + T * np.asarray(o, float) for t0, o in zip(sd.t, cp, strict=True)])
    ahead = terrain_along(tt, data.traj, data.planes)
    entity = f"world/coincident/{name}"
    rec.send_columns(
        entity,
        indexes=idx(sd.t, sd.l),
        columns=rr.Points3D.columns(
            positions=np.column_stack([ahead["x"], ahead["y"], ahead["h"]])
        ).partition(np.array([len(o) for o in cp])),
    )
    rec.log(entity, rr.Points3D.from_fields(colors=colour(name), radii=0.06), static=True)
    logged[entity] = len(cp)


def _log_series(rec, data: ReportData, controllers, idx, logged: dict) -> None:
    """Time series, in bulk; each with its style, static (it holds for every time). The
    terrain's roll is drawn over the simulated interval, as the controllers' series."""
    import rerun as rr

    pv = valid_planes(data.planes)
    pv = pv[pv.t.between(data.ts.t.min(), data.ts.t.max())]
    rec.log(
        "plots/roll/terrain",
        rr.SeriesLines(colors=TERRAIN_SERIES_COLOUR, names="terrain roll"),
        static=True,
    )
    rec.send_columns(
        "plots/roll/terrain",
        indexes=idx(pv.t, pv.l),
        columns=rr.Scalars.columns(scalars=np.degrees(pv.roll.to_numpy())),
    )
    for name in controllers:
        s = data.ts[data.ts.controller == name]
        ix = idx(s.t, s.l)
        for col, path, scale, suffix, width in SERIES_PLOTS:
            entity = f"plots/{path}/{name}"
            style = rr.SeriesLines(
                colors=colour(name), names=display_name(name) + suffix, widths=width
            )
            rec.log(entity, style, static=True)
            rec.send_columns(
                entity, indexes=ix, columns=rr.Scalars.columns(scalars=s[col].to_numpy() * scale)
            )
            logged[entity] = len(s)


def _log_moving(rec, data: ReportData, controllers, idx, logged: dict, span=None) -> None:
    """What moves: contacts and planes, robots, coincident points, series; ``span``
    (t_lo, t_hi): only the rows within it (the coincident points' terrain ahead is
    still the whole run's)."""
    ts, planes = data.ts, data.planes
    if span is not None:
        ts, planes = ts[ts.t.between(*span)], planes[planes.t.between(*span)]
    _log_terrain(rec, replace(data, planes=planes), idx, logged)
    for n in controllers:
        s = data.ts[data.ts.controller == n].reset_index(drop=True)
        if span is not None:  # from a row the whole run's robots are drawn at
            inside = np.flatnonzero(s.t.between(*span).to_numpy())
            first = -(-inside[0] // ROBOT_EVERY) * ROBOT_EVERY
            s = s.iloc[first : inside[-1] + 1].reset_index(drop=True)
        _log_robot(rec, n, s, data.width_m, idx, logged)
        _log_coincident(rec, n, s, data, idx, logged)
    _log_series(rec, replace(data, ts=ts, planes=planes), controllers, idx, logged)


def write_recording(data: ReportData, out: Path, summary_md: str, name: str) -> dict:
    """Write ``out``; returns what was logged (entity paths and row counts)."""
    import rerun as rr

    t_ref = float(data.traj.t.iloc[0])

    def idx(t, l):
        return [
            rr.TimeColumn("time", duration=np.asarray(t, float) - t_ref),
            rr.TimeColumn("distance", sequence=np.round(np.asarray(l) * 1000).astype(np.int64)),
        ]

    def event_idx(t, l):
        return [rr.TimeColumn(EVENT_TIMELINE, duration=np.asarray(t, float) - t_ref)]

    rec = _stream(name)
    if not rec.is_enabled():
        raise DataError(f"{out}: Rerun logging is disabled in this environment (RERUN=off?)")
    controllers = ordered(data.summary["controllers"])
    event = find_event(data.ts, controllers, t_ref)
    t0, t1 = float(data.ts.t.min()) - t_ref, float(data.ts.t.max()) - t_ref
    layout = blueprint(controllers, event, t0, t1)
    lo, hi = event_span(event, t0, t1)
    logged: dict[str, int] = {}
    with atomic_path(out) as tmp:
        rec.save(tmp, default_blueprint=layout)
        _log_scene(rec, data, summary_md, logged)
        _log_moving(rec, data, controllers, idx, logged)
        _log_moving(rec, data, controllers, event_idx, {}, (lo + t_ref, hi + t_ref))
        rec.flush()
        rec.disconnect()
    return logged
