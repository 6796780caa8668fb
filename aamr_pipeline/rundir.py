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
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import json
import os
import re
import shutil
import sys
import time
import zipfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

if TYPE_CHECKING:  # pandas is imported by whoever reads a table: not by every command
    import pandas as pd

from .errors import BusyError, DataError
from .interrupts import honour
from .io import (
    atomic_dir,
    input_record,
    json_text,
    npz_writer,
    package_versions,
    sha256_file,
    sha256_files,
    sweep_stale,
    sync_dir,
    tmp_name,
    write_durable,
    write_json,
)
from .preflight import run_directory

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
SCHEMAS: dict[str, pa.Schema] = {
    "ingest/points.parquet": POINTS,
    "ingest/trajectory.parquet": TRAJECTORY,
    "model/planes.parquet": PLANES,
    "model/contacts.parquet": CONTACTS,
    "simulate/timeseries.parquet": TIMESERIES,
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
    it reads (``stage/name``), and the config sections its result depends on."""

    name: str
    outputs: tuple[str, ...]
    reads: tuple[str, ...]
    config: tuple[str, ...]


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
    )
}
ORDER = tuple(STAGES)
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
_HELD: dict[str, int] = {}  # run directories this process holds, and how deeply
# The journal file of a transaction, in the run directory (hidden, never a stage's).
JOURNAL = ".aamr-transaction.json"


class Journal:
    """A transaction's stage folders, on disk as they are swapped: before each swap
    (io.atomic_dir) the folder, the hidden name its old version is kept under and the
    hidden name of the new one are written to ``RUN/.aamr-transaction.json`` and
    synced. When the transaction succeeds the journal is marked committed (after the
    swaps are synced), the old folders go, then the journal. So whatever moment a
    process dies at (``kill -9``, a power cut), the next command that holds the run
    directory finds the journal and either puts every old folder back or, once
    committed, finishes removing them (:func:`recover`)."""

    def __init__(self, root: Path):
        self.root = root
        self.file = root / JOURNAL
        self.entries: list[dict[str, str | None]] = []

    def record(self, path: Path, old: Path | None, new: Path) -> None:
        if path.parent.resolve() != self.root.resolve():
            raise RuntimeError(f"{path}: not a folder of the run directory {self.root}")
        self.entries.append(
            {"folder": path.name, "old": old.name if old else None, "new": new.name}
        )
        self._write(committed=False)

    def _write(self, committed: bool) -> None:
        data = {
            "pid": os.getpid(),
            "committed": committed,
            "entries": self.entries,
        }
        write_durable(self.file, json.dumps(data, indent=2, sort_keys=True) + "\n")

    def commit(self) -> None:
        """The new folders stay: mark it so (after syncing the swaps), then remove the
        old folders and the journal."""
        if not self.entries:
            return
        sync_dir(self.root)
        self._write(committed=True)
        _finish(self.root, self.entries)
        self.file.unlink(missing_ok=True)
        sync_dir(self.root)

    def roll_back(self) -> None:
        """Put back every folder the transaction replaced, latest first."""
        _undo(self.root, self.entries)
        self.entries.clear()
        self.file.unlink(missing_ok=True)
        sync_dir(self.root)


def _remove(path: Path) -> None:
    """Remove a folder by first renaming it out of the way (a crash meanwhile leaves
    a hidden leftover, never half a stage folder under its name)."""
    if path.is_symlink() or not path.exists():
        return
    gone = tmp_name(path)
    os.replace(path, gone)
    shutil.rmtree(gone, ignore_errors=True)


def _undo(root: Path, entries: list[dict]) -> None:
    """Each entry's folder as it was before its swap, latest first. The folder's state
    follows from what exists: the kept old folder exists once the first rename was
    made, so then the folder (new, if the second was made too) goes and the old one
    comes back; without it, nothing of the folder was moved."""
    for e in reversed(entries):
        path, new = root / e["folder"], root / e["new"]
        if new.exists():  # not renamed yet: never a stage folder
            shutil.rmtree(new, ignore_errors=True)
        if e["old"] is None:
            _remove(path)  # made by the transaction (if it got there)
        elif (root / e["old"]).exists():
            _remove(path)
            os.replace(root / e["old"], path)


def _finish(root: Path, entries: list[dict]) -> None:
    for e in entries:
        for name in (e["old"], e["new"]):
            if name is not None and (root / name).exists():
                shutil.rmtree(root / name, ignore_errors=True)


def recover(root: Path) -> str | None:
    """Complete what a transaction that died left in ``root`` (the caller holds the
    run directory, so its process is gone): roll back, or finish a committed one.
    Returns what was done, in a line, or None when there was nothing to do."""
    f = root / JOURNAL
    sweep_stale(f)
    if not (f.exists() or f.is_symlink()):
        return None
    if f.is_symlink() or not f.is_file():
        raise DataError(
            f"{f}: {'a link' if f.is_symlink() else 'not a regular file'}, where aamr keeps "
            "the journal of a run under way; remove it (nothing else was moved)"
        )
    try:
        data = json.loads(f.read_text(encoding="utf-8"))
        entries = data["entries"]
        committed = data["committed"] is True
        names = [e["folder"] for e in entries]
        if not all(
            n in STAGES
            and all(
                isinstance(e.get(k), str) and re.fullmatch(rf"\.{n}\.tmp-[\w-]+", e[k])
                for k in ("new",) + (("old",) if e.get("old") is not None else ())
            )
            for n, e in zip(names, entries, strict=True)
        ):
            raise ValueError("an entry that is not a stage folder of this run directory")
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise DataError(
            f"{f}: the journal of an interrupted `aamr run` is unreadable ({e}); the "
            "run directory may hold stages of two runs: rerun `aamr run` with --force"
        ) from None
    if committed:
        _finish(root, entries)
        done = f"finished the commit of an interrupted run ({', '.join(names)} are new)"
    else:
        _undo(root, entries)
        done = f"rolled back an interrupted run ({', '.join(dict.fromkeys(names))} put back)"
    f.unlink(missing_ok=True)
    sync_dir(root)
    return done


# Run directories under a transaction in this process, with its journal.
_JOURNALS: dict[str, Journal] = {}


def seal(man: dict) -> dict:
    """``man`` with its ``manifest_sha256``: the SHA-256 of the rest of it (``digest``:
    ``json.dumps(m, sort_keys=True)`` of the manifest without that key, as UTF-8)."""
    body = {k: v for k, v in man.items() if k != SEAL}
    return {**body, SEAL: digest(body)}


def digest(obj: Any) -> str:
    """SHA-256 of a JSON-able object in canonical form."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def fingerprint(inputs: Mapping[str, Mapping], config: Any) -> str:
    """What a stage's result depends on: its inputs' content and its resolved config."""
    return digest({"inputs": {k: v["sha256"] for k, v in inputs.items()}, "config": config})


def stage_config(stage: str, aamr: Mapping, ccfg: Mapping | None = None, **options):
    """The config a stage records (and its fingerprint covers): the sections of the
    resolved configs it depends on (``aamr`` and the controllers' ``ccfg``, as plain
    dicts) and the stage's own options."""
    spec = STAGES[stage]
    sections = {k: aamr[k] for k in spec.config if k in aamr}
    if "controllers" in spec.config:
        sections["controllers"] = dict(ccfg or {})
    return {"sections": sections, "options": dict(sorted(options.items()))}


def check_no_link(path: Path, root: Path) -> None:
    """A run directory's stage folder, file or anything inside a folder output is never
    a link: a link is neither followed nor hashed (one to /usr would hash all of it), it
    is refused, naming where it points."""
    path = Path(path)
    found = path if path.is_symlink() else None
    if found is None and path.is_dir():
        for top, dirs, names in os.walk(path, followlinks=False):
            for n in (*dirs, *names):
                if (Path(top) / n).is_symlink():
                    found = Path(top) / n
                    break
            if found is not None:
                break
    if found is not None:
        raise DataError(
            f"{found}: a link (to {os.readlink(found)}) in the run directory {root}; its "
            "files are the pipeline's own, never links: remove it and rerun the stage"
        )


def _file_hash(path: Path) -> str:
    return input_record(path)["sha256"] if path.is_dir() else sha256_file(path)


def _file_hashes(paths: list[Path]) -> list[str]:
    """:func:`_file_hash` of each path, the files hashed two at a time."""
    files = [p for p in paths if not p.is_dir()]
    known = dict(zip(files, sha256_files(files), strict=True))
    return [known[p] if p in known else _file_hash(p) for p in paths]


def _rerun(stage: str) -> str:
    return f"rerun `aamr {stage}`"


def _not_strict(constant: str):
    raise ValueError(f"{constant} is not a JSON number")


def load_strict_json(f: Path, stage: str) -> Any:
    """A JSON file the pipeline wrote (strict JSON: no NaN or Infinity), refused with its
    name when it is not one."""
    if f.exists() and not f.is_file():
        raise DataError(f"{f}: not a regular file (a folder, FIFO or device?); {_rerun(stage)}")
    if not f.is_file():
        raise DataError(f"{f}: missing — run `aamr {stage}` first")
    try:
        return json.loads(f.read_text(encoding="utf-8"), parse_constant=_not_strict)
    except (UnicodeDecodeError, ValueError) as err:
        raise DataError(f"{f}: not valid JSON ({err}); {_rerun(stage)}") from None


def check_shape(f: Path, data: Any, shape: Mapping[tuple[str, ...], Any], stage: str) -> None:
    """Every key path of ``shape`` is in ``data`` and holds its type (bool is no number)."""
    for path, types in shape.items():
        for where, value in _at(data, path):
            ok = isinstance(value, types) and not (
                isinstance(value, bool) and bool not in _as_tuple(types)
            )
            if not ok:
                want = " or ".join(
                    "null" if t is type(None) else t.__name__ for t in _as_tuple(types)
                )
                got = "missing" if value is _MISSING else f"{type(value).__name__} {value!r:.40}"
                raise DataError(
                    f"{f}: {'.'.join(where)} should be {want}, is {got}; {_rerun(stage)}"
                )


_MISSING = object()


def _as_tuple(types) -> tuple:
    return types if isinstance(types, tuple) else (types,)


def _at(data: Any, path: tuple[str, ...], where: tuple[str, ...] = ()):
    """(key path, value) of every entry ``path`` names; _MISSING where one is absent."""
    if not path:
        yield where, data
        return
    head, rest = path[0], path[1:]
    if head == "*":
        if isinstance(data, dict) and data:
            for k, v in data.items():
                yield from _at(v, rest, (*where, str(k)))
        elif isinstance(data, list) and data:
            for i, v in enumerate(data):
                yield from _at(v, rest, (*where, str(i)))
        else:
            yield (*where, *path), _MISSING
        return
    if isinstance(data, dict) and head in data:
        yield from _at(data[head], rest, (*where, head))
    else:
        yield (*where, *path), _MISSING


class RunDir:
    """A run directory. Paths of declared files only; every read of a stage's files
    checks that stage first (:meth:`verified`)."""

    def __init__(self, root: Path | str):
        self.root = Path(root)
        self._verified: dict[str, dict] = {}

    # --- paths -----------------------------------------------------------------------
    def folder(self, stage: str) -> Path:
        STAGES[stage]
        return self.root / stage

    def path(self, key: str) -> Path:
        """The path of a declared file, ``stage/name`` (``stage/manifest.json`` too)."""
        stage, name = key.split("/", 1)
        if name != MANIFEST and name not in STAGES[stage].outputs:
            raise KeyError(f"{key} is not a file of the run directory's contract")
        return self.root / stage / name

    # --- manifests and checks --------------------------------------------------------
    def manifest(self, stage: str) -> dict:
        """The stage's manifest, read and checked for the one shape."""
        run_directory(self.root)
        if (self.root / JOURNAL).exists() and str(self.root.resolve()) not in _HELD:
            # A transaction that died: put its run directory right before reading it
            # (while another command holds it, its transaction is alive).
            with contextlib.suppress(BusyError), self.lock():
                pass
        f = self.path(f"{stage}/{MANIFEST}")
        man = load_strict_json(f, stage)
        missing = [k for k in MANIFEST_KEYS if not isinstance(man, dict) or k not in man]
        if missing or man.get("stage") != stage:
            what = f"lacks {', '.join(missing)}" if missing else "names another stage"
            article = "an" if stage[0] in "aeiou" else "a"
            raise DataError(f"{f}: not {article} {stage} manifest ({what}); {_rerun(stage)}")
        records = man["inputs"], man["outputs"]
        if not all(isinstance(r, dict) for r in records) or not all(
            isinstance(v, dict) and isinstance(v.get("sha256"), str) for v in man["inputs"].values()
        ):
            raise DataError(f"{f}: its inputs or outputs are not tables of hashes; {_rerun(stage)}")
        check_shape(f, man, SHAPES[f"{stage}/{MANIFEST}"], stage)
        if seal(man)[SEAL] != man[SEAL]:
            raise DataError(
                f"{f}: edited after {stage} wrote it (its {SEAL} does not match its "
                f"content); {_rerun(stage)}"
            )
        return man

    def verified(self, stage: str) -> dict:
        """The manifest of ``stage`` after checking that every output hashes to what it
        recorded and that its inputs are the files the earlier stages hold now."""
        if stage in self._verified:
            return self._verified[stage]
        man = self.manifest(stage)
        files = [self.folder(stage) / name for name in STAGES[stage].outputs]
        for f in (self.folder(stage), *files):
            check_no_link(f, self.root)
        for f in files:
            if not f.exists():
                raise DataError(f"{f}: missing ({stage}/ is incomplete); {_rerun(stage)}")
            if not (f.is_file() or f.is_dir()):  # never open a FIFO or a device
                raise DataError(f"{f}: not a regular file (a FIFO or device?); {_rerun(stage)}")
        for name, f, h in zip(STAGES[stage].outputs, files, _file_hashes(files), strict=True):
            if h != man["outputs"].get(name):
                raise DataError(
                    f"{f}: does not match {self.path(f'{stage}/{MANIFEST}')} "
                    f"(edited or stale); {_rerun(stage)}"
                )
        for key in STAGES[stage].reads:
            up = key.split("/", 1)[0]
            now = self._current_hash(key)
            if man["inputs"].get(key, {}).get("sha256") != now:
                raise DataError(
                    f"{self.folder(stage)}: made from another {self.path(key)} "
                    f"(stale; {_rerun(stage)} after `aamr {up}`)"
                )
        self._verified[stage] = man
        return man

    def _current_hash(self, key: str) -> str:
        stage, name = key.split("/", 1)
        up = self.verified(stage)
        if name == MANIFEST:
            # What the manifest says, not when nor where (a stage rerun that makes the
            # same files from the same inputs leaves later stages current, in a copied
            # run directory too): a later stage is stale when any of the rest changed.
            what = {k: v for k, v in up.items() if k not in WHEN_KEYS}
            what["inputs"] = {k: v["sha256"] for k, v in up["inputs"].items()}
            return digest(what)
        return up["outputs"][name]

    def input_records(self, stage: str, external: Mapping[str, Mapping] | None = None):
        """The ``inputs`` a stage records: each run file it reads (checked), plus
        ``external`` records (dataset or truth files: path and sha256)."""
        out = {
            key: {"path": str(self.path(key)), "sha256": self._current_hash(key)}
            for key in STAGES[stage].reads
        }
        return out | dict(external or {})

    def is_current(self, stage: str, expected_fingerprint: str) -> bool:
        """Whether ``stage`` is complete, unedited, made from today's inputs and with
        the fingerprint expected."""
        try:
            return self.verified(stage)["fingerprint"] == expected_fingerprint
        except DataError:
            return False

    def forget(self, stage: str | None = None) -> None:
        """Drop cached checks (after a stage was rewritten)."""
        if stage is None:
            self._verified.clear()
        else:
            for s in ORDER[ORDER.index(stage) :]:
                self._verified.pop(s, None)

    # --- readers ---------------------------------------------------------------------
    def read_table(self, key: str, columns: list[str] | None = None) -> pd.DataFrame:
        """A Parquet file of the contract, checked against its stage's manifest and
        its schema."""
        stage = key.split("/", 1)[0]
        self.verified(stage)
        path = self.path(key)
        df = read_table(path, SCHEMAS[key], columns)
        for c in (c for c in FINITE.get(key, ()) if c in df.columns):
            v = df[c].to_numpy(dtype=float)
            bad = ~np.isfinite(v)
            if bad.any():
                raise DataError(
                    f"{path}: column {c} is {float(v[bad][0])!r} in row "
                    f"{int(np.flatnonzero(bad)[0])} "
                    f"(a finite value in every row is needed); {_rerun(stage)}"
                )
        return df

    def read_json(self, key: str) -> dict:
        """A JSON file of the contract, checked against its stage's manifest, strict
        JSON and of the shape the stages read (:data:`SHAPES`)."""
        stage = key.split("/", 1)[0]
        self.verified(stage)
        f = self.path(key)
        data = load_strict_json(f, stage)
        check_shape(f, data, SHAPES.get(key, {}), stage)
        return data

    def read_dem(self) -> list[dict[str, np.ndarray | float]]:
        self.verified("model")
        return load_dem(self.path("model/dem.npz"))

    def file(self, key: str) -> Path:
        """The path of a file to be read by another library (PLY, RRD), after checking
        its stage."""
        self.verified(key.split("/", 1)[0])
        return self.path(key)

    # --- truth of a synthetic dataset -----------------------------------------------
    def truth_dir(self) -> Path | None:
        """The ``truth/`` folder of the dataset that ingest read, if it has one."""
        src = self.verified("ingest")["inputs"].get("dataset/dataset.toml", {}).get("path")
        d = Path(src).parent / "truth" if src else None
        return d if d is not None and (d / "planes.parquet").is_file() else None

    def truth_records(self, names=TRUTH_FILES) -> dict[str, dict]:
        d = self.truth_dir()
        if d is None:
            return {}
        ds = d.parent.resolve()
        for n in names:
            f = d / n
            if f.exists() and not f.resolve().is_relative_to(ds):
                raise DataError(
                    f"{f}: a link to {f.resolve()}, outside the dataset folder {d.parent}; a "
                    "dataset's truth is its own"
                )
        return {f"truth/{n}": input_record(d / n) for n in names if (d / n).is_file()}

    # --- writing ---------------------------------------------------------------------
    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """Hold the run directory for this process (an advisory lock on the folder,
        re-entrant within the process): a second command on the same run directory
        fails at once with one message. A folder that does not exist yet needs none."""
        if not self.root.is_dir():
            yield
            return
        key = str(self.root.resolve())
        if key in _HELD:
            _HELD[key] += 1
            try:
                yield
            finally:
                _HELD[key] -= 1
            return
        fd = os.open(key, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise BusyError(
                f"{self.root}: another aamr command is working on this run directory; "
                "wait for it to finish"
            ) from None
        _HELD[key] = 1
        try:
            done = recover(self.root)
            if done:
                print(f"{self.root}: {done}", file=sys.stderr)
                self.forget()
            yield
        finally:
            del _HELD[key]
            os.close(fd)  # releases the lock

    @contextlib.contextmanager
    def transaction(self) -> Iterator[None]:
        """All or nothing for several stages (``aamr run``): the run directory is made
        if need be and locked throughout; a stage written meanwhile keeps the folder it
        replaces until the end. When the block fails, every stage folder it wrote is
        put back as it was (the run directory is byte-identical, no stage from other
        inputs beside the old ones) and a run directory it made is removed; when it
        succeeds, the replaced folders go."""
        made = [p for p in (self.root, *self.root.parents) if not p.exists()]
        for parent in (self.root, *self.root.parents):
            if parent.exists():
                if not parent.is_dir():
                    raise DataError(
                        f"{parent}: a file stands there, so the run directory {self.root} "
                        "cannot be made (it is not replaced)"
                    )
                break
        self.root.mkdir(parents=True, exist_ok=True)
        try:
            with self.lock():
                key = str(self.root.resolve())
                outer = key in _JOURNALS
                journal = _JOURNALS.setdefault(key, Journal(self.root))
                try:
                    yield
                    if not outer:
                        honour()  # a signal a library swallowed: nothing lands
                except BaseException:
                    if not outer:
                        journal.roll_back()
                    raise
                else:
                    if not outer:
                        journal.commit()
                finally:
                    if not outer:
                        del _JOURNALS[key]
                        self.forget()
        finally:
            for p in made:  # innermost first, while empty (a failure leaves none behind)
                with contextlib.suppress(OSError):
                    p.rmdir()

    @contextlib.contextmanager
    def writer(self, stage: str, to: Path | None = None, replaces=None) -> Iterator[StageWriter]:
        """Build ``stage``'s folder under a temporary name; it replaces the old one
        only when :meth:`StageWriter.finish` has written the manifest. The run
        directory is locked meanwhile (:meth:`lock`); under a :meth:`transaction` the
        old folder is kept until the transaction ends. ``to``: the stage's files go
        to that folder instead (an export elsewhere), built and renamed alike;
        ``replaces``: what decides whether an existing ``to`` may go (io.atomic_dir)."""
        here = to is None
        if here and replaces is None:
            replaces = functools.partial(check_own_folder, stage)
        journal = _JOURNALS.get(str(self.root.resolve())) if here and self.root.is_dir() else None
        dest = self.folder(stage) if to is None else Path(to)
        if dest.is_symlink():  # replaced, it would leave its link behind under a hidden name
            check_no_link(dest, self.root)
        with (
            atomic_dir(dest, force=True, journal=journal, replaces=replaces) as tmp,
            self.lock(),
        ):
            w = StageWriter(stage, tmp)
            yield w
            if not w.finished:
                raise RuntimeError(f"{stage}: the stage writer was not finished")
        if here:
            self.forget(stage)


def check_own_folder(stage: str, folder: Path) -> None:
    """A stage folder is replaced whole, so it may hold only what the stage writes (its
    outputs, the manifest; a folder output with what is in it): anything else there is
    refused, never deleted with it."""
    own = {*STAGES[stage].outputs, MANIFEST}
    for entry in sorted(folder.iterdir()):
        if entry.name not in own or entry.is_symlink():
            what = "a link" if entry.is_symlink() else f"not a file of the {stage} stage"
            raise DataError(
                f"{entry}: {what}, and {folder} is replaced whole when {stage} runs; "
                f"move it out of {folder} first"
            )


class StageWriter:
    """Writes one stage's outputs into its temporary folder, then its manifest."""

    def __init__(self, stage: str, folder: Path):
        self.stage = stage
        self.folder = folder
        self.finished = False
        self._t0 = time.perf_counter()

    def path(self, name: str) -> Path:
        if name not in STAGES[self.stage].outputs:
            raise KeyError(f"{self.stage}/{name} is not a file of the contract")
        return self.folder / name

    def table(self, name: str, df: pd.DataFrame | pa.Table) -> None:
        """Write a Parquet output in its declared schema (columns and types)."""
        from .io import write_parquet

        write_parquet(self.path(name), conform(df, SCHEMAS[f"{self.stage}/{name}"]))

    def json(self, name: str, data: Any) -> None:
        write_json(self.path(name), data)

    def finish(
        self,
        inputs: Mapping[str, Mapping],
        config: Any,
        counts: Mapping,
        timings: Mapping,
        warnings: list[str] | None = None,
        **details: Any,
    ) -> dict:
        """Hash the outputs, write the manifest last; returns it."""
        outputs = STAGES[self.stage].outputs
        missing = [n for n in outputs if not (self.folder / n).exists()]
        if missing:
            raise RuntimeError(f"{self.stage}: outputs not written: {', '.join(missing)}")
        man = {
            "stage": self.stage,
            "fingerprint": fingerprint(inputs, config),
            "inputs": dict(inputs),
            "config": config,
            "outputs": dict(
                zip(outputs, _file_hashes([self.folder / n for n in outputs]), strict=True)
            ),
            "counts": dict(counts),
            "timings": {"total_s": time.perf_counter() - self._t0, **timings},
            "warnings": list(warnings or []),
            "packages": package_versions(),
            **details,
        }
        man = seal(json.loads(json_text(man)))  # sealed as it reads back
        write_json(self.folder / MANIFEST, man)
        self.finished = True
        return man


def conform(df: pd.DataFrame | pa.Table, schema: pa.Schema) -> pa.Table:
    """``df`` as a table of exactly ``schema``'s columns, in its order and types."""
    table = df if isinstance(df, pa.Table) else pa.Table.from_pandas(df, preserve_index=False)
    have = set(table.column_names)
    missing = [f.name for f in schema if f.name not in have]
    extra = sorted(have - set(schema.names))
    if missing or extra:
        raise ValueError(f"columns do not match the contract: missing {missing}, extra {extra}")
    return table.select(schema.names).cast(schema)


def read_table(path: Path, schema: pa.Schema, columns: list[str] | None = None) -> pd.DataFrame:
    """Read a Parquet file and check it carries ``schema``'s columns and types."""
    try:
        have = pq.read_schema(path)
    except (OSError, pa.ArrowException) as err:
        raise DataError(f"{path}: not a readable Parquet file ({err})") from None
    wrong = [
        f"{f.name} ({'missing' if f.name not in have.names else have.field(f.name).type})"
        for f in schema
        if f.name not in have.names or not have.field(f.name).type.equals(f.type)
    ]
    if wrong:
        raise DataError(f"{path}: columns do not match the contract: {', '.join(wrong)}")
    try:
        return pq.read_table(path, columns=columns).to_pandas()
    except (OSError, pa.ArrowException) as err:
        raise DataError(f"{path}: not a readable Parquet file ({err})") from None


# A truth/planes.parquet: where every row must be finite, and where every valid one.
TRUTH_FINITE = ("l", "t", "x", "y", "yaw")
TRUTH_FINITE_VALID = ("h", "roll", "pitch", "nx", "ny", "nz")


def read_truth_planes(path: Path) -> pd.DataFrame:
    """A synthetic dataset's truth/planes.parquet, checked like any input: its schema,
    l, t, x, y, yaw finite in every row, h, roll, pitch and the normal in every valid
    row, l increasing; the first bad row is named."""
    df = read_table(path, TRUTH_PLANES)
    valid = df["valid"].to_numpy(bool)
    for cols, where, what in (
        (TRUTH_FINITE, np.ones(len(df), bool), "every row"),
        (TRUTH_FINITE_VALID, valid, "every valid row"),
    ):
        for c in cols:
            v = df[c].to_numpy(dtype=float)
            bad = where & ~np.isfinite(v)
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                raise DataError(
                    f"{path}: column {c} is {float(v[k])!r} in row {k} (a finite value in "
                    f"{what} is needed): the dataset's truth is damaged"
                )
    l = df["l"].to_numpy(dtype=float)
    if l.size > 1 and not (np.diff(l) > 0).all():
        k = int(np.flatnonzero(np.diff(l) <= 0)[0]) + 1
        raise DataError(
            f"{path}: column l is {float(l[k])!r} in row {k}, not above the row before "
            f"({float(l[k - 1])!r}): the dataset's truth is damaged"
        )
    return df


def save_dem(path: Path, tiles: list[dict[str, np.ndarray]], cell_m: float, l_ranges) -> None:
    """dem.npz: ``tiles`` (count), ``cell`` (m), ``tile_l_range`` (tiles, 2; NaN for a
    single grid over the whole run) and per tile k the layers DEM_LAYERS as
    ``NAME_kkk``: heights (float64, NaN where no ground), counts (int32 returns per
    cell), spread (float32 highest minus lowest return), valid (bool), label (uint8,
    model.ground.LABEL_NAMES), origin (x0, y0 of cell (0, 0)'s centre, m)."""
    with dem_writer(path, cell_m, l_ranges) as add:
        for k, t in enumerate(tiles):
            add(k, t)


@contextlib.contextmanager
def dem_writer(path: Path, cell_m: float, l_ranges) -> Iterator:
    """:func:`save_dem` tile by tile, the same bytes: yields ``add(k, layers)`` for the
    tiles k = 0, 1, ... in order (one l range each in ``l_ranges``)."""
    n = len(l_ranges)
    with npz_writer(path) as put:
        put("tiles", np.array(n))
        put("cell", np.array(float(cell_m)))
        put("tile_l_range", np.array(l_ranges, dtype=float).reshape(n, 2))

        def add(k: int, layers: dict[str, np.ndarray]) -> None:
            for name in DEM_LAYERS:
                put(f"{name}_{k:03d}", np.asarray(layers[name]))

        yield add


def load_dem(path: Path) -> list[dict[str, np.ndarray | float]]:
    """The tiles of a dem.npz (:func:`save_dem`), each a dict of DEM_LAYERS plus
    ``cell``."""
    try:
        with np.load(path, allow_pickle=False) as z:
            n, cell = int(z["tiles"]), float(z["cell"])
            return [
                {name: z[f"{name}_{k:03d}"] for name in DEM_LAYERS} | {"cell": cell}
                for k in range(n)
            ]
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise DataError(f"{path}: not a ground grid of this pipeline ({err})") from None
