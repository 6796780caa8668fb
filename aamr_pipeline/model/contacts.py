"""Wheel contacts on a height grid and the terrain plane sequence theta(l) (eq 13-17).

Pure functions, arrays in and arrays out, applied by the model stage to its ground
grid. The truth that the estimate is scored against has its own solver on the analytic
surface (:mod:`aamr_pipeline.synth.truth`), which shares none of this code.

A wheel is a disc of radius r and width w rolling in the heading direction: it rests
on the highest ground under it, i.e. its centre sits at
max over (u, v) of z(p + u e_x + v e_y) + sqrt(r^2 - u^2), u in [-r, r], v in [-w/2, w/2];
the contact height is that centre height minus r. A wheel over no-data is invalid.
"""

from __future__ import annotations

import functools

import numpy as np
import pandas as pd

from ..frames import plane_angles, rot_z
from ..grid import HeightGrid


@functools.lru_cache(maxsize=32)
def wheel_sample_offsets(
    radius_m: float, width_m: float, spacing_m: float, along_m: float | None = None
):
    """Sample offsets (u along, v across; u major) of a wheel's ground footprint and the
    disc lift sqrt(r^2 - u^2) at each; ``along_m`` (default ``spacing_m``) spaces u.
    Made once per footprint (read-only arrays)."""
    du = spacing_m if along_m is None else along_m
    n_u = max(3, int(np.ceil(2 * radius_m / du)) + 1)
    n_u += 1 - n_u % 2  # odd, so u = 0 (the lowest point of the disc) is sampled
    n_v = max(1, int(np.ceil(width_m / spacing_m)) + 1) if width_m > 0 else 1
    u = np.linspace(-radius_m, radius_m, n_u)
    v = np.linspace(-width_m / 2, width_m / 2, n_v) if n_v > 1 else np.zeros(1)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    lift = np.sqrt(np.maximum(radius_m**2 - uu**2, 0.0))
    out = uu.ravel(), vv.ravel(), lift.ravel()
    for a in out:
        a.flags.writeable = False
    return out


def wheel_contacts(
    grid: HeightGrid,
    x,
    y,
    yaw,
    wheels_xy_m,
    radius_m: float,
    width_m: float,
    spacing_m: float | None = None,
    max_samples: int = 400_000,
    min_coverage: float = 1.0,
    along_m: float | None = None,
):
    """Contact points of every wheel at every reference pose.

    x, y, yaw: (N,) reference positions (ENU, m) and headings (rad).
    wheels_xy_m: (W, 2) wheel offsets in the heading frame.
    Returns (cx, cy, cz, valid), each (N, W): the wheel centre's ground position and
    the contact height (the lowest point of the wheel disc). A wheel is valid when at
    least ``min_coverage`` of its footprint samples have data (1.0: all of them).
    Samples are ``spacing_m`` apart across the wheel and ``along_m`` (default
    ``spacing_m``) along it.
    """
    x = np.atleast_1d(np.asarray(x, dtype=float))
    y = np.atleast_1d(np.asarray(y, dtype=float))
    yaw = np.atleast_1d(np.asarray(yaw, dtype=float))
    wheels = np.asarray(wheels_xy_m, dtype=float).reshape(-1, 2)
    spacing = grid.cell_m if spacing_m is None else spacing_m
    su, sv, lift = wheel_sample_offsets(radius_m, width_m, spacing, along_m)
    sv_n = int(np.count_nonzero(su == su[0]))  # samples across the width per u
    n, w = x.size, wheels.shape[0]
    cx = np.empty((n, w))
    cy = np.empty((n, w))
    cz = np.empty((n, w))
    ok = np.empty((n, w), dtype=bool)
    c, s = np.cos(yaw), np.sin(yaw)
    cx[:] = x[:, None] + c[:, None] * wheels[:, 0] - s[:, None] * wheels[:, 1]
    cy[:] = y[:, None] + s[:, None] * wheels[:, 0] + c[:, None] * wheels[:, 1]
    # Process in blocks of poses so memory stays bounded for long runs.
    block = max(1, max_samples // max(1, w * su.size))
    for a in range(0, n, block):
        b = min(n, a + block)
        ca, sa = c[a:b, None, None], s[a:b, None, None]
        px = cx[a:b, :, None] + ca * su - sa * sv
        py = cy[a:b, :, None] + sa * su + ca * sv
        z, valid = grid.sample(px, py)
        top = _disc_top(np.where(valid, z + lift, -np.inf), su.size // sv_n, su[sv_n] - su[0])
        covered = valid.mean(axis=-1) >= min_coverage - 1e-12
        cz[a:b] = np.where(covered, top - radius_m, np.nan)
        ok[a:b] = covered
    return cx, cy, cz, ok


def _disc_top(f: np.ndarray, n_u: int, du: float) -> np.ndarray:
    """The highest of a wheel's lifted footprint samples f (..., n_u * n_v; u major),
    refined between the samples along u: a parabola through the best u and its two
    neighbours (the disc's rim is a circle, close to a parabola over one step; without
    the refinement the sampled maximum is up to du^2 / (8 r) low)."""
    g = f.reshape(*f.shape[:-1], n_u, -1).max(axis=-1)  # best across the width, per u
    k = np.argmax(g, axis=-1)[..., None]
    g0 = np.take_along_axis(g, k, -1)[..., 0]
    gm = np.take_along_axis(g, np.clip(k - 1, 0, n_u - 1), -1)[..., 0]
    gp = np.take_along_axis(g, np.clip(k + 1, 0, n_u - 1), -1)[..., 0]
    inner = (k[..., 0] > 0) & (k[..., 0] < n_u - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        curv = gm - 2 * g0 + gp
        lift = -((gm - gp) ** 2) / (8 * curv)
    ok = inner & np.isfinite(lift) & (curv < 0) & (lift >= 0) & (lift <= du)
    return np.where(ok, g0 + np.where(ok, lift, 0.0), g0)


def fit_planes(wheels_xy_m, contact_z, valid):
    """Least-squares planes z = a x' + b y' + c through the contacts (heading frame).

    wheels_xy_m: (W, 2) heading-frame offsets; contact_z, valid: (N, W).
    Returns (c, normal (N, 3) in the heading frame, plane_valid (N,)). A plane needs
    every wheel's contact (a footprint with a wheel over no-data is not a plane).
    """
    wheels = np.asarray(wheels_xy_m, dtype=float).reshape(-1, 2)
    A = np.column_stack([wheels, np.ones(len(wheels))])
    pinv = np.linalg.pinv(A)  # (3, W): same design for every pose
    z = np.where(valid, contact_z, 0.0)
    coef = z @ pinv.T  # (N, 3)
    a, b, c = coef[:, 0], coef[:, 1], coef[:, 2]
    normal = np.column_stack([-a, -b, np.ones_like(a)])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    plane_valid = valid.all(axis=1)
    return c, normal, plane_valid


PLANE_COLUMNS = [
    "l",
    "t",
    "x",
    "y",
    "yaw",
    "h",
    "roll",
    "pitch",
    "nx",
    "ny",
    "nz",
    "valid",
    "observed_at",
    "bridged",
]


def poses_along_l(trajectory: pd.DataFrame, l_grid):
    """Reference (t, x, y, yaw) at travelled distances ``l_grid`` from a trajectory
    table with columns t, x, y, yaw, l (l non-decreasing). l outside the trajectory
    is clamped by the caller's choice of grid; here it is an error."""
    l = trajectory["l"].to_numpy(float)
    l_grid = np.asarray(l_grid, dtype=float)
    if l_grid.size and (l_grid.min() < l[0] - 1e-9 or l_grid.max() > l[-1] + 1e-9):
        raise ValueError(
            f"l grid [{l_grid.min():.3f}, {l_grid.max():.3f}] m leaves the trajectory "
            f"[{l[0]:.3f}, {l[-1]:.3f}] m"
        )
    # Keep strictly increasing samples (a stopped vehicle repeats l).
    keep = np.concatenate([[True], np.diff(l) > 1e-12])
    lk = l[keep]
    yaw = np.unwrap(trajectory["yaw"].to_numpy(float))[keep]
    out = {
        "t": np.interp(l_grid, lk, trajectory["t"].to_numpy(float)[keep]),
        "x": np.interp(l_grid, lk, trajectory["x"].to_numpy(float)[keep]),
        "y": np.interp(l_grid, lk, trajectory["y"].to_numpy(float)[keep]),
        "yaw": np.interp(l_grid, lk, yaw),
    }
    return out


def uniform_l_grid(lo: float, hi: float, step_m: float) -> np.ndarray:
    """Multiples of ``step_m`` in [lo, hi] (the uniform l grid of theta(l))."""
    k0 = int(np.ceil(lo / step_m - 1e-9))
    k1 = int(np.floor(hi / step_m + 1e-9))
    return np.arange(k0, k1 + 1) * step_m


def plane_sequence(
    trajectory: pd.DataFrame,
    grid: HeightGrid,
    wheels_xy_m,
    radius_m: float,
    width_m: float,
    l_grid,
    spacing_m: float | None = None,
    min_coverage: float = 1.0,
    along_m: float | None = None,
) -> tuple[pd.DataFrame, dict[str, np.ndarray]]:
    """theta(l) = [h, roll, pitch] at travelled distances ``l_grid`` (eq 13-17,
    docs/conventions.md): footprint placed from the trajectory pose at l, contacts on
    ``grid``, least-squares plane in the heading frame.

    Returns the planes table (columns :data:`PLANE_COLUMNS`; ``observed_at`` is NaN
    here, see :func:`observed_at`; ``bridged`` 0, see :func:`bridge_gaps`) and the
    contacts (cx, cy, cz, valid; (N, W)).
    """
    l_grid = np.asarray(l_grid, dtype=float)
    poses = poses_along_l(trajectory, l_grid)
    planes, c = planes_at_poses(
        grid, l_grid, poses, wheels_xy_m, radius_m, width_m, spacing_m, min_coverage, along_m
    )
    return pd.DataFrame(planes), c


def planes_at_poses(
    grid: HeightGrid,
    l_grid,
    poses: dict,
    wheels_xy_m,
    radius_m: float,
    width_m: float,
    spacing_m: float | None = None,
    min_coverage: float = 1.0,
    along_m: float | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """:func:`plane_sequence` at reference poses already interpolated (t, x, y, yaw at
    ``l_grid``), the planes as a dict of the table's columns: for a loop that fits a
    few planes at a time along one path (replay.ground)."""
    cx, cy, cz, ok = wheel_contacts(
        grid,
        poses["x"],
        poses["y"],
        poses["yaw"],
        wheels_xy_m,
        radius_m,
        width_m,
        spacing_m,
        min_coverage=min_coverage,
        along_m=along_m,
    )
    planes = plane_columns(l_grid, poses, wheels_xy_m, cz, ok)
    return planes, {"cx": cx, "cy": cy, "cz": cz, "valid": ok}


def planes_from_contacts(l_grid, poses: dict, wheels_xy_m, cz, ok) -> pd.DataFrame:
    """The planes table (:data:`PLANE_COLUMNS`; ``observed_at`` NaN, ``bridged`` 0) of
    the contact heights ``cz`` / validity ``ok`` (N, W) at reference poses ``poses``
    (t, x, y, yaw at ``l_grid``)."""
    return pd.DataFrame(plane_columns(l_grid, poses, wheels_xy_m, cz, ok))


def plane_columns(l_grid, poses: dict, wheels_xy_m, cz, ok) -> dict[str, np.ndarray]:
    """:func:`planes_from_contacts` as a dict of its columns."""
    h, n_head, valid = fit_planes(wheels_xy_m, cz, ok)
    roll, pitch = plane_angles(n_head)
    n_world = np.einsum("nij,nj->ni", rot_z(poses["yaw"]), n_head)
    nan = np.full_like(h, np.nan)
    return {
        "l": np.asarray(l_grid, dtype=float),
        "t": poses["t"],
        "x": poses["x"],
        "y": poses["y"],
        "yaw": poses["yaw"],
        "h": np.where(valid, h, np.nan),
        "roll": np.where(valid, roll, np.nan),
        "pitch": np.where(valid, pitch, np.nan),
        "nx": np.where(valid, n_world[:, 0], np.nan),
        "ny": np.where(valid, n_world[:, 1], np.nan),
        "nz": np.where(valid, n_world[:, 2], np.nan),
        "valid": valid,
        "observed_at": nan,
        "bridged": np.zeros(h.size, dtype=np.int16),
    }


def bridge_gaps(l, cz, ok, first_seen, max_gap_m: float):
    """Bridge each wheel's short stretches of unknown ground (occlusion shadows).

    l: (N,) increasing; cz, ok, first_seen: (N, W) contact heights, validity and the
    first time the ground under the wheel was seen. A run of invalid contacts of one
    wheel that is at most ``max_gap_m`` long (its number of samples times the l step)
    and has valid contacts on both sides is bridged: the wheel rests on the straight
    line between the contact heights before and after the gap, and its ground counts
    as seen when both ends had been. Returns (cz, ok, first_seen, bridged (N, W) bool,
    gap lengths (m) of the bridged runs).
    """
    cz, ok, first_seen = cz.copy(), ok.copy(), first_seen.copy()
    bridged = np.zeros(ok.shape, dtype=bool)
    lengths: list[float] = []
    if l.size < 3 or max_gap_m <= 0:
        return cz, ok, first_seen, bridged, lengths
    step = float(np.median(np.diff(l)))
    for w in range(ok.shape[1]):
        bad = ~ok[:, w]
        edges = np.flatnonzero(np.diff(np.concatenate([[0], bad.astype(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2], strict=True):  # invalid over [a, b)
            length = (b - a) * step
            if a == 0 or b == l.size or length > max_gap_m + 1e-9:
                continue
            t = (l[a:b] - l[a - 1]) / (l[b] - l[a - 1])
            cz[a:b, w] = cz[a - 1, w] + t * (cz[b, w] - cz[a - 1, w])
            first_seen[a:b, w] = max(first_seen[a - 1, w], first_seen[b, w])
            ok[a:b, w] = True
            bridged[a:b, w] = True
            lengths.append(length)
    return cz, ok, first_seen, bridged, lengths


def first_seen_grid(x, y, t, x0: float, y0: float, cell_m: float, shape: tuple[int, int]):
    """Per cell, the earliest time a ground return fell in it (inf where none)."""
    ny, nx = shape
    ix = np.floor((np.asarray(x) - x0) / cell_m + 0.5).astype(np.int64)
    iy = np.floor((np.asarray(y) - y0) / cell_m + 0.5).astype(np.int64)
    inside = (ix >= 0) & (iy >= 0) & (ix < nx) & (iy < ny)
    first = np.full(ny * nx, np.inf)
    np.minimum.at(first, iy[inside] * nx + ix[inside], np.asarray(t, dtype=float)[inside])
    return first.reshape(ny, nx)


def wheel_first_seen(
    first_seen: np.ndarray,
    x0: float,
    y0: float,
    cell_m: float,
    cx,
    cy,
    yaw,
    radius_m: float,
    width_m: float,
    margin_m: float = 0.10,
):
    """Per wheel, the earliest return time over the cells under its footprint, grown by
    ``margin_m`` on every side (scan lines on ground seen at a grazing angle can be
    10-20 cm apart, so a footprint can fall between two of them).

    ``first_seen`` is a :func:`first_seen_grid`; cx, cy: (N, W) wheel positions;
    yaw: (N,). Returns (N, W), inf where the wheel's ground was never seen.
    """
    su, sv, _ = wheel_sample_offsets(radius_m + margin_m, width_m + 2 * margin_m, cell_m)
    c, s = np.cos(yaw)[:, None, None], np.sin(yaw)[:, None, None]
    px = cx[:, :, None] + c * su - s * sv
    py = cy[:, :, None] + s * su + c * sv
    ny, nx = first_seen.shape
    ix = np.floor((px - x0) / cell_m + 0.5).astype(np.int64)
    iy = np.floor((py - y0) / cell_m + 0.5).astype(np.int64)
    inside = (ix >= 0) & (iy >= 0) & (ix < nx) & (iy < ny)
    ts = np.where(inside, first_seen[np.clip(iy, 0, ny - 1), np.clip(ix, 0, nx - 1)], np.inf)
    return ts.min(axis=-1)


def observed_at(wheel_first: np.ndarray) -> np.ndarray:
    """The first time the laser had returns from the ground under every wheel: the
    latest of the wheels' first-seen times (inf where one was never seen)."""
    return np.asarray(wheel_first).max(axis=-1)
