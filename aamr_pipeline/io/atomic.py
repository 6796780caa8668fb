"""Atomic outputs: every output is written under a temporary name beside its final one
(a hidden sibling naming its writer) and renamed when complete, so an interrupted run
leaves either the old file or the new one, never a torn one; what a killed process left
half-written is swept away by the next writer of the same output. Folders are swapped
whole (atomic_dir); a durable write is on disk when it returns."""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import uuid
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Protocol

from ..errors import AamrError
from ..interrupts import honour

_HOST = socket.gethostname().replace("-", "_") or "host"


def tmp_name(path: Path) -> Path:
    """A hidden sibling of ``path`` that keeps its suffix (some writers key on it) and
    names its writer (host and process), so a later writer can tell a leftover of a
    killed process from work in progress."""
    tag = f"{_HOST}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    return path.with_name(f".{path.stem}.tmp-{tag}{path.suffix}")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep_stale(path: Path) -> int:
    """Remove the temporary siblings of ``path`` left by killed processes of this host
    (their process is gone); those of live processes and of other hosts stay. Returns
    how many were removed."""
    prefix = f".{path.stem}.tmp-"
    removed = 0
    if not path.parent.is_dir():
        return 0
    for tmp in path.parent.glob(f"{prefix}*"):
        tag = tmp.name[len(prefix) :]
        if path.suffix and tag.endswith(path.suffix):
            tag = tag[: -len(path.suffix)]
        parts = tag.rsplit("-", 2)
        if len(parts) != 3 or parts[0] != _HOST or not parts[1].isdigit():
            continue
        pid = int(parts[1])
        if pid == os.getpid() or _alive(pid):
            continue
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            tmp.unlink(missing_ok=True)
        removed += 1
    return removed


@contextlib.contextmanager
def atomic_path(path: Path | str) -> Iterator[Path]:
    """Yield a temporary sibling of ``path``; rename it to ``path`` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale(path)
    tmp = tmp_name(path)
    try:
        yield tmp
        honour()
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def foreign_entry(folder: Path | str, files: Iterable[str]) -> str | None:
    """The first entry of ``folder`` (its path relative to ``folder``, in sorted order)
    that is neither one of ``files`` (relative paths) nor a folder on the way to one;
    None when every entry is. Symbolic links are entries, never followed."""
    folder = Path(folder)
    files = {Path(f).as_posix() for f in files}
    ways = {p.as_posix() for f in files for p in Path(f).parents if p != Path(".")}
    for top, dirs, names in os.walk(folder):
        dirs.sort()
        rel = Path(top).relative_to(folder)
        linked = [d for d in dirs if (Path(top) / d).is_symlink()]
        for name in sorted([*names, *linked]):
            entry = (rel / name).as_posix()
            if entry not in files:
                return entry
        for d in [d for d in dirs if d not in linked]:
            entry = (rel / d).as_posix()
            if entry not in ways:
                return entry
        dirs[:] = [d for d in dirs if d not in linked]
    return None


class SwapJournal(Protocol):
    """What :func:`atomic_dir` records its swaps in (rundir.Journal)."""

    def record(self, path: Path, old: Path | None, new: Path) -> None: ...


@contextlib.contextmanager
def atomic_dir(
    path: Path | str,
    force: bool = False,
    journal: SwapJournal | None = None,
    replaces: Callable[[Path], None] | None = None,
) -> Iterator[Path]:
    """Build a directory under a temporary name and move it to ``path`` when complete.

    An existing ``path`` is an error unless ``force``; then it is replaced only after
    the new directory is complete. ``replaces(path)``, when given, decides whether an
    existing ``path`` may go: it raises to refuse, before the work and again just
    before the swap (so a file put there meanwhile is not deleted either). With a
    ``journal`` the replaced directory is kept under a temporary name, and
    ``journal.record(path, kept or None, tmp)`` is called before the renames, so that
    the journal's owner can put it back, after a crash too (rundir.Journal).
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise AamrError(f"{path}: a file stands where this folder goes (it is not replaced)")
    if path.exists() and not force:
        raise AamrError(f"{path}: already exists (not replaced unless asked to)")
    if path.exists() and replaces is not None:
        replaces(path)
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise AamrError(f"{parent}: not a folder, so {path} cannot be made in it")
            break
    made = [p for p in (path.parent, *path.parent.parents) if not p.exists()]
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale(path)
    tmp = tmp_name(path)
    tmp.mkdir()
    try:
        yield tmp
        honour()
        if path.exists() and replaces is not None:
            replaces(path)
        old = tmp_name(path) if path.exists() else None
        if journal is not None:
            journal.record(path, old, tmp)
        if old is not None:
            os.replace(path, old)
            os.replace(tmp, path)
            if journal is None:
                shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        # A failure leaves no new empty folder behind (those this call made, innermost
        # first, while they are empty).
        for p in made:
            with contextlib.suppress(OSError):
                p.rmdir()


def sync_dir(folder: Path | str) -> None:
    """Make the renames and removals in ``folder`` durable (a power cut after this
    returns keeps them)."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_durable(path: Path | str, text: str) -> None:
    """Write ``text`` to ``path`` atomically and durably: the file's bytes and its
    rename are on disk when this returns."""
    path = Path(path)
    tmp = tmp_name(path)
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    sync_dir(path.parent)


def write_text(path: Path | str, text: str) -> None:
    with atomic_path(Path(path)) as tmp:
        tmp.write_text(text, encoding="utf-8")
