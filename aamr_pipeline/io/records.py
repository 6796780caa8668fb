"""What the manifests record: strict JSON (written atomically), content hashes of
files, the records of inputs and the versions of the packages."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from ..cores import cores
from .atomic import write_text


def json_text(data: Any) -> str:
    """Strict JSON (a NaN or infinite number is written as null, never as the invalid
    ``NaN`` / ``Infinity``), sorted keys, indented."""
    return json.dumps(
        _finite(data), indent=2, sort_keys=True, default=_json_default, allow_nan=False
    )


def write_json(path: Path | str, data: Any) -> None:
    """:func:`json_text`, written atomically."""
    write_text(path, json_text(data) + "\n")


def _finite(o: Any) -> Any:
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_finite(v) for v in o]
    if isinstance(o, np.ndarray):
        return _finite(o.tolist())
    if isinstance(o, float | np.floating):
        return float(o) if np.isfinite(o) else None
    return o


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def sha256_file(path: Path | str, chunk: int = 1 << 22) -> str:
    """SHA-256 of a file, read in ``chunk``-byte blocks into one buffer."""
    h = hashlib.sha256()
    buf = bytearray(chunk)
    view = memoryview(buf)
    with Path(path).open("rb", buffering=0) as fh:
        while n := fh.readinto(buf):
            h.update(view[:n])
    return h.hexdigest()


def sha256_files(paths) -> list[str]:
    """:func:`sha256_file` of each path, two at a time: hashlib releases the GIL, so two
    large files take the time of the larger one on two cores."""
    paths = list(paths)
    if len(paths) < 2:
        return [sha256_file(p) for p in paths]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=min(2, cores())) as pool:
        return list(pool.map(sha256_file, paths))


def package_versions(
    names: tuple[str, ...] = (
        "aamr-pipeline",
        "numpy",
        "scipy",
        "pandas",
        "pyarrow",
        "pyproj",
        "open3d-cpu",
        "open3d",
        "rosbags",
        "rerun-sdk",
    ),
) -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for n in names:
        try:
            out[n] = version(n)
        except PackageNotFoundError:
            continue
    return out


def input_record(path: Path | str) -> dict[str, Any]:
    """Path, size and content hash of an input file (or every file of a folder)."""
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.rglob("*") if p.is_file())
        h = hashlib.sha256()
        size = 0
        for p, digest in zip(files, sha256_files(files), strict=True):
            h.update(str(p.relative_to(path)).encode())
            h.update(digest.encode())
            size += p.stat().st_size
        return {"path": str(path), "bytes": size, "sha256": h.hexdigest(), "files": len(files)}
    return {"path": str(path), "bytes": path.stat().st_size, "sha256": sha256_file(path)}
