"""The PFC's prediction model compiled (numba), the kernels control.pfc_kernels' step
is built on: the outputs (h_R, the controlled output, beta) of a configuration on the
previewed terrain, the residuals and their finite-difference Jacobian, the clearance
band's rows and the projection onto the speed bounds and the stroke (control.pfc_problem's
NumPy code written out element by element; control.pfc_kernels says how they agree).

Compiled on first use and cached on disk (numba's cache, beside this file or under
NUMBA_CACHE_DIR).
"""

from __future__ import annotations

import math

import numba

_jit = numba.njit(cache=True, nogil=True)

# Outputs of PFC._outputs, by the objective and the stability prediction.
ORIENTATION, STATIC, DYNAMIC = 0, 1, 2
# The terrain rows the dynamic prediction reads (robot.model.terrain_terms' keys).
DYNAMIC_TERMS = ("gy", "gz", "ny", "nz", "eta0", "spin", "spin2")


@_jit
def _output(mode, d1, d2, terr, i, L, mass):
    """(h_R, controlled output, beta) of configuration (d1, d2) on terrain column i
    (PFC._outputs; beta is 0 for the orientation)."""
    dd = d2 - d1
    if mode == DYNAMIC:
        # robot.model.terrain_tipover
        r2 = dd * dd + L * L
        r = math.sqrt(r2)
        h = 0.5 * L * (d1 + d2) / r
        gy, gz, ny, nz = terr[0, i], terr[1, i], terr[2, i], terr[3, i]
        eta0, spin, spin2 = terr[4, i], terr[5, i], terr[6, i]
        eta_x = eta0 - (spin * (L * L - dd * dd) + spin2 * 2.0 * L * dd) / r2
        fy_t = gy - ny * h
        fz_t = gz - nz * h
        c = mass * L / r
        s = -mass * dd / r
        fy = c * fy_t + s * fz_t
        fz = c * fz_t - s * fy_t
        a = 0.5 * L
        k1 = eta_x / (a * a + d1 * d1)
        k2 = eta_x / (a * a + d2 * d2)
        fy1, fz1 = fy - k1 * d1, fz - k1 * a
        fy2, fz2 = fy - k2 * d2, fz + k2 * a
        g1 = math.atan2(-fy1 * d1 - fz1 * a, fy1 * a - fz1 * d1)
        g2 = math.atan2(fy2 * d2 - fz2 * a, -fy2 * a - fz2 * d2)
        return h, g1 - g2, min(g1, g2)
    # robot.model.clearance and relative_roll
    h = 0.5 * L * (d1 + d2) / math.sqrt(dd * dd + L * L)
    alpha = terr[0, i] + -math.atan(dd / L)
    if mode == ORIENTATION:
        return h, alpha, 0.0
    g1 = math.atan(0.5 * L / d1) + alpha
    g2 = math.atan(0.5 * L / d2) - alpha
    return h, g1 - g2, min(g1, g2)


@_jit
def _errors(mode, d1, d2, terr, i, w, L, mass, h_star, hs):
    """The clearance and output errors of PFC._residuals at one configuration."""
    h, y, beta = _output(mode, d1, d2, terr, i, L, mass)
    e_y = y - w
    if mode != ORIENTATION:
        e_y = e_y / (beta if abs(beta) > 1e-3 else 1e-3)
    return (h - h_star) / hs, e_y


@_jit
def outputs(mode, d1, d2, terr, L, mass, y, beta):
    """PFC._outputs over arrays d1, d2 (n,) and terrain (k, n): the controlled output
    into ``y`` and beta into ``beta`` (n,)."""
    for i in range(d1.size):
        _, y[i], beta[i] = _output(mode, d1[i], d2[i], terr, i, L, mass)


@_jit
def free_response(mode, d1, d2, terr, L, mass, y):
    """The controlled output with the legs held at (d1, d2) over the terrain (k, n): into
    ``y`` (n,) (PFC.problem's free response)."""
    for i in range(y.size):
        _, y[i], _ = _output(mode, d1, d2, terr, i, L, mass)


@_jit
def residuals(u, d, A, terr, w_ref, lam, mode, L, mass, h_star, hs, eps, res, J):
    """PFC._residuals: the residuals (4m,) into ``res`` and, if eps > 0, their
    finite-difference Jacobian (4m, 2m) into ``J``. u (m, 2); terrain (k, m) at the
    coincident points (rows: "roll", or terrain_terms' gy, gz, ny, nz, eta0, spin, spin2)."""
    m = A.shape[0]
    for i in range(m):
        s1 = 0.0
        s2 = 0.0
        for j in range(m):
            s1 += A[i, j] * u[j, 0]
            s2 += A[i, j] * u[j, 1]
        d1 = d[0] + s1
        d2 = d[1] + s2
        eh, ey = _errors(mode, d1, d2, terr, i, w_ref[i], L, mass, h_star, hs)
        res[i] = eh
        res[m + i] = ey
        res[2 * m + i] = lam * u[i, 0]
        res[3 * m + i] = lam * u[i, 1]
        if eps > 0.0:
            eh1, ey1 = _errors(mode, d1 + eps, d2, terr, i, w_ref[i], L, mass, h_star, hs)
            eh2, ey2 = _errors(mode, d1, d2 + eps, terr, i, w_ref[i], L, mass, h_star, hs)
            ah1, ay1 = (eh1 - eh) / eps, (ey1 - ey) / eps
            ah2, ay2 = (eh2 - eh) / eps, (ey2 - ey) / eps
            for j in range(m):
                a = A[i, j]
                J[i, j] = ah1 * a
                J[i, m + j] = ah2 * a
                J[m + i, j] = ay1 * a
                J[m + i, m + j] = ay2 * a
    if eps > 0.0:
        for i in range(2 * m, 4 * m):
            for j in range(2 * m):
                J[i, j] = 0.0
        if lam != 0.0:
            for i in range(m):
                J[2 * m + i, i] = lam
                J[3 * m + i, m + i] = lam


@_jit
def band_rows(u, d, A, T, L, h_star, band, band_only, G, b):
    """PFC._band_rows: the rows (2 (m + 1), 2m) into ``G`` and their bounds into ``b``
    (the band at the m coincident points and the next step, upper ends then lower)."""
    m = A.shape[0]
    k = m + 1
    for i in range(k):
        s1 = 0.0
        s2 = 0.0
        if i < m:
            for j in range(m):
                s1 += A[i, j] * u[j, 0]
                s2 += A[i, j] * u[j, 1]
        else:  # the next step: the first segment's speed for one step
            for j in range(m):
                a = T if j == 0 else 0.0
                s1 += a * u[j, 0]
                s2 += a * u[j, 1]
        d1 = d[0] + s1
        d2 = d[1] + s2
        dd = d2 - d1
        rr = math.sqrt(dd * dd + L * L)
        h = 0.5 * L * (d1 + d2) / rr
        kk = 0.5 * L * (d1 + d2) * dd / math.pow(rr, 3.0)
        c1 = 0.5 * L / rr + kk
        c2 = 0.5 * L / rr - kk
        ghx = 0.0
        for j in range(m):
            a = A[i, j] if i < m else (T if j == 0 else 0.0)
            g1 = c1 * a
            g2 = c2 * a
            G[i, j] = g1
            G[i, m + j] = g2
            G[k + i, j] = -g1
            G[k + i, m + j] = -g2
            ghx += g1 * u[j, 0]
        for j in range(m):
            ghx += G[i, m + j] * u[j, 1]
        off = h - h_star
        slack = band if band_only else max(band, abs(off))
        b[i] = slack - off + ghx
        b[k + i] = slack + off - ghx


@_jit
def project(u, d, span, umax, lo, hi, out):
    """PFC._project: ``u`` (m, 2) into |u| <= u_max and the leg stroke, into ``out``."""
    m = u.shape[0]
    ok = True
    for leg in range(2):
        travel = 0.0
        for j in range(m):
            v = min(max(u[j, leg], -umax), umax)
            out[j, leg] = v
            travel += span[j] * v
            end = d[leg] + travel
            if not (end >= lo and end <= hi):
                ok = False
    if ok:
        return
    for leg in range(2):
        pos = d[leg]
        for j in range(m):
            sp = span[j]
            v = min(max(out[j, leg], (lo - pos) / sp), (hi - pos) / sp)
            out[j, leg] = v
            pos += sp * v


@_jit
def band_violation(u, d, A, T, L, h_star, band, G, b, x, over):
    """PFC._into_band's test: the band's rows (band_only) at ``u`` into ``G``, ``b``,
    x = flat(u), and how far each row is exceeded, G x - b, into ``over``; returns how
    many exceed it by more than 1e-9."""
    m = A.shape[0]
    band_rows(u, d, A, T, L, h_star, band, True, G, b)
    for j in range(m):
        x[j] = u[j, 0]
        x[m + j] = u[j, 1]
    count = 0
    for i in range(G.shape[0]):
        s = 0.0
        for j in range(2 * m):
            s += G[i, j] * x[j]
        over[i] = s - b[i]
        if over[i] > 1e-9:
            count += 1
    return count
