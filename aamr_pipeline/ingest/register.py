"""The registration core, pure and vectorised over beams: per-beam times, pose
interpolation (linear position, slerp rotation, real fractions) and the transform of
each range into ENU. Beams outside the pose span or inside a pose gap are dropped and
counted, never extrapolated."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import DataError
from ..frames import euler_to_matrix, quat_rotate, quat_slerp
from ..timebase import SECONDS_PER_WEEK, gps_sow_to_unix, unix_to_gps_sow
from .types import ScanBlock

# Reasons a beam is not in the cloud (counted in the manifest).
RANGE_REASONS = ("not_finite", "zero", "no_return", "max_range", "below_min")
TIME_REASONS = ("outside_span", "pose_gap")


def beam_times(
    stamps, time_increment, n_beams: int, interlace: int = 1, mirror_period_s: float = 0.0
):
    """(S, B) beam times: stamp + (i mod K) mirror periods + i time_increment."""
    i = np.arange(n_beams)
    sweep = (i % interlace) * mirror_period_s
    return (
        np.asarray(stamps, dtype=float)[:, None]
        + sweep[None, :]
        + np.asarray(time_increment, dtype=float)[:, None] * i[None, :]
    )


def sanitise_ranges(
    ranges, range_min, range_max, no_return_value: float | None, at_max: bool = False
):
    """Valid-range mask and a reason code per beam (-1 = valid; index into RANGE_REASONS).
    ``at_max``: a range of range_max itself is no echo (a sensor that writes it for none)."""
    r = np.asarray(ranges, dtype=float)
    rmin = np.asarray(range_min, dtype=float)[:, None]
    rmax = np.asarray(range_max, dtype=float)[:, None]
    reason = np.full(r.shape, -1, dtype=np.int8)
    finite = np.isfinite(r)
    reason[~finite] = 0
    reason[finite & (r <= 0)] = 1
    if no_return_value is not None:
        reason[(reason < 0) & np.isclose(r, no_return_value, rtol=0, atol=1e-4)] = 2
    if at_max:
        reason[(reason < 0) & (r >= rmax)] = 2
    reason[(reason < 0) & (r > rmax)] = 3  # range_max itself is a valid range (LaserScan)
    reason[(reason < 0) & (r < rmin)] = 4
    return reason < 0, reason


def locate(t_src, t_query, max_gap_s: float):
    """Bracketing pose index and real fraction for each query time.

    Returns (idx, frac, reason): reason -1 where usable, 0 outside the span, 1 inside a
    gap between poses longer than ``max_gap_s``.
    """
    t_src = np.asarray(t_src, dtype=float)
    tq = np.asarray(t_query, dtype=float)
    idx = np.searchsorted(t_src, tq, side="right") - 1
    n = t_src.size
    reason = np.full(tq.shape, -1, dtype=np.int8)
    outside = (tq < t_src[0]) | (tq > t_src[-1])
    reason[outside] = 0
    idx = np.clip(idx, 0, n - 2)
    dt = t_src[idx + 1] - t_src[idx]
    # A time exactly on a pose needs no interpolation, even at the start of a gap.
    on_pose = (tq == t_src[idx]) | (tq == t_src[idx + 1])
    reason[(reason < 0) & (dt > max_gap_s) & ~on_pose] = 1
    frac = np.where(dt > 0, (tq - t_src[idx]) / np.where(dt > 0, dt, 1.0), 0.0)
    return idx, np.clip(frac, 0.0, 1.0), reason


def locate_scans(t_src, tb, max_gap_s: float):
    """:func:`locate` for beam times ``tb`` (S, B) of whole scans, much cheaper per beam:
    a scan spans few pose intervals, so one binary search per scan for its first and
    last beam, then one comparison per pose boundary inside the scan.
    Returns flat (idx, frac, reason)."""
    t_src = np.asarray(t_src, dtype=float)
    tb = np.asarray(tb, dtype=float)
    n = t_src.size
    first = tb.min(axis=1)
    last = tb.max(axis=1)
    i0 = np.clip(np.searchsorted(t_src, first, side="right") - 1, 0, n - 2)
    i1 = np.clip(np.searchsorted(t_src, last, side="right") - 1, 0, n - 2)
    span = int((i1 - i0).max()) if i1.size else 0
    if span > 16:  # scans long against the pose interval: search every beam
        return locate(t_src, tb.ravel(), max_gap_s)
    idx = np.repeat(i0, tb.shape[1]).reshape(tb.shape)
    for k in range(1, span + 1):
        idx += tb >= t_src[np.minimum(i0 + k, n - 1)][:, None]
    idx = np.minimum(idx, n - 2).ravel()
    tq = tb.ravel()
    reason = np.full(tq.shape, -1, dtype=np.int8)
    reason[(tq < t_src[0]) | (tq > t_src[-1])] = 0
    t0 = t_src[idx]
    t1 = t_src[idx + 1]
    dt = t1 - t0
    gap = dt > max_gap_s
    if gap.any():
        # A time exactly on a pose needs no interpolation, even at the start of a gap.
        on_pose = (tq == t0) | (tq == t1)
        reason[(reason < 0) & gap & ~on_pose] = 1
    frac = (tq - t0) / np.where(dt > 0, dt, 1.0)
    np.clip(frac, 0.0, 1.0, out=frac)
    return idx, frac, reason


def interpolate(idx, frac, position, quat):
    """Poses at (idx, frac): linear position, slerp rotation."""
    f = frac[:, None]
    p = position[idx] * (1.0 - f) + position[idx + 1] * f
    q = quat_slerp(quat[idx], quat[idx + 1], frac)
    return p, q


def laser_to_vehicle(mount_xyz_m, mount_rpy_deg):
    """(t_vl, R_vl) of T_vehicle_laser."""
    return np.asarray(mount_xyz_m, dtype=float), euler_to_matrix(*np.radians(mount_rpy_deg))


def transform(p_v, q_v, ranges, bearings, t_vl, R_vl):
    """ENU points of ranges r at bearings b: p_v + R_v (t_vl + R_vl r (cos b, sin b, 0))."""
    r = np.asarray(ranges, dtype=float)
    b = np.asarray(bearings, dtype=float)
    # R_vl applied to (r cos b, r sin b, 0): only its first two columns matter.
    rc, rs = r * np.cos(b), r * np.sin(b)
    pv = t_vl + rc[:, None] * R_vl[:, 0] + rs[:, None] * R_vl[:, 1]
    return p_v + quat_rotate(q_v, pv)


class PoseInterpolator:
    """Fast per-beam pose interpolation and transform (struct-of-arrays, precomputed
    slerp angles per pose interval). Equivalent to :func:`interpolate` + :func:`transform`;
    this is the hot path of the stage.
    """

    def __init__(self, position, quat):
        p = np.asarray(position, dtype=float)
        q = np.asarray(quat, dtype=float)
        self.px, self.py, self.pz = (np.ascontiguousarray(p[:, k]) for k in range(3))
        self.dpx, self.dpy, self.dpz = (np.diff(c) for c in (self.px, self.py, self.pz))
        dot = np.einsum("ij,ij->i", q[:-1], q[1:])
        q1 = np.where(dot[:, None] < 0, -q[1:], q[1:])  # shortest arc per interval
        omega = np.arccos(np.clip(np.abs(dot), -1.0, 1.0))
        # Below 1e-6 rad, sin(f w)/sin(w) equals f to 1e-12: clamping keeps it finite.
        self.omega = np.maximum(omega, 1e-6)
        self.inv_sin = 1.0 / np.sin(self.omega)
        self.q0 = [np.ascontiguousarray(q[:-1, k]) for k in range(4)]
        self.q1 = [np.ascontiguousarray(q1[:, k]) for k in range(4)]
        self.kernel_arrays = None  # the same, row-major, for the compiled core

    def transform(self, idx, frac, ranges, cos_b, sin_b, t_vl, R_vl, block: int = 32768):
        """ENU points (M, 3) of ranges at bearings (given as cos b, sin b), measured at
        pose (idx, frac). Works in cache-sized blocks: numpy temporaries of a few
        hundred kB instead of whole-array ones."""
        out = np.empty((np.size(frac), 3))
        for a in range(0, np.size(frac), block):
            e = a + block
            self._block(
                idx[a:e], frac[a:e], ranges[a:e], cos_b[a:e], sin_b[a:e], t_vl, R_vl, out[a:e]
            )
        return out

    def _block(self, idx, f, r, cb, sb, t_vl, R_vl, out):
        om = self.omega[idx]
        s = self.inv_sin[idx]
        w1 = np.sin(f * om)
        w1 *= s
        w0 = np.sin((1.0 - f) * om)
        w0 *= s
        qx = w0 * self.q0[0][idx] + w1 * self.q1[0][idx]
        qy = w0 * self.q0[1][idx] + w1 * self.q1[1][idx]
        qz = w0 * self.q0[2][idx] + w1 * self.q1[2][idx]
        qw = w0 * self.q0[3][idx] + w1 * self.q1[3][idx]
        rc = r * cb
        rs = r * sb
        vx = t_vl[0] + rc * R_vl[0, 0] + rs * R_vl[0, 1]
        vy = t_vl[1] + rc * R_vl[1, 0] + rs * R_vl[1, 1]
        vz = t_vl[2] + rc * R_vl[2, 0] + rs * R_vl[2, 1]
        # v' = v + w t + u x t with t = 2 u x v (u = vector part of q).
        tx = 2.0 * (qy * vz - qz * vy)
        ty = 2.0 * (qz * vx - qx * vz)
        tz = 2.0 * (qx * vy - qy * vx)
        out[:, 0] = self.px[idx] + f * self.dpx[idx] + vx + qw * tx + (qy * tz - qz * ty)
        out[:, 1] = self.py[idx] + f * self.dpy[idx] + vy + qw * ty + (qz * tx - qx * tz)
        out[:, 2] = self.pz[idx] + f * self.dpz[idx] + vz + qw * tz + (qx * ty - qy * tx)


@dataclass(frozen=True)
class LaserClock:
    """How the laser's stamps map into the INS's time base: the two bases ("unix" or
    "gps_sow"), the GPS week and leap seconds that relate them, the configured
    laser -> INS offset, and the INS's first time (which week a seconds-of-week stamp
    belongs to). ``source`` names the file that states them, for errors."""

    laser_base: str
    ins_base: str
    gps_week: int | None
    leap_s: float
    offset_s: float
    ins_t0: float
    source: str = "dataset.toml"

    def to_ins(self, stamps) -> np.ndarray:
        """Laser stamps in the INS's time base, offset applied. Stamps in GPS seconds
        of week restart at 0 after a week boundary: those more than half a week before
        the INS's first record belong to the next week (as the INS's own times)."""
        t = np.asarray(stamps, dtype=float)
        if self.laser_base == "gps_sow":
            ref = self.ins_t0 if self.ins_base == "gps_sow" else None
            if ref is None and self.gps_week is not None:
                ref = float(unix_to_gps_sow(self.ins_t0, self.gps_week, self.leap_s))
            if ref is not None:
                t = np.where(t < ref - SECONDS_PER_WEEK / 2, t + SECONDS_PER_WEEK, t)
        if self.laser_base != self.ins_base:
            if self.gps_week is None:
                raise DataError(
                    f"{self.source}: time.gps_week is needed to relate the laser's "
                    f"{self.laser_base} stamps to the INS's {self.ins_base} times"
                )
            if self.laser_base == "unix":
                t = unix_to_gps_sow(t, self.gps_week, self.leap_s)
            else:
                t = gps_sow_to_unix(t, self.gps_week, self.leap_s)
        return t + self.offset_s


@dataclass(frozen=True)
class Registration:
    """What registering a block of scans needs besides the block: the vehicle poses
    (times and their interpolator), the laser's mount T_vehicle_laser, its clock and
    sweep timing, and the limits on ranges and pose gaps."""

    pose_t: np.ndarray
    interp: PoseInterpolator
    t_vl: np.ndarray
    R_vl: np.ndarray
    clock: LaserClock
    interlace: int = 1
    mirror_period_s: float = 0.0
    max_pose_gap_s: float = 0.05
    no_return_value_m: float | None = None
    no_return_at_range_max: bool = False
    range_min_m: float | None = None  # a floor on the scans' own range_min (dataset.toml)

    @classmethod
    def of(cls, pose_t, position, quat, mount_xyz_m, mount_rpy_deg, clock, **kw) -> Registration:
        t_vl, R_vl = laser_to_vehicle(mount_xyz_m, mount_rpy_deg)
        interp = PoseInterpolator(position, quat)
        return cls(np.asarray(pose_t, dtype=float), interp, t_vl, R_vl, clock, **kw)


POINT_COLUMNS = ("t", "x", "y", "z", "range", "bearing", "intensity", "scan", "beam")


@dataclass
class RegisteredBlock:
    """The registered returns of one block (``points``: arrays named as POINT_COLUMNS,
    float64 times and ENU coordinates), why the other beams were dropped (``dropped``:
    RANGE_REASONS and TIME_REASONS counts), the block's beam count, its beams' time
    span, and the first pose gap met (pose times), if any."""

    points: dict[str, np.ndarray]
    dropped: dict[str, int]
    beams: int
    t_span: tuple[float, float]
    first_gap: tuple[float, float] | None

    @property
    def n_points(self) -> int:
        return int(self.points["x"].size)


def register_block(block: ScanBlock, reg: Registration, compiled: bool = False) -> RegisteredBlock:
    """Register every beam of ``block``: its time (stamp in the INS base + sweep), its
    pose (linear position, slerp rotation at the real fraction), its ENU point. Beams
    with an invalid range, outside the pose span or inside a pose gap are dropped and
    counted; nothing is extrapolated. ``compiled``: in one pass over the beams
    (ingest.register_kernels, numba); else with NumPy over whole arrays, the reference
    the compiled core is tested against."""
    if reg.range_min_m is not None:
        block = replace(block, range_min=np.maximum(block.range_min, reg.range_min_m))
    if compiled:
        return _register_compiled(block, reg)
    s, b = block.ranges.shape
    tb = beam_times(
        reg.clock.to_ins(block.stamps),
        block.time_increment,
        b,
        reg.interlace,
        reg.mirror_period_s,
    )
    bearing = block.angle_min[:, None] + block.angle_increment[:, None] * np.arange(b)
    ok_r, why_r = sanitise_ranges(
        block.ranges,
        block.range_min,
        block.range_max,
        reg.no_return_value_m,
        reg.no_return_at_range_max,
    )
    dropped = {name: int(np.count_nonzero(why_r == k)) for k, name in enumerate(RANGE_REASONS)}
    idx, frac, why_t = locate_scans(reg.pose_t, tb, reg.max_pose_gap_s)
    why_t[~ok_r.ravel()] = -2  # range-invalid beams count by their range reason only
    dropped |= {name: int(np.count_nonzero(why_t == k)) for k, name in enumerate(TIME_REASONS)}
    first_gap = None
    if np.any(why_t == 1):
        j = idx[np.flatnonzero(why_t == 1)[0]]
        first_gap = (float(reg.pose_t[j]), float(reg.pose_t[j + 1]))
    sel = np.flatnonzero(why_t == -1)
    r = block.ranges.ravel()[sel]
    bsel = bearing.ravel()[sel]
    xyz = reg.interp.transform(
        idx[sel], frac[sel], r, np.cos(bsel), np.sin(bsel), reg.t_vl, reg.R_vl
    )
    points = {
        "t": tb.ravel()[sel],
        "x": xyz[:, 0],
        "y": xyz[:, 1],
        "z": xyz[:, 2],
        "range": r.astype(np.float32),
        "bearing": bsel.astype(np.float32),
        "intensity": block.intensities.ravel()[sel].astype(np.float32),
        "scan": (block.first_scan + sel // b).astype(np.int32),
        "beam": (sel % b).astype(np.int16),
    }
    return RegisteredBlock(points, dropped, s * b, (float(tb.min()), float(tb.max())), first_gap)


def _kernel_arrays(ip: PoseInterpolator):
    """The interpolator's positions, their steps and the quaternions at both ends of
    each pose interval as (N, 3) / (N, 4) arrays, made once and kept on it."""
    if ip.kernel_arrays is None:
        ip.kernel_arrays = (
            np.column_stack([ip.px, ip.py, ip.pz]),
            np.column_stack([ip.dpx, ip.dpy, ip.dpz]),
            np.column_stack(ip.q0),
            np.column_stack(ip.q1),
        )
    return ip.kernel_arrays


def _point_buffers(n: int) -> dict[str, np.ndarray]:
    """The kernel's output columns for at most ``n`` points, in its argument order."""
    return {
        "t": np.empty(n),
        "xyz": np.empty((n, 3)),
        "range": np.empty(n, dtype=np.float32),
        "bearing": np.empty(n, dtype=np.float32),
        "intensity": np.empty(n, dtype=np.float32),
        "scan": np.empty(n, dtype=np.int32),
        "beam": np.empty(n, dtype=np.int16),
    }


def _register_compiled(block: ScanBlock, reg: Registration) -> RegisteredBlock:
    from .register_kernels import register

    s, b = block.ranges.shape
    ip = reg.interp
    pos, dpos, q0, q1 = _kernel_arrays(ip)

    def per_scan(a):
        return np.ascontiguousarray(a, dtype=float)

    counts = np.zeros(len(RANGE_REASONS) + len(TIME_REASONS), dtype=np.int64)
    gap, span = np.empty(2), np.empty(2)
    out = _point_buffers(s * b)
    # mypy cannot match a star argument of unknown length against a jitted signature
    m = register(  # type: ignore[call-arg]
        per_scan(reg.clock.to_ins(block.stamps)),
        per_scan(block.time_increment),
        per_scan(block.angle_min),
        per_scan(block.angle_increment),
        np.ascontiguousarray(block.ranges, dtype=float),
        per_scan(block.range_min),
        per_scan(block.range_max),
        np.nan if reg.no_return_value_m is None else float(reg.no_return_value_m),
        bool(reg.no_return_at_range_max),
        int(reg.interlace),
        float(reg.mirror_period_s),
        reg.pose_t,
        float(reg.max_pose_gap_s),
        pos,
        dpos,
        ip.omega,
        ip.inv_sin,
        q0,
        q1,
        np.ascontiguousarray(reg.t_vl, dtype=float),
        np.ascontiguousarray(reg.R_vl, dtype=float),
        np.ascontiguousarray(block.intensities, dtype=float),
        int(block.first_scan),
        *out.values(),
        counts,
        gap,
        span,
    )
    return _compiled_block(out, m, counts, gap, span, s * b)


def _compiled_block(
    out: dict[str, np.ndarray],
    m: int,
    counts: np.ndarray,
    gap: np.ndarray,
    span: np.ndarray,
    beams: int,
) -> RegisteredBlock:
    """The RegisteredBlock of the kernel's outputs: its first ``m`` points, the counts
    of the beams dropped for each reason, the first pose gap (NaN: none) and the time
    span of the ``beams`` beams of the block."""
    xyz = out.pop("xyz")[:m]
    points = {k: v[:m] for k, v in out.items()}
    points |= {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]}
    points = {k: points[k] for k in POINT_COLUMNS}
    names = RANGE_REASONS + TIME_REASONS
    dropped = {name: int(c) for name, c in zip(names, counts, strict=True)}
    first_gap = None if np.isnan(gap[0]) else (float(gap[0]), float(gap[1]))
    return RegisteredBlock(points, dropped, beams, (float(span[0]), float(span[1])), first_gap)
