"""Compiled kernels of the PFC's Gauss-Newton step (numba): the residuals and their
finite-difference Jacobian, the clearance band's rows, the projection onto the speed
bounds and the stroke (control.pfc_kernels_model, re-exported here), the constrained
step's standard form, the linearisation and the line search, and the step problem's
coincident points, segments and warm start.

Each is the NumPy code of control.pfc_problem and control.pfc_numpy (PFC._residuals,
PFC._band_rows, PFC._project, control.qp.lsq_step_daqp's set-up) written out element by
element with the same operations in the same order, without fast-math: the results agree
with the NumPy path to rounding (sums in another order; tests/test_pfc.py compares them).
The NumPy path stays the reference (``[compute] kernels = "numpy"`` runs it). On a
problem of m <= 16 coincident points the NumPy path is a few hundred calls on tiny
arrays, each costing more in the interpreter than in arithmetic; here each is one call.

The kernels are compiled on first use and cached on disk (numba's cache, beside this
file or under NUMBA_CACHE_DIR).
"""

from __future__ import annotations

import math

import numpy as np

from .pfc_kernels_model import (
    DYNAMIC,
    DYNAMIC_TERMS,
    ORIENTATION,
    STATIC,
    _jit,
    band_rows,
    band_violation,
    free_response,
    outputs,
    project,
    residuals,
)

__all__ = [
    "DYNAMIC",
    "DYNAMIC_TERMS",
    "ORIENTATION",
    "STATIC",
    "band_rows",
    "band_violation",
    "choose_points",
    "extrema",
    "free_response",
    "leg_rows",
    "line_search",
    "linearise",
    "outputs",
    "project",
    "residuals",
    "segments",
    "standard_form",
    "warm_start",
]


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
