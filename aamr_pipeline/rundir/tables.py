"""The contract's Parquet tables: written in their declared schemas, read only when they
carry them, and a synthetic dataset's truth/planes.parquet checked like any input."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

if TYPE_CHECKING:  # pandas is imported by whoever reads a table: not by every command
    import pandas as pd

from ..errors import DataError
from .contract import TRUTH_PLANES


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
