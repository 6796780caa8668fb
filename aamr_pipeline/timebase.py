"""Time bases: GPS seconds of week, GPS time and UNIX time (all float64 seconds).

GPS time counts from 1980-01-06 without leap seconds; UNIX time counts from
1970-01-01 with them. ``leap_s`` is GPS - UTC (15 s in 2011, 18 s since 2017).
"""

from __future__ import annotations

import numpy as np

GPS_EPOCH_UNIX_S = 315964800.0
SECONDS_PER_WEEK = 604800.0


def unix_to_gps_sow(t_unix, week: int, leap_s: float):
    """UNIX seconds to GPS seconds of ``week``."""
    return np.asarray(t_unix, dtype=float) - GPS_EPOCH_UNIX_S + leap_s - week * SECONDS_PER_WEEK


def gps_sow_to_unix(sow, week: int, leap_s: float):
    return np.asarray(sow, dtype=float) + week * SECONDS_PER_WEEK + GPS_EPOCH_UNIX_S - leap_s


def gps_week_of_unix(t_unix: float, leap_s: float) -> int:
    return int((t_unix - GPS_EPOCH_UNIX_S + leap_s) // SECONDS_PER_WEEK)


# GPS - UTC (s) from each date on (UNIX seconds of the leap second's end): IERS Bulletin C.
LEAP_TABLE = (
    (915148800.0, 13.0),  # 1999-01-01
    (1136073600.0, 14.0),  # 2006-01-01
    (1230768000.0, 15.0),  # 2009-01-01
    (1341100800.0, 16.0),  # 2012-07-01
    (1435708800.0, 17.0),  # 2015-07-01
    (1483228800.0, 18.0),  # 2017-01-01 (the last one announced so far)
)


def leap_seconds_at(t_unix: float) -> float:
    """GPS - UTC at a UNIX time (from 1999 on; 13 s before)."""
    leap = 13.0
    for start, value in LEAP_TABLE:
        if t_unix >= start:
            leap = value
    return leap
