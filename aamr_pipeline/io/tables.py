"""The stages' tables and grids: ``.npz`` archives with fixed member timestamps
(byte-reproducible), Parquet written at once or chunk by chunk; all atomic."""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..interrupts import honour
from .atomic import atomic_path, tmp_name

_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def _deflates(data: bytes | memoryview, pieces: int = 8, piece: int = 1 << 14) -> bool:
    """Whether deflating ``data`` pays: ``pieces`` samples spread over it shrink by a
    fifth."""
    n = len(data)
    step = max(n // pieces, 1)
    sample = b"".join(bytes(data[i : i + piece]) for i in range(0, n, step))
    return len(zlib.compress(sample, 1)) < 0.8 * len(sample)


def save_npz(path: Path | str, **arrays: Any) -> None:
    """An ``.npz`` archive (``np.load`` reads it) with fixed member timestamps
    (byte-reproducible), atomic. Members are deflated at the fastest level, or stored
    as they are when samples of them do not shrink by a fifth (float64 heights: zlib
    took 3 s of CPU to make 51 MB into 45 on a 1 km run).

    A value may be the path of an ``.npy`` file, which is streamed into the archive
    (bounded memory for large grids), deflated at zlib's default level.
    """
    with npz_writer(path) as add:
        for name, value in arrays.items():
            add(name, value)


@contextlib.contextmanager
def npz_writer(path: Path | str) -> Iterator:
    """:func:`save_npz` member by member: yields ``add(name, value)``, which appends one
    (calls from one thread at a time); the archive is complete, and in place, when the
    block ends without an error."""
    path = Path(path)
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:

        def add(name: str, value: Any) -> None:
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            if isinstance(value, Path):
                with value.open("rb") as src, zf.open(info, "w", force_zip64=True) as dst:
                    shutil.copyfileobj(src, dst, 1 << 22)
                return
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asanyarray(value), allow_pickle=False)
            data = buf.getbuffer()
            if not _deflates(data):
                info.compress_type = zipfile.ZIP_STORED
            zf.writestr(info, data, compresslevel=1)

        yield add


def parquet_options(schema: pa.Schema) -> dict[str, Any]:
    """How the stages write Parquet: zstd; float columns byte-stream-split (their bytes
    regrouped by significance, which zstd compresses well) and without dictionaries, which
    distinct measurements never fill; dictionaries for the other columns. Measured on a
    1 km cloud (11 M points): 4.4x less CPU to write than zstd with dictionaries
    everywhere, a file 38 % smaller (less to hash and to read back)."""
    floats = [f.name for f in schema if pa.types.is_floating(f.type)]
    return {
        "compression": "zstd",
        "use_dictionary": [f.name for f in schema if f.name not in floats],
        "use_byte_stream_split": floats,
    }


def write_parquet(path: Path | str, table: pa.Table | Any) -> None:
    """Write a table (pyarrow or pandas) atomically (:func:`parquet_options`)."""
    if not isinstance(table, pa.Table):
        table = pa.Table.from_pandas(table, preserve_index=False)
    with atomic_path(Path(path)) as tmp:
        pq.write_table(table, tmp, **parquet_options(table.schema))


class ChunkedParquetWriter:
    """Append tables chunk by chunk (bounded memory); atomic rename on close."""

    def __init__(self, path: Path | str, schema: pa.Schema):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = tmp_name(self.path)
        self._writer = pq.ParquetWriter(self._tmp, schema, **parquet_options(schema))
        self.rows = 0

    def write(self, table: pa.Table) -> None:
        self._writer.write_table(table)
        self.rows += table.num_rows

    def close(self) -> None:
        self._writer.close()
        honour()
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        with contextlib.suppress(Exception):
            self._writer.close()
        if self._tmp.exists():
            self._tmp.unlink()

    def __enter__(self) -> ChunkedParquetWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
