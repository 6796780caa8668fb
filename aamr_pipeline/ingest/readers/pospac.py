"""Applanix POSPac MMS trajectory files: the ASCII export.

POSPac ASCII export (``File > Export > Custom Output``): free-text title and option lines
(``Key: value``), then ONE header line of column names separated by commas (names may
contain spaces, e.g. ``ELLIPSOID HEIGHT``), then an optional units line in the same layout
(``(sec), (m), (deg), ...``), then rows of whitespace-separated numbers. A header written
without commas is split on whitespace, so its names must be single words (``H-ELL``,
``ELLIPSOID_HEIGHT``). Columns are found by name (case-insensitive; spaces, ``_`` and
``-`` are equivalent), never by position; a name that occurs twice (POSPac writes the
grid and the geodetic ``ELLIPSOID HEIGHT``) is taken at its first occurrence. Units come
from the units line (deg or rad for angles, sec for time, m for height); without one,
angles are in degrees. A file whose options say the heading is a grid heading, or whose
time is not GPS time, is refused: neither can be turned into the dataset's time base
and true heading without more information.

The export's velocities are EAST/NORTH/UP VELOCITY by name and its HEADING is the true
heading (option ``Heading: True``; ``Grid`` is refused, see above): POSPac applies the
wander angle before it writes, and none of its standard columns carries one. If a header
has a WANDER ANGLE column (as a text dump of an SBET, e.g. PDAL's, does) the heading is
taken from a PLATFORM HEADING or AZIMUTH column as platform heading - wander angle. A
column named HEADING or TRUE HEADING is the true heading whether or not a wander angle is
present; AZIMUTH without a wander angle is too, and PLATFORM HEADING without one is
refused.

:func:`read_pospac` returns InsRecords of kind "geodetic_ned": t in GPS seconds of week,
lat/lon in degrees, h in metres (ellipsoidal), roll/pitch/heading in radians (NED frame,
FRD body, heading clockwise from true north in [0, 2 pi)).
"""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np
import pandas as pd

from ...errors import DataError
from ..types import InsRecords
from .sbet import _wrap_2pi


def normalize_name(name: str) -> str:
    """Column name as compared: upper case, runs of space, ``_`` and ``-`` as one space."""
    return re.sub(r"[\s_\-]+", " ", name.strip().upper()).strip()


# The columns the registration needs, each with the names exports give it (normalised).
POSPAC_COLUMNS: dict[str, tuple[str, ...]] = {
    "TIME": ("TIME", "GPS TIME", "GPSTIME", "TIME SOW", "GPS SOW", "SOW"),
    "LATITUDE": ("LATITUDE", "LAT"),
    "LONGITUDE": ("LONGITUDE", "LON", "LONG"),
    "ELLIPSOID HEIGHT": (
        "ELLIPSOID HEIGHT",
        "ELLIPSOIDAL HEIGHT",
        "H ELL",
        "HELL",
        "ELL HEIGHT",
        "HEIGHT",
        "ALTITUDE",
        "ALT",
    ),
    "ROLL": ("ROLL",),
    "PITCH": ("PITCH",),
    "HEADING": ("HEADING", "TRUE HEADING", "AZIMUTH"),
}
# A heading measured from the wander frame's x axis, and the wander angle (SBET dumps).
PLATFORM_HEADING_NAMES = ("PLATFORM HEADING", "PLATFORMHEADING", "AZIMUTH")
WANDER_NAMES = ("WANDER ANGLE", "WANDERANGLE", "WANDER")
# Other names POSPac writes; they help tell the header from the title lines.
_OTHER_NAMES = {
    "DISTANCE",
    "EASTING",
    "NORTHING",
    "EAST VELOCITY",
    "NORTH VELOCITY",
    "UP VELOCITY",
    "EAST SD",
    "NORTH SD",
    "HEIGHT SD",
    "ROLL SD",
    "PITCH SD",
    "HEADING SD",
    "X ANGULAR RATE",
    "Y ANGULAR RATE",
    "Z ANGULAR RATE",
    "X ACCELERATION",
    "Y ACCELERATION",
    "Z ACCELERATION",
    *PLATFORM_HEADING_NAMES,
    *WANDER_NAMES,
}
_KNOWN_NAMES = {a for aliases in POSPAC_COLUMNS.values() for a in aliases} | _OTHER_NAMES
_TIME_NAMES = set(POSPAC_COLUMNS["TIME"])

_ANGLE_UNITS = {
    "DEG": "deg",
    "DEGREE": "deg",
    "DEGREES": "deg",
    "°": "deg",
    "RAD": "rad",
    "RADIAN": "rad",
    "RADIANS": "rad",
}
_TIME_UNITS = {"SEC", "S", "SECS", "SECOND", "SECONDS"}
_LENGTH_UNITS = {"M", "METER", "METERS", "METRE", "METRES"}
_EXPECTED = {"angle": "deg or rad", "time": "sec", "length": "m"}


def _split(line: str) -> list[str]:
    if "," in line:
        return [tok.strip() for tok in line.split(",")]
    return line.split()


def _is_header(tokens: list[str]) -> bool:
    names = [normalize_name(t) for t in tokens]
    return any(n in _TIME_NAMES for n in names) and sum(n in _KNOWN_NAMES for n in names) >= 3


def _is_number(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _check_options(path: Path, lines: list[str]) -> None:
    """Refuse exports whose ``Key: value`` options make the columns mean something else."""
    for line in lines:
        m = re.match(r"\s*([A-Za-z][A-Za-z ]*?)\s*:\s*(.*)$", line)
        if not m:
            continue
        key, value = m.group(1).strip().lower(), m.group(2).strip().lower()
        if key in ("heading", "output heading", "heading type") and "grid" in value:
            raise DataError(
                f"{path}: the export's heading is a grid heading ({line.strip()!r}); "
                "export the true heading"
            )
        if key in ("output time", "time", "time type", "time format") and (
            "utc" in value or "of day" in value
        ):
            raise DataError(
                f"{path}: the export's time is not GPS seconds of week ({line.strip()!r}); "
                "export GPS time of week"
            )


def _unit(path: Path, units: list[str] | None, idx: int, name: str, kind: str) -> str:
    """The unit of column ``idx`` (``kind``: "angle", "time" or "length"), checked."""
    if units is None:
        return {"angle": "deg", "time": "sec", "length": "m"}[kind]
    raw = units[idx] if idx < len(units) else ""
    u = raw.strip().strip("()[]{}").strip().upper()
    if kind == "angle" and u in _ANGLE_UNITS:
        return _ANGLE_UNITS[u]
    if kind == "time" and u in _TIME_UNITS:
        return "sec"
    if kind == "length" and u in _LENGTH_UNITS:
        return "m"
    raise DataError(f"{path}: column {name!r} has unit {raw!r}; expected {_EXPECTED[kind]}")


def _parse_rows(path: Path, body: str, first_line: int, ncols: int) -> np.ndarray:
    """(N, ncols) float64 from whitespace-separated rows; ``first_line``: body's 1st line no."""
    opts = dict(
        sep=r"\s+",
        header=None,
        names=list(range(ncols)),
        index_col=False,
        skip_blank_lines=False,
        engine="c",
    )
    try:
        df = pd.read_csv(io.StringIO(body), dtype=np.float64, **opts)
    except pd.errors.ParserError as err:
        m = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", str(err))
        if m:
            line = first_line + int(m.group(2)) - 1
            raise DataError(
                f"{path}: line {line} has {m.group(3)} values, the header names {ncols} columns"
            ) from None
        raise DataError(f"{path}: cannot parse the data rows: {err}") from None
    except ValueError:
        # Only now, to find the culprit: every cell as text, then which fail as numbers.
        df = pd.read_csv(io.StringIO(body), dtype=str, keep_default_na=False, **opts)
        for c in df.columns:
            text = df[c].fillna("")
            bad = pd.to_numeric(text, errors="coerce").isna() & (text != "")
            if bad.any():
                row = int(np.flatnonzero(bad.to_numpy())[0])
                raise DataError(
                    f"{path}: line {first_line + row}: non-numeric value "
                    f"{df.iat[row, c]!r} in column {c + 1}"
                ) from None
        raise DataError(f"{path}: cannot parse the data rows") from None
    values = df.to_numpy(dtype=np.float64)
    nan = np.isnan(values)
    blank = nan.all(axis=1)
    short = nan.any(axis=1) & ~blank
    if short.any():
        row = int(np.flatnonzero(short)[0])
        raise DataError(
            f"{path}: line {first_line + row}: missing or non-numeric value "
            f"(expected {ncols} numbers)"
        )
    return values[~blank]


def _pospac_header(path: Path, lines: list[str]) -> int:
    """Index of the line of column names (none before the first data row)."""
    for i, line in enumerate(lines):
        if _is_header(_split(line)):
            return i
        toks = line.split()
        if len(toks) > 3 and all(_is_number(t) for t in toks):
            break  # a data row before any header: there is none
    raise DataError(
        f"{path}: no header line of column names (TIME, LATITUDE, LONGITUDE, ...) "
        "found before the data"
    )


def _pospac_units(path: Path, lines: list[str], start: int, n_cols: int):
    """The optional units line after the header: (units or None, first data line)."""
    i = start
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i < len(lines):
        toks = _split(lines[i])
        if toks and not any(_is_number(t) for t in toks):
            if len(toks) != n_cols:
                raise DataError(
                    f"{path}: line {i + 1}: the units line has {len(toks)} entries, "
                    f"the header {n_cols}"
                )
            return toks, i + 1
    return None, i


def _first(header: list[str], aliases) -> int | None:
    return next((header.index(a) for a in aliases if a in header), None)


def _pospac_columns(path: Path, header: list[str], line_no: int) -> dict[str, int]:
    """The column of each needed quantity. First alias wins over later ones, then the
    first occurrence of that alias: "ELLIPSOID HEIGHT" is preferred to a bare "HEIGHT".

    The heading: a true heading column (HEADING, TRUE HEADING) if there is one; else,
    with a wander angle column, a platform heading (key "PLATFORM HEADING", with
    "WANDER ANGLE"); else AZIMUTH as the true heading."""
    col: dict[str, int] = {}
    wander = _first(header, WANDER_NAMES)
    true_heading = _first(header, ("HEADING", "TRUE HEADING"))
    platform = _first(header, PLATFORM_HEADING_NAMES)
    for key, aliases in POSPAC_COLUMNS.items():
        if key == "HEADING":
            if true_heading is not None:
                col[key] = true_heading
                continue
            if platform is not None and wander is not None:
                col["PLATFORM HEADING"], col["WANDER ANGLE"] = platform, wander
                continue
            if platform is not None and header[platform] != "AZIMUTH":
                raise DataError(
                    f"{path}: the header on line {line_no} has a platform heading "
                    f"({header[platform]}) but no wander angle column "
                    f"({', '.join(WANDER_NAMES)}): the true heading is platform heading - "
                    "wander angle"
                )
        idx = _first(header, aliases)
        if idx is None:
            raise DataError(
                f"{path}: no {key} column in the header on line {line_no} "
                f"(accepted names: {', '.join(aliases)})"
            )
        col[key] = idx
    return col


def read_pospac(path: Path) -> InsRecords:
    """INS records from a POSPac MMS ASCII export (layout in the module docstring).

    Returns kind "geodetic_ned": t (GPS s of week), lat_deg/lon_deg (deg), h_m (m,
    ellipsoidal), roll/pitch/heading (rad, NED/FRD, heading clockwise from true north,
    [0, 2 pi)), converted by the units line; a platform heading is turned into the true
    heading with the file's wander angle.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as err:
        raise DataError(f"{path}: cannot read POSPac export: {err.strerror}") from None
    lines = text.splitlines()
    header_idx = _pospac_header(path, lines)
    _check_options(path, lines[:header_idx])
    header = [normalize_name(t) for t in _split(lines[header_idx])]
    units, data_idx = _pospac_units(path, lines, header_idx + 1, len(header))
    col = _pospac_columns(path, header, header_idx + 1)
    values = _parse_rows(path, "\n".join(lines[data_idx:]), data_idx + 1, len(header))
    if values.shape[0] == 0:
        raise DataError(f"{path}: no data rows after the header")

    def angle(key: str) -> np.ndarray:
        v = values[:, col[key]]
        return np.radians(v) if _unit(path, units, col[key], key, "angle") == "deg" else v

    def degrees(key: str) -> np.ndarray:
        v = values[:, col[key]]
        return v if _unit(path, units, col[key], key, "angle") == "deg" else np.degrees(v)

    _unit(path, units, col["TIME"], "TIME", "time")
    _unit(path, units, col["ELLIPSOID HEIGHT"], "ELLIPSOID HEIGHT", "length")
    if "HEADING" in col:
        heading = angle("HEADING")
    else:  # true heading = platform heading - wander angle
        heading = angle("PLATFORM HEADING") - angle("WANDER ANGLE")
    return InsRecords(
        t=np.ascontiguousarray(values[:, col["TIME"]]),
        kind="geodetic_ned",
        source=str(path),
        lat_deg=np.ascontiguousarray(degrees("LATITUDE")),
        lon_deg=np.ascontiguousarray(degrees("LONGITUDE")),
        h_m=np.ascontiguousarray(values[:, col["ELLIPSOID HEIGHT"]]),
        roll=np.ascontiguousarray(angle("ROLL")),
        pitch=np.ascontiguousarray(angle("PITCH")),
        heading=_wrap_2pi(heading),
    )
