"""The registration core compiled (numba): every beam of a block in one pass.

ingest.register's NumPy code (beam_times, sanitise_ranges, locate_scans and
PoseInterpolator's slerp and transform) written out beam by beam with the same
operations in the same order, without fast-math: the points agree with the NumPy path to
rounding (tests/test_ingest.py compares them field by field), which stays the reference
(``register_block(..., compiled=False)``). The NumPy path makes a dozen whole-block
temporaries per step; here a beam's time, pose and point stay in registers.

The kernel is compiled on first use and cached on disk (numba's cache, beside this file
or under NUMBA_CACHE_DIR).
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def register(
    t_ins,
    time_inc,
    angle_min,
    angle_inc,
    ranges,
    range_min,
    range_max,
    no_return,
    no_return_at_max,
    interlace,
    mirror_s,
    pose_t,
    max_gap_s,
    pos,
    dpos,
    omega,
    inv_sin,
    q0,
    q1,
    t_vl,
    R_vl,
    intensities,
    first_scan,
    out_t,
    out_xyz,
    out_range,
    out_bearing,
    out_intensity,
    out_scan,
    out_beam,
    counts,
    gap,
    span,
):
    """Register the beams of a block (S scans of B beams): the usable ones go to the
    out_ arrays (ingest.register.POINT_COLUMNS), in scan-major order; the others are
    counted in ``counts`` by reason (ingest.register.RANGE_REASONS, then TIME_REASONS).
    ``no_return`` is NaN when the source has no such value; ``no_return_at_max``: a
    range of range_max itself is no echo. ``gap`` gets the pose times
    around the first pose gap met (NaN if none), ``span`` the first and last beam time.
    Returns the number of usable beams."""
    n_scans, n_beams = ranges.shape
    n = pose_t.size
    m = 0
    t_lo, t_hi = np.inf, -np.inf
    gap[0] = np.nan
    gap[1] = np.nan
    # Each beam's bearing and its cosine and sine, made again only for a scan whose
    # angles differ from the one before (scans of a block mostly share them).
    bearing = np.empty(n_beams)
    cos_b = np.empty(n_beams)
    sin_b = np.empty(n_beams)
    a_min, a_inc = np.nan, np.nan
    for s in range(n_scans):
        if not (angle_min[s] == a_min and angle_inc[s] == a_inc):
            a_min, a_inc = angle_min[s], angle_inc[s]
            for i in range(n_beams):
                b = a_min + a_inc * i
                bearing[i] = b
                cos_b[i] = math.cos(b)
                sin_b[i] = math.sin(b)
        k = -1  # the pose interval of the scan's last located beam
        for i in range(n_beams):
            tq = t_ins[s] + (i % interlace) * mirror_s + time_inc[s] * i
            t_lo = min(t_lo, tq)
            t_hi = max(t_hi, tq)
            r = ranges[s, i]
            if not np.isfinite(r):
                counts[0] += 1
                continue
            if r <= 0:
                counts[1] += 1
                continue
            if (not math.isnan(no_return) and abs(r - no_return) <= 1e-4) or (
                no_return_at_max and r >= range_max[s]
            ):
                counts[2] += 1
                continue
            if r > range_max[s]:
                counts[3] += 1
                continue
            if r < range_min[s]:
                counts[4] += 1
                continue
            if tq < pose_t[0] or tq > pose_t[n - 1]:
                counts[5] += 1
                continue
            # The last pose at or before tq (searchsorted right, less one), within
            # [0, n - 2]: from the scan's previous beam, a step or two away.
            if k < 0:
                k = np.searchsorted(pose_t, tq, side="right") - 1
            while k + 1 < n and pose_t[k + 1] <= tq:
                k += 1
            while k > 0 and pose_t[k] > tq:
                k -= 1
            j = min(k, n - 2)
            t0 = pose_t[j]
            t1 = pose_t[j + 1]
            dt = t1 - t0
            if dt > max_gap_s and not (tq == t0 or tq == t1):
                counts[6] += 1
                if math.isnan(gap[0]):
                    gap[0] = t0
                    gap[1] = t1
                continue
            f = (tq - t0) / (dt if dt > 0 else 1.0)
            f = min(max(f, 0.0), 1.0)
            om = omega[j]
            w1 = math.sin(f * om) * inv_sin[j]
            w0 = math.sin((1.0 - f) * om) * inv_sin[j]
            qx = w0 * q0[j, 0] + w1 * q1[j, 0]
            qy = w0 * q0[j, 1] + w1 * q1[j, 1]
            qz = w0 * q0[j, 2] + w1 * q1[j, 2]
            qw = w0 * q0[j, 3] + w1 * q1[j, 3]
            rc = r * cos_b[i]
            rs = r * sin_b[i]
            vx = t_vl[0] + rc * R_vl[0, 0] + rs * R_vl[0, 1]
            vy = t_vl[1] + rc * R_vl[1, 0] + rs * R_vl[1, 1]
            vz = t_vl[2] + rc * R_vl[2, 0] + rs * R_vl[2, 1]
            tx = 2.0 * (qy * vz - qz * vy)
            ty = 2.0 * (qz * vx - qx * vz)
            tz = 2.0 * (qx * vy - qy * vx)
            out_xyz[m, 0] = pos[j, 0] + f * dpos[j, 0] + vx + qw * tx + (qy * tz - qz * ty)
            out_xyz[m, 1] = pos[j, 1] + f * dpos[j, 1] + vy + qw * ty + (qz * tx - qx * tz)
            out_xyz[m, 2] = pos[j, 2] + f * dpos[j, 2] + vz + qw * tz + (qx * ty - qy * tx)
            out_t[m] = tq
            out_range[m] = r
            out_bearing[m] = bearing[i]
            out_intensity[m] = intensities[s, i]
            out_scan[m] = first_scan + s
            out_beam[m] = i
            m += 1
    span[0] = t_lo
    span[1] = t_hi
    return m
