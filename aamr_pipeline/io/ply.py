"""PLY files: a point cloud written chunk by chunk and triangle meshes, binary
little-endian, atomic."""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from .atomic import atomic_path, tmp_name


def _append(src, dst) -> None:
    """Copy the rest of file ``src`` to the end of file ``dst`` (both unbuffered or
    flushed), in the kernel where it can (no copy through this process's memory)."""
    copy_range = getattr(os, "copy_file_range", None)
    if copy_range is not None:
        try:
            while copy_range(src.fileno(), dst.fileno(), 1 << 30):
                pass
            return
        except OSError:
            pass  # another file system: copy through memory
    shutil.copyfileobj(src, dst, 1 << 22)


class PlyPointWriter:
    """A binary little-endian PLY point cloud written chunk by chunk (bounded memory).

    The vertex count is only known at the end, so the body goes to a scratch file and
    the header plus body are assembled under a temporary name, then renamed.
    """

    def __init__(self, path: Path | str, fields: list[tuple[str, str]]):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fields = fields
        self._dtype = np.dtype([(name, "<" + code) for name, code in fields])
        self._body = tmp_name(self.path.with_suffix(".body"))
        self._fh = self._body.open("wb")
        self.count = 0

    def write(self, **columns: np.ndarray) -> None:
        n = len(next(iter(columns.values())))
        rec = np.empty(n, dtype=self._dtype)
        for name, _ in self.fields:
            rec[name] = columns[name]
        rec.tofile(self._fh)
        self.count += n

    def close(self) -> None:
        self._fh.close()
        ply_type = {"f8": "double", "f4": "float", "i4": "int", "u1": "uchar", "i2": "short"}
        header = ["ply", "format binary_little_endian 1.0", f"element vertex {self.count}"]
        header += [f"property {ply_type[code]} {name}" for name, code in self.fields]
        header.append("end_header")
        with atomic_path(self.path) as tmp:
            with tmp.open("wb") as out, self._body.open("rb") as body:
                out.write(("\n".join(header) + "\n").encode("ascii"))
                out.flush()
                _append(body, out)
        self._body.unlink(missing_ok=True)

    def abort(self) -> None:
        with contextlib.suppress(Exception):
            self._fh.close()
        self._body.unlink(missing_ok=True)


def write_ply_mesh(path: Path | str, verts: np.ndarray, tris: np.ndarray) -> None:
    """Binary little-endian PLY triangle mesh, double vertices (world coordinates)."""
    write_ply_meshes(path, [(verts, tris)])


def write_ply_meshes(path: Path | str, meshes, comments: Iterable[str] = ()) -> None:
    """The meshes ``meshes`` ((verts, tris) each) as one binary PLY mesh
    (:func:`write_ply_mesh`; each mesh's triangles index its own vertices), written
    mesh by mesh rather than merged in memory first; ``comments`` go in the header."""
    path = Path(path)
    n_verts = sum(len(v) for v, _ in meshes)
    n_tris = sum(len(t) for _, t in meshes)
    header = (
        "\n".join(
            [
                "ply",
                "format binary_little_endian 1.0",
                *(f"comment {c}" for c in comments),
                f"element vertex {n_verts}",
                "property double x",
                "property double y",
                "property double z",
                f"element face {n_tris}",
                "property list uchar int vertex_indices",
                "end_header",
            ]
        )
        + "\n"
    )
    with atomic_path(path) as tmp, tmp.open("wb") as fh:
        fh.write(header.encode("ascii"))
        for verts, _ in meshes:
            np.asarray(verts, dtype="<f8").tofile(fh)
        offset = 0
        for verts, tris in meshes:
            faces = np.empty(len(tris), dtype=[("n", "u1"), ("i", "<i4", (3,))])
            faces["n"] = 3
            faces["i"] = np.asarray(tris) + offset
            faces.tofile(fh)
            offset += len(verts)
