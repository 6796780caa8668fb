"""The run directory: the paths of the contract's files, every read checked against its
stage's manifest and the earlier stages' files, and the writers of its stage folders."""

from __future__ import annotations

import contextlib
import functools
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pandas is imported by whoever reads a table: not by every command
    import pandas as pd

from ..errors import BusyError, DataError
from ..io import atomic_dir, input_record, write_json
from ..preflight import run_directory
from .contract import (
    FINITE,
    MANIFEST,
    MANIFEST_KEYS,
    ORDER,
    SCHEMAS,
    SEAL,
    SHAPES,
    STAGES,
    TRUTH_FILES,
    WHEN_KEYS,
)
from .dem import load_dem
from .manifest import _file_hashes, _rerun, check_shape, digest, load_strict_json, seal
from .tables import read_table
from .transaction import HOLDS, JOURNAL
from .writer import StageWriter, check_own_folder


def own_files(stage: str, folder: Path, recorded: Mapping) -> list[str]:
    """The outputs of ``stage`` that its folder should hold: every one but an optional
    output neither recorded in its manifest nor there (one there unrecorded is checked,
    and refused)."""
    spec = STAGES[stage]
    return [
        n
        for n in spec.outputs
        if n not in spec.optional or n in recorded or os.path.lexists(folder / n)
    ]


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
        if (self.root / JOURNAL).exists() and not HOLDS.holds(self.root):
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
        names = own_files(stage, self.folder(stage), man["outputs"])
        files = [self.folder(stage) / name for name in names]
        for f in (self.folder(stage), *files):
            check_no_link(f, self.root)
        for f in files:
            if not f.exists():
                raise DataError(f"{f}: missing ({stage}/ is incomplete); {_rerun(stage)}")
            if not (f.is_file() or f.is_dir()):  # never open a FIFO or a device
                raise DataError(f"{f}: not a regular file (a FIFO or device?); {_rerun(stage)}")
        for name, f, h in zip(names, files, _file_hashes(files), strict=True):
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
            for s in ORDER[ORDER.index(stage) :] if stage in ORDER else (stage,):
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
    def lock(self) -> contextlib.AbstractContextManager[None]:
        """Hold the run directory for this process (an advisory lock on the folder,
        re-entrant within the process): a second command on the same run directory
        fails at once with one message. A folder that does not exist yet needs none."""
        return HOLDS.lock(self.root, self.forget)

    def transaction(self) -> contextlib.AbstractContextManager[None]:
        """All or nothing for several stages (``aamr run``): the run directory is made
        if need be and locked throughout; a stage written meanwhile keeps the folder it
        replaces until the end. When the block fails, every stage folder it wrote is
        put back as it was (the run directory is byte-identical, no stage from other
        inputs beside the old ones) and a run directory it made is removed; when it
        succeeds, the replaced folders go."""
        return HOLDS.transaction(self.root, self.forget)

    def rehash(self, stage: str, name: str, man: Mapping) -> None:
        """An output completed after its folder was committed (a recording served live
        gets its end when the viewer disconnects): its hash recorded again in ``man``,
        the manifest :meth:`StageWriter.finish` wrote, resealed and written in place of
        it, if the folder still holds that manifest and no other command holds the run
        directory (else it is left: the output is then refused as edited)."""
        f = self.path(f"{stage}/{MANIFEST}")
        with contextlib.suppress(BusyError), self.lock():
            try:
                if load_strict_json(f, stage) != man:
                    return  # replaced meanwhile: another run's folder
            except DataError:
                return
            (h,) = _file_hashes([self.path(f"{stage}/{name}")])
            write_json(f, seal({**man, "outputs": {**man["outputs"], name: h}}))
            self.forget(stage)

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
        journal = HOLDS.journal(self.root) if here and self.root.is_dir() else None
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
