"""Checks of a command's paths that need nothing beyond the standard library.

The CLI makes them before a stage's modules load (NumPy, pyarrow, pyproj, Open3D: most
of a second), so that a wrong path is reported at once; the library makes the same
checks through these functions (ingest.dataset.Dataset, rundir.RunDir), so the
messages are one.
"""

from __future__ import annotations

from pathlib import Path

from .errors import DataError


def dataset_folder(root: Path | str) -> Path:
    """The dataset.toml of a dataset folder; a DataError naming what is wrong."""
    root = Path(root)
    if not root.exists():
        raise DataError(f"{root}: dataset folder does not exist")
    if not root.is_dir():
        raise DataError(f"{root}: not a folder (a dataset is a folder with dataset.toml)")
    toml = root / "dataset.toml"
    if not toml.exists():
        raise DataError(f"{toml}: missing (a dataset folder needs a dataset.toml)")
    if not toml.is_file():
        raise DataError(f"{toml}: not a regular file (a folder, FIFO or device?)")
    return toml


def run_directory(root: Path | str) -> Path:
    """A run directory that exists; a DataError if it does not or is a file."""
    root = Path(root)
    if not root.is_dir():
        what = "a file, not a folder" if root.exists() else "does not exist"
        raise DataError(f"{root}: not a run directory ({what})")
    return root
