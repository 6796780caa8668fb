"""The INS drift's part of the calibration's 1 sigma (calibrate.drift), against the
residuals of a cloud moved by a known drift and a least-squares solve of its own."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from aamr_pipeline.calibrate import drift
from aamr_pipeline.calibrate.measure import Pairs, residuals


def _scene(rng, m=400, k=8, n_pts=4000, duration=20.0):
    """A cloud with times, pairs of random queries and neighbours (unit normals), and a
    vehicle driving a curve."""
    t = np.sort(rng.uniform(0.0, duration, n_pts))
    xyz = rng.normal(0.0, 3.0, (n_pts, 3))
    q = rng.choice(n_pts, m, replace=False)
    nb = rng.integers(0, n_pts, (m, k))
    normal = rng.normal(size=(m, 3))
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    pt = np.linspace(-1.0, duration + 1.0, 300)
    heading = 0.3 + 0.1 * pt
    pos = np.column_stack([np.cos(heading) * pt, np.sin(heading) * pt, 0.05 * pt])
    return xyz, t, Pairs(q, nb, normal), drift.Trajectory(pt, pos, heading)


def _moved(xyz, t, traj, knot_t, e):
    """The cloud moved by the drift ``e`` (6, K) at the knots: each point by its
    offset, and turned about the vehicle's position by rotations about the level
    roll axis, the level pitch axis and the vertical (rotation vectors, scipy)."""
    e_t = np.array([np.interp(t, knot_t, e[c]) for c in range(6)]).T
    p_v, psi = traj.at(t)
    c, s = np.cos(psi), np.sin(psi)
    x_h = np.column_stack([c, s, np.zeros_like(c)])
    y_h = np.column_stack([-s, c, np.zeros_like(c)])
    z = np.tile([0.0, 0.0, 1.0], (t.size, 1))
    rotvec = e_t[:, 3:4] * x_h + e_t[:, 4:5] * y_h + e_t[:, 5:6] * z
    turned = Rotation.from_rotvec(rotvec).apply(xyz - p_v) + p_v
    return turned + e_t[:, :3]


def test_the_drift_jacobian_is_the_residuals_change_under_a_drift():
    rng = np.random.default_rng(3)
    xyz, t, pairs, traj = _scene(rng)
    kt = drift.knots(t, 1.0)
    Jd = drift.jacobian(xyz, t, pairs, traj, kt)
    e = np.zeros((6, kt.size))
    e[:3] = rng.normal(0.0, 1e-4, (3, kt.size))  # 0.1 mm
    e[3:] = rng.normal(0.0, 1e-6, (3, kt.size))  # 1 microradian
    dr = residuals(_moved(xyz, t, traj, kt, e), pairs) - residuals(xyz, pairs)
    lin = np.einsum("mck,ck->m", Jd, e)
    scale = np.abs(dr).max()
    assert scale > 1e-5
    np.testing.assert_allclose(lin, dr, rtol=0, atol=1e-6 * scale)


def test_the_sensitivity_is_the_weighted_least_squares_step_a_drift_causes():
    """G e is minus the weighted least-squares solution (numpy.linalg.lstsq) of the
    residuals the drift e makes; the covariance is that of the solutions over drifts
    drawn from the Gauss-Markov prior (4000 draws)."""
    rng = np.random.default_rng(4)
    xyz, t, pairs, traj = _scene(rng)
    kt = drift.knots(t, 1.0)
    Jd = drift.jacobian(xyz, t, pairs, traj, kt)
    J = rng.normal(size=(len(pairs), 3))
    w = rng.uniform(0.2, 1.0, len(pairs))
    H = J.T @ (w[:, None] * J)
    prior = drift.DriftPrior((0.02, 0.02, 0.03), 100.0, (3e-4, 3e-4, 7e-4), 60.0)
    cov, G = drift.covariance(J, w, H, Jd, kt, prior)
    e = rng.normal(size=(6, kt.size))
    r = np.einsum("mck,ck->m", Jd, e)
    sw = np.sqrt(w)
    u = np.linalg.lstsq(J * sw[:, None], -r * sw, rcond=None)[0]
    np.testing.assert_allclose(np.einsum("pck,ck->p", G, e), -u, rtol=1e-9, atol=1e-12)
    sig, tau = prior.sigmas_taus()
    n = 4000
    draws = np.empty((n, 6, kt.size))
    for c in range(6):
        C = sig[c] ** 2 * np.exp(-np.abs(kt[:, None] - kt[None, :]) / tau[c])
        draws[:, c] = rng.standard_normal((n, kt.size)) @ np.linalg.cholesky(C).T
    rs = np.einsum("mck,nck->mn", Jd, draws) * sw[:, None]
    us = np.linalg.lstsq(J * sw[:, None], -rs, rcond=None)[0]
    emp = np.cov(us)
    d = np.sqrt(np.diag(cov))
    np.testing.assert_allclose(np.sqrt(np.diag(emp)), d, rtol=0.06)
    np.testing.assert_allclose(emp / np.outer(d, d), cov / np.outer(d, d), atol=0.06)


def test_knots_cover_the_log_and_widen_on_a_long_one():
    short = drift.knots(np.array([2.0, 30.5]), 1.0)
    assert short[0] == 2.0 and short[-1] >= 30.5 and np.allclose(np.diff(short), 1.0)
    long = drift.knots(np.array([0.0, 3600.0]), 1.0)
    assert long.size <= drift.MAX_KNOTS + 1 and long[-1] >= 3600.0
