"""The contract's declarations: the tables' schemas, the stages (their outputs, the run
files they read, the config sections their result depends on) and the one manifest
shape, with what the stages read of the manifests and of summary.json."""

from __future__ import annotations

from dataclasses import dataclass

import pyarrow as pa

F64, F32, I32, I16, I64, BOOL, STR = (
    pa.float64(),
    pa.float32(),
    pa.int32(),
    pa.int16(),
    pa.int64(),
    pa.bool_(),
    pa.string(),
)


def _schema(*cols: tuple[str, pa.DataType]) -> pa.Schema:
    return pa.schema(list(cols))


POINTS = _schema(
    ("t", F64),
    ("x", F64),
    ("y", F64),
    ("z", F64),
    ("range", F32),
    ("bearing", F32),
    ("intensity", F32),
    ("scan", I32),
    ("beam", I16),
)
TRAJECTORY = _schema(*((c, F64) for c in ("t", "x", "y", "z", "roll", "pitch", "yaw", "l")))
PLANES = _schema(
    *((c, F64) for c in ("l", "t", "x", "y", "yaw", "h", "roll", "pitch", "nx", "ny", "nz")),
    ("valid", BOOL),
    ("observed_at", F64),
    ("bridged", I16),
)
# A synthetic dataset's truth/planes.parquet: the same but ``bridged`` (it sees all ground).
TRUTH_PLANES = pa.schema([f for f in PLANES if f.name != "bridged"])
CONTACTS = _schema(
    ("l", F64),
    ("t", F64),
    ("wheel", I16),
    ("x", F64),
    ("y", F64),
    ("z", F64),
    ("valid", BOOL),
    ("bridged", BOOL),
)
# The body pose (reference point x, y, z in E^I; ZYX roll, pitch, yaw) and the two leg
# contact points (c1 left, c2 right) that the plant computed, per controller and step.
POSE_COLUMNS = ("x", "y", "z", "roll", "pitch", "yaw")
CONTACT_POINT_COLUMNS = ("c1_x", "c1_y", "c1_z", "c2_x", "c2_y", "c2_z")
TIMESERIES = _schema(
    ("controller", STR),
    ("t", F64),
    ("l", F64),
    *(
        (c, F64)
        for c in (
            "d1",
            "d2",
            "u1",
            "u2",
            "h",
            *POSE_COLUMNS,
            *CONTACT_POINT_COLUMNS,
            "gamma1",
            "gamma2",
            "dgamma",
            "beta",
            "cost",
            "cost_orientation",
            "cost_stability",
            "solve_s",
        )
    ),
    ("coincident", pa.list_(I64)),
)
# The replay's tables: one row per cycle of the loop (what each step took, in seconds;
# the resident sets in MB), and theta(l) as the ground model knew it at the end.
LATENCY = _schema(
    ("t", F64),
    ("step", I64),
    ("scans", I64),
    *((f"{s}_s", F64) for s in ("registration", "ground", "refit", "update", "wait")),
    *((f"{s}_s", F64) for s in ("theta", "controller", "cycle")),
    ("returns_held", I64),
    ("rss_mb", F64),
    ("ground_rss_mb", F64),
    ("view_s", F64),
)
REPLAY_PLANES = _schema(
    *((c, F64) for c in ("l", "h", "roll", "pitch")), ("valid", BOOL), ("observed_at", F64)
)
SCHEMAS: dict[str, pa.Schema] = {
    "ingest/points.parquet": POINTS,
    "ingest/trajectory.parquet": TRAJECTORY,
    "model/planes.parquet": PLANES,
    "model/contacts.parquet": CONTACTS,
    "simulate/timeseries.parquet": TIMESERIES,
    "replay/latency.parquet": LATENCY,
    "replay/timeseries.parquet": TIMESERIES,
    "replay/planes.parquet": REPLAY_PLANES,
}
# Columns of the contract's tables that are finite in every row (a NaN time, position or
# distance would be carried into every later result): checked when a stage reads them.
FINITE: dict[str, tuple[str, ...]] = {
    "ingest/points.parquet": ("t", "x", "y", "z"),
    "ingest/trajectory.parquet": TRAJECTORY.names,
    "model/planes.parquet": ("l", "t", "x", "y", "yaw"),
    "model/contacts.parquet": ("l", "t"),
    "simulate/timeseries.parquet": ("t", "l"),
}
# The per-tile layers of dem.npz (one schema, one tile or many).
DEM_LAYERS = ("heights", "counts", "spread", "valid", "label", "origin")


@dataclass(frozen=True)
class Stage:
    """A stage's part of the contract: its outputs (files in its folder), the run files
    it reads (``stage/name``), and the config sections its result depends on.
    ``optional``: the outputs a run of the stage may leave out (when asked to); its
    manifest lists those it wrote."""

    name: str
    outputs: tuple[str, ...]
    reads: tuple[str, ...]
    config: tuple[str, ...]
    optional: tuple[str, ...] = ()


STAGES: dict[str, Stage] = {
    s.name: s
    for s in (
        Stage(
            "ingest",
            ("points.parquet", "trajectory.parquet", "cloud.ply"),
            (),
            ("ingest", "compute"),
        ),
        Stage(
            "model",
            (
                "dem.npz",
                "terrain.ply",
                "terrain_simplified.ply",
                "contacts.parquet",
                "planes.parquet",
            ),
            ("ingest/points.parquet", "ingest/trajectory.parquet", "ingest/manifest.json"),
            ("terrain", "footprint", "simulation", "compute"),
        ),
        Stage(
            "simulate",
            ("timeseries.parquet", "summary.json"),
            ("ingest/trajectory.parquet", "ingest/manifest.json", "model/planes.parquet"),
            ("robot", "simulation", "contact", "footprint", "compute", "controllers"),
        ),
        Stage(
            "report",
            ("recording.rrd", "report.md", "figures"),
            (
                "ingest/points.parquet",
                "ingest/trajectory.parquet",
                "ingest/manifest.json",
                "model/dem.npz",
                "model/terrain.ply",
                "model/terrain_simplified.ply",
                "model/contacts.parquet",
                "model/planes.parquet",
                "model/manifest.json",
                "simulate/timeseries.parquet",
                "simulate/summary.json",
                "simulate/manifest.json",
            ),
            (),
        ),
        # Optional (`aamr export`, `aamr run --export`): the results in a projected CRS.
        Stage(
            "export",
            (
                "cloud.laz",
                "dem.tif",
                "terrain_simplified.ply",
                "terrain_simplified.json",
                "run.gpkg",
            ),
            (
                "ingest/points.parquet",
                "ingest/trajectory.parquet",
                "ingest/manifest.json",
                "model/dem.npz",
                "model/terrain_simplified.ply",
                "model/planes.parquet",
                "model/manifest.json",
                "simulate/summary.json",
                "simulate/manifest.json",
            ),
            ("terrain", "export", "compute"),
        ),
        # `aamr replay`: the robot's loop as the log plays, from the dataset itself (no
        # stage reads it, nor it another stage); its recording unless --no-recording.
        Stage(
            "replay",
            (
                "latency.parquet",
                "timeseries.parquet",
                "planes.parquet",
                "summary.json",
                "recording.rrd",
            ),
            (),
            (
                "ingest",
                "terrain",
                "footprint",
                "robot",
                "simulation",
                "contact",
                "compute",
                "controllers",
            ),
            optional=("recording.rrd",),
        ),
    )
}
# The chain of stages `aamr run` knows, in order (each reads only those before it); the
# replay stands apart from it.
ORDER = tuple(s for s in STAGES if s != "replay")
# The stages `aamr run` always runs (export only when asked).
PIPELINE = ORDER[:4]
MANIFEST = "manifest.json"
# A manifest's own hash (rundir.seal): an edit of the manifest is seen like an edit of
# the files it lists.
SEAL = "manifest_sha256"
# What a manifest says of when and with what, not of what: left out of the digest that
# later stages record of it, so that a rerun making the same files keeps them current.
WHEN_KEYS = ("timings", "throughput", "seconds_per_metre", "packages", SEAL)
MANIFEST_KEYS = (
    "stage",
    "fingerprint",
    "inputs",
    "config",
    "outputs",
    "counts",
    "timings",
    "warnings",
    "packages",
    SEAL,
)
# What the stages read of the manifests and of summary.json beyond the one shape: key
# paths ("*": every entry of a table, which may not be empty) and the JSON types there. A
# file without them is refused with its name, never half-read.
NUMBER = (int, float)
OPTIONAL_NUMBER = (int, float, type(None))
METRICS = ("dh_max_m", "roll_max_deg", "dgamma_max_deg", "beta_min_deg")
SHAPES: dict[str, dict[tuple[str, ...], tuple[type, ...] | type]] = {
    "ingest/manifest.json": {
        ("dataset",): str,
        ("dataset_spec",): dict,
        ("formats", "ins"): str,
        ("formats", "laser"): str,
        ("counts", "scans"): int,
        ("counts", "points"): int,
        ("time_base", "laser_time_offset_s_applied"): NUMBER,
        ("inputs", "dataset/dataset.toml", "path"): str,
        ("inputs", "dataset/ins", "path"): str,
        ("inputs", "dataset/laser", "path"): str,
    },
    "model/manifest.json": {
        ("window_l_m",): list,
        ("window_l_m", "*"): NUMBER,
        ("dem", "cells"): dict,
        ("mesh", "triangles_full"): int,
        ("mesh", "triangles_simplified"): int,
        ("mesh", "vertical_rms_m"): NUMBER,
    },
    "simulate/manifest.json": {("config", "sections", "robot", "width_m"): NUMBER},
    "report/manifest.json": {},
    "export/manifest.json": {("crs", "wkt"): str},
    "replay/manifest.json": {},
    "simulate/summary.json": {
        ("controllers",): dict,
        **{("controllers", "*", m): NUMBER for m in METRICS},
        ("controllers", "*", "stability_increment_pct"): OPTIONAL_NUMBER,
        ("window_l_m",): list,
        ("window_l_m", "*"): NUMBER,
        ("steps",): int,
        ("step_s",): NUMBER,
        ("plant",): str,
    },
}
TRUTH_FILES = ("planes.parquet", "returns.parquet")
