"""The log formats ingest reads: one table, the one owner of their names.

Each format names the file suffixes it is guessed from and whether it holds INS
records, laser scans or both. dataset.toml's ``format`` fields, the CLI's choices of
INS and laser format and the reader dispatch (ingest.sources) all read this table.
Light to import.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Format:
    name: str
    suffixes: tuple[str, ...]
    ins: bool  # holds INS records
    laser: bool  # holds laser scans


FORMATS: dict[str, Format] = {
    f.name: f
    for f in (
        Format("native", (".csv", ".parquet", ".pq"), ins=True, laser=True),
        Format("sbet", (".out", ".sbet"), ins=True, laser=False),
        Format("pospac", (".txt", ".asc"), ins=True, laser=False),
        Format("rosbag", (".bag", ".mcap", ".db3"), ins=True, laser=True),
    )
}
INS_FORMATS = tuple(n for n, f in FORMATS.items() if f.ins)
LASER_FORMATS = tuple(n for n, f in FORMATS.items() if f.laser)
