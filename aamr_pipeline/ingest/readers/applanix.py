"""Applanix POS LV / POSPac MMS trajectory files: the binary SBET (:mod:`.sbet`) and the
ASCII export (:mod:`.pospac`).

Both readers return InsRecords of kind "geodetic_ned": t in GPS seconds of week, lat/lon
in degrees, h in metres (ellipsoidal), roll/pitch/heading in radians (NED frame, FRD
body, heading clockwise from true north in [0, 2 pi)).
"""

from __future__ import annotations

from .pospac import (
    PLATFORM_HEADING_NAMES,
    POSPAC_COLUMNS,
    WANDER_NAMES,
    normalize_name,
    read_pospac,
)
from .sbet import (
    SBET_DTYPE,
    SBET_FIELDS,
    SBET_RECORD_BYTES,
    SECONDS_PER_WEEK,
    TWO_PI,
    ned_to_wander,
    read_sbet,
    sbet_velocity_ned,
    wander_to_ned,
)

__all__ = [
    "PLATFORM_HEADING_NAMES",
    "POSPAC_COLUMNS",
    "SBET_DTYPE",
    "SBET_FIELDS",
    "SBET_RECORD_BYTES",
    "SECONDS_PER_WEEK",
    "TWO_PI",
    "WANDER_NAMES",
    "ned_to_wander",
    "normalize_name",
    "read_pospac",
    "read_sbet",
    "sbet_velocity_ned",
    "wander_to_ned",
]
