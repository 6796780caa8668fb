"""Compiled kernels of the PFC's Gauss-Newton step (numba): the residuals and their
finite-difference Jacobian, the clearance band's rows, the projection onto the speed
bounds and the stroke, and the constrained step's standard form.

Each is control.pfc's NumPy code (PFC._residuals, PFC._band_rows, PFC._project,
control.qp.lsq_step_daqp's set-up) written out element by element with the same
operations in the same order, without fast-math: the results agree with the NumPy path to
rounding (sums in another order; tests/test_pfc.py compares them). The NumPy path stays
the reference (``PFC.reference``). On a problem of m <= 16 coincident points the NumPy
path is a few hundred calls on tiny arrays, each costing more in the interpreter than in
arithmetic; here each is one call.

The kernels are compiled on first use and cached on disk (numba's cache, beside this
file or under NUMBA_CACHE_DIR).
"""

from __future__ import annotations

import math

import numba
import numpy as np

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
def standard_form(x, G, b, umax, tol, upper, lower):
    """control.qp.lsq_step_daqp's bounds of the step: ``upper`` = (u_max - x, b - G x),
    ``lower`` = (-u_max - x, -inf) for the bounds |x + s| <= u_max and the rows
    G (x + s) <= b; False if x violates any of them by more than ``tol`` (1 + |bound|)."""
    n = x.size
    ok = True
    for j in range(n):
        up = umax - x[j]
        lw = -umax - x[j]
        upper[j] = up
        lower[j] = lw
        if up < -tol * (1.0 + umax) or -lw < -tol * (1.0 + umax):
            ok = False
    for i in range(G.shape[0]):
        s = 0.0
        for j in range(n):
            s += G[i, j] * x[j]
        row = b[i] - s
        upper[n + i] = row
        lower[n + i] = -np.inf
        if not (row >= -tol * (1.0 + abs(b[i]))):
            ok = False
    return ok


@_jit
def leg_rows(A, d, stroke_min, stroke_max, G, b):
    """control.pfc.leg_constraints' rows into ``G`` (4m, 2m) and ``b`` (4m,): the stroke's
    upper ends (leg 1, leg 2), then its lower ends."""
    m = A.shape[0]
    n = 2 * m
    for i in range(2 * n):
        for j in range(n):
            G[i, j] = 0.0
    for leg in range(2):
        for i in range(m):
            for j in range(m):
                a = A[i, j]
                G[leg * m + i, leg * m + j] = a
                G[n + leg * m + i, leg * m + j] = -a
            b[leg * m + i] = stroke_max - d[leg]
            b[n + leg * m + i] = d[leg] - stroke_min


@_jit
def linearise(
    u,
    d,
    A,
    terr,
    w_ref,
    lam,
    mode,
    L,
    mass,
    h_star,
    hs,
    eps,
    T,
    band,
    umax,
    tol,
    res,
    J,
    g,
    H,
    reg,
    x,
    G,
    b,
    upper,
    lower,
):
    """One Gauss-Newton step's linearisation at ``u`` (PFC.solve_reference's loop head):
    the residuals and Jacobian (:func:`residuals`), g = J'r, H = J'J + reg I, x = flat(u),
    the band rows (if band > 0) into the rows of ``G``, ``b`` after the stroke's 4m, and
    the QP's bounds (:func:`standard_form`). Returns (x feasible, |r|^2)."""
    m = A.shape[0]
    n = 2 * m
    residuals(u, d, A, terr, w_ref, lam, mode, L, mass, h_star, hs, eps, res, J)
    rows = 4 * m if lam != 0.0 else 2 * m  # the control rows are 0 when lambda_u is
    for p in range(n):
        s = 0.0
        for i in range(4 * m):
            s += J[i, p] * res[i]
        g[p] = s
        for q in range(p, n):
            s = 0.0
            for i in range(rows):
                s += J[i, p] * J[i, q]
            H[p, q] = s
            H[q, p] = s
        H[p, p] += reg
    for j in range(m):
        x[j] = u[j, 0]
        x[m + j] = u[j, 1]
    if band > 0.0:
        k0 = 4 * m
        band_rows(u, d, A, T, L, h_star, band, False, G[k0:], b[k0:])
    cost = 0.0
    for i in range(4 * m):
        cost += res[i] * res[i]
    return standard_form(x, G, b, umax, tol, upper, lower), cost


@_jit
def line_search(
    u,
    step,
    J,
    g,
    cost0,
    step_tol,
    cost_rtol,
    d,
    A,
    terr,
    w_ref,
    lam,
    mode,
    L,
    mass,
    h_star,
    hs,
    span,
    umax,
    lo,
    hi,
    cand,
    res,
):
    """The rest of one Gauss-Newton iteration of PFC.solve_reference after the step
    ``step`` (flat): stop if the step or the cost decrease it promises is negligible
    (returns 0), else backtrack (scales 1, 0.5, 0.25, 0.1) to the first projected
    candidate that lowers the cost, into ``cand``: 1 if found and the iterations go on,
    2 if found and converged, 0 if none."""
    m = A.shape[0]
    n = 2 * m
    big = 0.0
    gs = 0.0
    for p in range(n):
        big = max(big, abs(step[p]))
        gs += g[p] * step[p]
    js2 = 0.0
    for i in range(J.shape[0]):
        s = 0.0
        for p in range(n):
            s += J[i, p] * step[p]
        js2 += s * s
    predicted = -(2.0 * gs + js2)
    if big < step_tol or predicted < cost_rtol * cost0:
        return 0
    trial = np.empty((m, 2))
    cost1 = 0.0
    found = False
    for scale in (1.0, 0.5, 0.25, 0.1):
        for j in range(m):
            trial[j, 0] = u[j, 0] + scale * step[j]
            trial[j, 1] = u[j, 1] + scale * step[m + j]
        project(trial, d, span, umax, lo, hi, cand)
        residuals(cand, d, A, terr, w_ref, lam, mode, L, mass, h_star, hs, 0.0, res, J)
        cost1 = 0.0
        for i in range(4 * m):
            cost1 += res[i] * res[i]
        if cost1 < cost0:
            found = True
            break
    if not found:
        return 0
    moved = 0.0
    for j in range(m):
        moved = max(moved, abs(cand[j, 0] - u[j, 0]), abs(cand[j, 1] - u[j, 1]))
    if moved < step_tol or cost0 - cost1 < cost_rtol * cost0:
        return 2
    return 1


@_jit
def extrema(free, ext, key):
    """control.pfc.coincident_points' extrema of the free response (n + 1,): where the
    increments change sign, zero increments skipped, into ``ext`` with their sort keys
    -|free[e] - free[0]| into ``key``; returns how many."""
    last = 0.0  # the sign of the last non-zero increment (0: none yet)
    last_at = 0
    count = 0
    for i in range(free.size - 1):
        inc = free[i + 1] - free[i]
        sgn = 1.0 if inc > 0.0 else (-1.0 if inc < 0.0 else 0.0)
        if sgn == 0.0:
            continue
        if last != 0.0 and sgn != last:
            ext[count] = last_at + 1
            key[count] = -abs(free[last_at + 1] - free[0])
            count += 1
        last = sgn
        last_at = i
    return count


@_jit
def choose_points(n, candidates, max_points, min_spacing, out):
    """control.pfc.coincident_points' choice: the end of the horizon n, then the
    ``candidates`` in order while fewer than ``max_points``, each in [1, n] and at least
    ``min_spacing`` from those chosen, into ``out`` sorted; returns how many."""
    taken = np.zeros(n + 1 + min_spacing, dtype=np.bool_)
    for i in range(max(0, n - min_spacing + 1), taken.size):
        taken[i] = True
    out[0] = n
    count = 1
    for p in candidates:
        if count >= max_points:
            break
        if 1 <= p <= n and not taken[p]:
            out[count] = p
            count += 1
            for i in range(max(0, p - min_spacing + 1), min(p + min_spacing, taken.size)):
                taken[i] = True
    out[:count].sort()
    return count


@_jit
def warm_start(prev, starts, lengths, out):
    """PFC.warm_start: the previous per-step profile ``prev`` (N, 2) shifted one step
    (the last held), averaged over the segments starting at ``starts`` (m,) of
    ``lengths`` steps, into ``out`` (m, 2)."""
    N = prev.shape[0]
    m = starts.size
    for leg in range(2):
        for i in range(m):
            s = 0.0
            end = starts[i + 1] if i + 1 < m else N
            for t in range(starts[i], end):
                s += prev[min(t + 1, N - 1), leg]
            out[i, leg] = s / lengths[i]


@_jit
def segments(pts, T, alpha, y0, rows, starts, lengths, A, w_ref, terr):
    """PFC.problem's arrays for the coincident points ``pts`` (m,): the segments'
    ``starts`` and ``lengths``, ``A`` (control.pfc.segment_map), the reference ``w_ref``
    (eq 20 with r = 0, from the output y0 now) and the terrain ``rows`` (k, N + 1) at the
    points into ``terr`` (k, m)."""
    m = pts.size
    for i in range(m):
        starts[i] = pts[i - 1] if i > 0 else 0
        lengths[i] = pts[i] - starts[i]
        w_ref[i] = -math.pow(alpha, float(pts[i])) * (0.0 - y0)
        for r in range(rows.shape[0]):
            terr[r, i] = rows[r, pts[i]]
    for i in range(m):
        for j in range(m):
            A[i, j] = float(lengths[j]) * T if j <= i else 0.0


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
