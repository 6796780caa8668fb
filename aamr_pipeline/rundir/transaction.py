"""A run directory held by one command: the advisory lock, and the journalled transaction
of ``aamr run`` (all or nothing for several stages), completed by the next command when
the process that ran it died."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import shutil
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

from ..errors import BusyError, DataError
from ..interrupts import honour
from ..io import sweep_stale, sync_dir, tmp_name, write_durable
from .contract import STAGES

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


class Holds:
    """The run directories this process holds: those it has locked (the lock is
    re-entrant within the process: how deeply) and those under a transaction, with
    its journal. ``forget``: what drops a RunDir's cached checks, after a recovery or a
    transaction changed the stage folders."""

    def __init__(self) -> None:
        self.depth: dict[str, int] = {}  # run directories this process holds, and how deeply
        # Run directories under a transaction in this process, with its journal.
        self.journals: dict[str, Journal] = {}

    def holds(self, root: Path) -> bool:
        return str(root.resolve()) in self.depth

    def journal(self, root: Path) -> Journal | None:
        """The journal of the transaction ``root`` is under, if it is under one."""
        return self.journals.get(str(root.resolve()))

    @contextlib.contextmanager
    def lock(self, root: Path, forget: Callable[[], None]) -> Iterator[None]:
        """Hold the run directory for this process (RunDir.lock)."""
        if not root.is_dir():
            yield
            return
        key = str(root.resolve())
        if key in self.depth:
            self.depth[key] += 1
            try:
                yield
            finally:
                self.depth[key] -= 1
            return
        fd = os.open(key, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise BusyError(
                f"{root}: another aamr command is working on this run directory; "
                "wait for it to finish"
            ) from None
        self.depth[key] = 1
        try:
            done = recover(root)
            if done:
                print(f"{root}: {done}", file=sys.stderr)
                forget()
            yield
        finally:
            del self.depth[key]
            os.close(fd)  # releases the lock

    @contextlib.contextmanager
    def transaction(self, root: Path, forget: Callable[[], None]) -> Iterator[None]:
        """All or nothing for several stages (RunDir.transaction)."""
        made = [p for p in (root, *root.parents) if not p.exists()]
        for parent in (root, *root.parents):
            if parent.exists():
                if not parent.is_dir():
                    raise DataError(
                        f"{parent}: a file stands there, so the run directory {root} "
                        "cannot be made (it is not replaced)"
                    )
                break
        root.mkdir(parents=True, exist_ok=True)
        try:
            with self.lock(root, forget):
                key = str(root.resolve())
                outer = key in self.journals
                journal = self.journals.setdefault(key, Journal(root))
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
                        del self.journals[key]
                        forget()
        finally:
            for p in made:  # innermost first, while empty (a failure leaves none behind)
                with contextlib.suppress(OSError):
                    p.rmdir()


# What this process holds.
HOLDS = Holds()
