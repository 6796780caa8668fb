"""The vehicle's true motion: poses on a fine time grid (2x the INS rate), the wheels
settled on the terrain tile by tile; the truth trajectory at the INS rate; and the l
grid of theta(l) with each l's wheel positions."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pandas as pd

from ..config import AamrConfig, VehicleSensorsConfig
from ..frames import euler_to_matrix, matrix_to_euler
from ..model.contacts import uniform_l_grid
from ..timebase import gps_week_of_unix, unix_to_gps_sow
from .motion import settle
from .scenarios import World
from .terrain import sample_grid

# 2011-08-24 14:00:00 UTC, the day of the Soergel field run; GPS - UTC was 15 s.
START_UTC = dt.datetime(2011, 8, 24, 14, 0, 0, tzinfo=dt.UTC)
LEAP_S = 15.0


def true_poses(world: World, sensors: VehicleSensorsConfig) -> dict:
    """True vehicle poses on a fine grid (2x the INS rate) and at the INS times."""
    opts = world.opts
    veh = sensors.vehicle
    rate = sensors.ins.rate_hz
    dt_fine = 0.5 / rate
    duration = world.speed.duration_for(world.path.length_m)
    n_fine = int(np.floor(duration / dt_fine)) + 1
    unix0 = START_UTC.timestamp()
    week = gps_week_of_unix(unix0, LEAP_S)
    sow0 = float(unix_to_gps_sow(unix0, week, LEAP_S))
    k = np.arange(n_fine)
    t = sow0 + k * dt_fine
    arc = world.speed.distance(k * dt_fine)
    x, y, yaw = world.path.at_arc(arc)
    z = np.empty(n_fine)
    roll = np.empty(n_fine)
    pitch = np.empty(n_fine)
    # Settle in blocks; each block samples only the terrain tile it stands on.
    block = max(1, int(round(opts.chunk_s / dt_fine)))
    pad = 0.5 * np.hypot(veh.wheelbase_m, veh.track_m) + veh.wheel_radius_m + 0.2
    for a in range(0, n_fine, block):
        b = min(n_fine, a + block)
        g = sample_grid(world.terrain, world.grid, world.grid.window(x[a:b], y[a:b], pad))
        zc, r, p, _, valid = settle(
            g, x[a:b], y[a:b], yaw[a:b], veh.wheels_xy_m(), veh.wheel_radius_m, veh.wheel_width_m
        )
        if not valid.all():
            raise RuntimeError("vehicle left the modelled terrain")
        z[a:b], roll[a:b], pitch[a:b] = zc, r, p
    R = euler_to_matrix(roll, pitch, yaw)
    p_v = np.column_stack([x, y, z])
    l = arc - world.arc_l0
    step = 2  # INS samples are every other fine sample
    return {
        "week": week,
        "t_fine": t,
        "p_fine": p_v,
        "R_fine": R,
        "l_fine": l,
        "t_ins": t[::step],
        "p_ins_grid": p_v[::step],
        "R_ins_grid": R[::step],
        "yaw_fine": yaw,
        "l_origin_t": float(np.interp(0.0, l, t)),
    }


def truth_trajectory(poses: dict) -> pd.DataFrame:
    roll, pitch, yaw = matrix_to_euler(poses["R_ins_grid"])
    p = poses["p_ins_grid"]
    return pd.DataFrame(
        {
            "t": poses["t_ins"],
            "x": p[:, 0],
            "y": p[:, 1],
            "z": p[:, 2],
            "roll": roll,
            "pitch": pitch,
            "yaw": yaw,
            "l": poses["l_fine"][::2],
        }
    )


def plane_grid(world: World, poses: dict, robot: AamrConfig) -> dict:
    """The l grid of theta(l) and each l's wheel positions (for observed_at)."""
    fp = robot.footprint
    step = robot.terrain.plane_step_m
    l_all = poses["l_fine"][::2]  # the truth trajectory (INS rate) must span the grid
    l = uniform_l_grid(l_all[0], l_all[-1], step)
    x, y, yaw = world.path.at_arc(l + world.arc_l0)
    w = np.asarray(fp.wheels_xy_m)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    cx = x[:, None] + c * w[:, 0] - s * w[:, 1]
    cy = y[:, None] + s * w[:, 0] + c * w[:, 1]
    return {
        "l": l,
        "x": x,
        "y": y,
        "yaw": yaw,
        "cx": cx,
        "cy": cy,
        "first": np.full(cx.shape, np.inf),
    }
