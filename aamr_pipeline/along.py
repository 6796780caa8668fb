"""The terrain along the path: the one place that interpolates the trajectory and the
plane sequence theta(l) at given times or travelled distances.

The simulator, the controllers' preview and the report all read the terrain through
these functions, so the robot is drawn on the terrain it was simulated on.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

from .robot.contact import enveloped

PLANE_COLUMNS = ("h", "roll", "pitch")


def valid_planes(planes: pd.DataFrame) -> pd.DataFrame:
    """The planes of ``planes`` whose ``valid`` flag is set (all when it has none)."""
    if "valid" not in planes:
        return planes
    return planes[planes["valid"].to_numpy(bool)]


def terrain_at(l, planes: Mapping) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(h, roll, pitch) of theta at travelled distances ``l``, linear in l between the
    planes; ``planes`` holds arrays ``l``, ``h``, ``roll``, ``pitch`` (valid ones only),
    l increasing. Beyond the ends the end planes hold."""
    pl = np.asarray(planes["l"], dtype=float)
    return tuple(np.interp(l, pl, np.asarray(planes[c], dtype=float)) for c in PLANE_COLUMNS)


def pose_at(t, traj: pd.DataFrame) -> dict[str, np.ndarray]:
    """Travelled distance and planar pose (l, x, y, yaw; yaw unwrapped) of the
    trajectory at times ``t``."""
    tt = traj["t"].to_numpy(float)
    return {
        "l": np.interp(t, tt, traj["l"].to_numpy(float)),
        "x": np.interp(t, tt, traj["x"].to_numpy(float)),
        "y": np.interp(t, tt, traj["y"].to_numpy(float)),
        "yaw": np.interp(t, tt, np.unwrap(traj["yaw"].to_numpy(float))),
    }


def terrain_along(t, traj: pd.DataFrame, planes: pd.DataFrame) -> dict[str, np.ndarray]:
    """The planar pose at times ``t`` and the terrain plane at the travelled distance
    reached then: arrays ``l``, ``x``, ``y``, ``yaw``, ``h``, ``roll``, ``pitch``."""
    out = pose_at(t, traj)
    out.update(zip(PLANE_COLUMNS, terrain_at(out["l"], valid_planes(planes)), strict=True))
    return out


def enveloped_planes(planes: pd.DataFrame, patch_m: float) -> pd.DataFrame:
    """theta(l) as the tyres pass it on: h, roll, pitch of the valid planes averaged
    over the tyres' contact patch of length ``patch_m`` (robot.contact.enveloped)."""
    out = planes.copy()
    ok = out["valid"].to_numpy(bool) if "valid" in out else np.ones(len(out), bool)
    cols = list(PLANE_COLUMNS)
    out.loc[ok, cols] = enveloped(
        out.loc[ok, "l"].to_numpy(float), out.loc[ok, cols].to_numpy(float), patch_m
    )
    return out
