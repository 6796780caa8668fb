"""The run directory: the contract between the stages, owned here and nowhere else.

For each stage this module declares its output files with their schemas, the files of
earlier stages (and of the dataset) it reads, and the config sections its result
depends on. It reads and writes those files, writes the one manifest shape, and derives
the fingerprint that ``aamr run`` compares to decide whether a stage is current.

::

    RUN/ingest/   points.parquet trajectory.parquet cloud.ply manifest.json
    RUN/model/    dem.npz terrain.ply terrain_simplified.ply contacts.parquet
                  planes.parquet manifest.json
    RUN/simulate/ timeseries.parquet summary.json manifest.json
    RUN/report/   recording.rrd report.md figures/*.png manifest.json
    RUN/export/   cloud.laz dem.tif terrain_simplified.ply terrain_simplified.json
                  run.gpkg manifest.json   (optional: `aamr export`, `aamr run --export`)
    RUN/replay/   latency.parquet timeseries.parquet planes.parquet summary.json
                  recording.rrd manifest.json   (`aamr replay`, from the dataset; not
                  a stage of `aamr run`, the recording unless --no-recording)

Every manifest has the keys of :data:`MANIFEST_KEYS`: ``inputs`` (each file read, as
``stage/name`` or ``dataset/...``/``truth/...``, with its path and SHA-256; for an
earlier stage's manifest, the digest of all it says but :data:`WHEN_KEYS`), the
resolved ``config``, the ``outputs`` (name -> SHA-256), ``counts``, ``timings``,
``warnings``, ``packages``, the ``fingerprint`` (a digest of the inputs' hashes and
the config) and ``manifest_sha256``, the manifest's own hash (:func:`seal`). A stage
adds its own details beside them.

Opening a stage's files checks them: the manifest must be there, readable and match
its own hash, every output must hash to what the manifest recorded, and the stage's
recorded inputs (the earlier stages' manifests among them: a hash chain) must be the
files the earlier stages hold now. A file that fails is refused with its name
and what to rerun; nothing computes on an edited or mismatched input.

The package's modules: ``contract`` (the schemas, the stages, the manifest shape),
``directory`` (:class:`RunDir`: the paths, the checked reads, the writers),
``writer`` (:class:`StageWriter`), ``manifest`` (seal, digests, strict JSON and its
shapes), ``transaction`` (the lock and the journal of ``aamr run``), ``tables`` and
``dem`` (the Parquet tables and dem.npz). Every public name is imported from here.
"""

from __future__ import annotations

from .contract import (
    BOOL,
    CONTACT_POINT_COLUMNS,
    CONTACTS,
    DEM_LAYERS,
    F32,
    F64,
    FINITE,
    I16,
    I32,
    I64,
    LATENCY,
    MANIFEST,
    MANIFEST_KEYS,
    METRICS,
    NUMBER,
    OPTIONAL_NUMBER,
    ORDER,
    PIPELINE,
    PLANES,
    POINTS,
    POSE_COLUMNS,
    REPLAY_PLANES,
    SCHEMAS,
    SEAL,
    SHAPES,
    STAGES,
    STR,
    TIMESERIES,
    TRAJECTORY,
    TRUTH_FILES,
    TRUTH_PLANES,
    WHEN_KEYS,
    Stage,
)
from .dem import (
    dem_writer,
    load_dem,
    save_dem,
)
from .directory import (
    RunDir,
    check_no_link,
    own_files,
)
from .manifest import (
    check_shape,
    digest,
    fingerprint,
    load_strict_json,
    seal,
    stage_config,
)
from .tables import (
    TRUTH_FINITE,
    TRUTH_FINITE_VALID,
    conform,
    read_table,
    read_truth_planes,
)
from .transaction import (
    JOURNAL,
    Journal,
    recover,
)
from .writer import (
    StageWriter,
    check_own_folder,
)

# The public names, in the order of the contract.
__all__ = [
    "F64",
    "F32",
    "I32",
    "I16",
    "I64",
    "BOOL",
    "STR",
    "POINTS",
    "TRAJECTORY",
    "PLANES",
    "TRUTH_PLANES",
    "CONTACTS",
    "POSE_COLUMNS",
    "CONTACT_POINT_COLUMNS",
    "TIMESERIES",
    "LATENCY",
    "REPLAY_PLANES",
    "SCHEMAS",
    "FINITE",
    "DEM_LAYERS",
    "Stage",
    "STAGES",
    "ORDER",
    "PIPELINE",
    "MANIFEST",
    "SEAL",
    "WHEN_KEYS",
    "MANIFEST_KEYS",
    "NUMBER",
    "OPTIONAL_NUMBER",
    "METRICS",
    "SHAPES",
    "TRUTH_FILES",
    "JOURNAL",
    "Journal",
    "recover",
    "seal",
    "digest",
    "fingerprint",
    "stage_config",
    "check_no_link",
    "load_strict_json",
    "check_shape",
    "RunDir",
    "check_own_folder",
    "own_files",
    "StageWriter",
    "conform",
    "read_table",
    "TRUTH_FINITE",
    "TRUTH_FINITE_VALID",
    "read_truth_planes",
    "save_dem",
    "dem_writer",
    "load_dem",
]
