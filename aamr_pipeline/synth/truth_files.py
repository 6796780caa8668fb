"""The truth/ folder of a synthetic dataset: the true height grid, the trajectory,
theta(l) for the robot's footprint (exact contacts on the analytic terrain,
synth.truth) and the wheels' contacts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..config import AamrConfig
from ..io import save_npz, write_parquet
from ..model.contacts import observed_at
from .poses import truth_trajectory
from .scenarios import World
from .terrain import sample_grid
from .truth import true_planes


def truth_pass(
    tmp: Path,
    world: World,
    poses: dict,
    robot: AamrConfig,
    planes_l: dict,
    wheel_first: np.ndarray,
) -> pd.DataFrame:
    """Write truth/ terrain, trajectory, theta(l) and the wheel contacts; return theta(l)."""
    _write_truth_terrain(tmp / "truth" / "terrain.npz", world)
    traj = truth_trajectory(poses)
    write_parquet(tmp / "truth" / "trajectory.parquet", traj)
    planes, contacts = _truth_planes(world, traj, robot, planes_l, wheel_first)
    write_parquet(tmp / "truth" / "planes.parquet", planes)
    write_parquet(tmp / "truth" / "contacts.parquet", contacts)
    return planes


def _write_truth_terrain(path: Path, world: World) -> None:
    """The true height grid (lane-aligned, float32 heights), sampled block by block
    into a memory-mapped array and streamed into the npz: memory stays bounded."""
    spec = world.grid
    scratch = path.with_name(f".{path.stem}.heights.npy")
    heights = np.lib.format.open_memmap(
        scratch, mode="w+", dtype=np.float32, shape=(spec.ny, spec.nx)
    )
    cols = max(1, int(1e6 // spec.ny))
    for i in range(0, spec.nx, cols):
        g = sample_grid(world.terrain, spec, (i, min(spec.nx, i + cols), 0, spec.ny))
        heights[:, i : i + g.shape[1]] = g.heights
    heights.flush()
    del heights
    x0, y0 = spec.origin_xy()
    try:
        save_npz(
            path,
            heights=scratch,
            origin=np.array([x0, y0]),
            cell=np.array(spec.cell_m),
            yaw=np.array(world.lane.azimuth),
            lane_s0_n0=np.array([spec.s0, spec.n0]),
        )
    finally:
        scratch.unlink(missing_ok=True)


def _truth_planes(
    world: World, traj: pd.DataFrame, robot: AamrConfig, planes_l: dict, wheel_first: np.ndarray
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """True theta(l) over the whole trajectory: the footprint at the true pose of each l
    (the path itself), resting on the analytic terrain (synth.truth, which shares no code
    with the model stage), and when the laser had first seen the ground under it; and
    the wheels' contacts, one row per l and wheel (the columns of model/contacts.parquet
    but ``bridged``)."""
    fp = robot.footprint
    l = planes_l["l"]
    t, yaw = _times_and_yaw_at(traj, l, planes_l["yaw"])
    planes, contacts = true_planes(
        world.terrain.height,
        planes_l["x"],
        planes_l["y"],
        yaw,
        fp.wheels_xy_m,
        fp.wheel_radius_m,
        fp.wheel_width_m,
    )
    obs = observed_at(wheel_first)
    n_wheels = contacts.z.shape[1]
    wheels = pd.DataFrame(
        {
            "l": np.repeat(l, n_wheels),
            "t": np.repeat(t, n_wheels),
            "wheel": np.tile(np.arange(n_wheels, dtype=np.int16), len(l)),
            "x": contacts.x.ravel(),
            "y": contacts.y.ravel(),
            "z": np.where(contacts.valid, contacts.z, np.nan).ravel(),
            "valid": contacts.valid.ravel(),
        }
    )
    theta = pd.DataFrame(
        {
            "l": l,
            "t": t,
            "x": planes_l["x"],
            "y": planes_l["y"],
            "yaw": yaw,
            "h": planes.h,
            "roll": planes.roll,
            "pitch": planes.pitch,
            "nx": planes.nx,
            "ny": planes.ny,
            "nz": planes.nz,
            "valid": planes.valid,
            "observed_at": np.where(np.isfinite(obs), obs, np.nan),
        }
    )
    return theta, wheels


def _times_and_yaw_at(traj: pd.DataFrame, l, path_yaw):
    """The truth trajectory's time at each l, and the path's yaw at l on the branch of
    the trajectory's unwrapped yaw (whose first sample is in [-pi, pi])."""
    tl = traj["l"].to_numpy(float)
    keep = np.concatenate([[True], np.diff(tl) > 1e-12])  # a stopped vehicle repeats l
    t = np.interp(l, tl[keep], traj["t"].to_numpy(float)[keep])
    ref = np.interp(l[0], tl[keep], np.unwrap(traj["yaw"].to_numpy(float))[keep])
    turns = np.round((ref - path_yaw[0]) / (2 * np.pi))
    return t, path_yaw + 2 * np.pi * turns
