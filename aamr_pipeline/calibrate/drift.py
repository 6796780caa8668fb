"""The INS's drift in the calibration's 1 sigma.

The measure compares returns registered from poses seconds apart. The INS's error
between those poses (a slowly drifting position and attitude: sensors.ins's
``position_drift_*`` and ``attitude_drift_*``, first-order Gauss-Markov) moves one
pass against the other as a calibration would: a lateral drift between the passes out
and back turns the cloud as the yaw does, one along the lane shifts it as the clock
does. Those errors are correlated over tens of seconds, so the residuals' own scatter
(the Gauss-Newton 1 sigma) does not see them.

The drift is written as values at knots (linear between them): a position offset
d(t) and a small rotation phi(t) about the vehicle's roll, pitch and heading axes,
each component with its Gauss-Markov covariance sigma^2 exp(-|dt| / tau) between
knots. A point-to-plane residual is linear in them (the query's displacement minus
its neighbours' mean, along the plane's normal), J_d; the estimate's sensitivity to
them is G = H^-1 J^T W J_d (the Gauss-Newton step their residuals would cause), and
their share of its covariance G Sigma_d G^T.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .measure import Pairs

MAX_KNOTS = 200  # the knots' spacing grows beyond KNOT_S on logs over 200 s


@dataclass(frozen=True)
class DriftPrior:
    """The INS's drift: position sigma (m, east/north/up) and its correlation time,
    attitude sigma (rad, roll/pitch/heading) and its correlation time; the knots'
    spacing (s)."""

    position_sigma_m: tuple[float, float, float]
    position_tau_s: float
    attitude_sigma_rad: tuple[float, float, float]
    attitude_tau_s: float
    knot_s: float = 1.0

    @classmethod
    def of(cls, ins) -> DriftPrior:
        """From a dataset's sensors.ins (config.InsConfig)."""
        px, py, pz = (float(v) for v in ins.position_drift_sigma_m)
        ar, ap, ah = (float(np.radians(v)) for v in ins.attitude_drift_sigma_deg)
        return cls(
            (px, py, pz),
            float(ins.position_drift_tau_s),
            (ar, ap, ah),
            float(ins.attitude_drift_tau_s),
        )

    def sigmas_taus(self) -> tuple[np.ndarray, np.ndarray]:
        """Per component (x, y, z offset; roll, pitch, heading rotation): sigma, tau."""
        sig = np.array([*self.position_sigma_m, *self.attitude_sigma_rad])
        tau = np.array([self.position_tau_s] * 3 + [self.attitude_tau_s] * 3)
        return sig, tau


@dataclass(frozen=True)
class Trajectory:
    """The vehicle's positions (N, 3; the cloud's frame) and headings (rad) at times t."""

    t: np.ndarray
    position: np.ndarray
    heading: np.ndarray

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.column_stack([np.interp(t, self.t, self.position[:, k]) for k in range(3)])
        return p, np.interp(t, self.t, self.heading)


def trajectory_of(reg) -> Trajectory:
    """The vehicle's positions and headings at the poses of a registration
    (ingest.register.Registration; its interpolator's frame)."""
    ip = reg.interp
    x, y, z, w = ip.q0
    yaw = np.unwrap(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    pos = np.column_stack([ip.px[:-1], ip.py[:-1], ip.pz[:-1]])
    return Trajectory(reg.pose_t[:-1], pos, yaw)


def knots(t: np.ndarray, knot_s: float) -> np.ndarray:
    """Knot times covering ``t``, ``knot_s`` apart (wider on long logs: MAX_KNOTS)."""
    t0, t1 = float(np.min(t)), float(np.max(t))
    step = max(knot_s, (t1 - t0) / (MAX_KNOTS - 1), 1e-9)
    return t0 + step * np.arange(max(2, int(np.ceil((t1 - t0) / step)) + 1))


def jacobian(
    xyz: np.ndarray, t: np.ndarray, pairs: Pairs, traj: Trajectory, knot_t: np.ndarray
) -> np.ndarray:
    """d residual / d drift (M, 6, K) of the pairs' point-to-plane residuals in the
    cloud ``xyz`` at times ``t``, the drift at the knots ``knot_t``: components x, y, z
    (m) and the rotations (rad) about the vehicle's roll axis, its pitch axis (both
    level, along and across its heading) and the vertical."""
    m, k = pairs.neighbours.shape
    n = pairs.normal_ref
    out = np.zeros((m, 6, knot_t.size))
    rows = np.arange(m)
    step = knot_t[1] - knot_t[0]
    roles = [(pairs.query, 1.0)] + [(pairs.neighbours[:, j], -1.0 / k) for j in range(k)]
    for idx, coef in roles:
        ti = t[idx]
        p_v, psi = traj.at(ti)
        axn = np.cross(xyz[idx] - p_v, n)
        c, s = np.cos(psi), np.sin(psi)
        g = np.column_stack(
            [n, axn[:, 0] * c + axn[:, 1] * s, -axn[:, 0] * s + axn[:, 1] * c, axn[:, 2]]
        )
        u = (ti - knot_t[0]) / step
        lo = np.clip(np.floor(u).astype(np.int64), 0, knot_t.size - 2)
        f = np.clip(u - lo, 0.0, 1.0)
        # One entry per row in each assignment (rows are distinct): += adds them all.
        for comp in range(6):
            out[rows, comp, lo] += coef * (1 - f) * g[:, comp]
            out[rows, comp, lo + 1] += coef * f * g[:, comp]
    return out


def covariance(
    J: np.ndarray, w: np.ndarray, H: np.ndarray, Jd: np.ndarray, knot_t: np.ndarray, prior
) -> tuple[np.ndarray, np.ndarray]:
    """The drift's share of the estimate's covariance (P, P; the units of J's columns)
    and the sensitivity G (P, 6, K) of the estimate to the drift at the knots, from the
    residuals' Jacobian ``J`` (M, P), their weights ``w`` (M,), the curvature ``H``
    (J^T W J) and the drift's Jacobian ``Jd`` (M, 6, K)."""
    m, p = J.shape
    G = ((np.linalg.pinv(H) @ (J.T * w[None, :])) @ Jd.reshape(m, -1)).reshape(p, 6, -1)
    sig, tau = prior.sigmas_taus()
    lag = np.abs(knot_t[:, None] - knot_t[None, :])
    cov = np.zeros((p, p))
    for comp in range(6):
        C = sig[comp] ** 2 * np.exp(-lag / tau[comp])
        cov += G[:, comp, :] @ C @ G[:, comp, :].T
    return cov, G


def share(
    xyz: np.ndarray,
    t: np.ndarray,
    pairs: Pairs,
    traj: Trajectory,
    J: np.ndarray,
    w: np.ndarray,
    H: np.ndarray,
    prior: DriftPrior,
) -> np.ndarray:
    """The drift's share of the covariance of an estimate whose residuals (pairs in the
    cloud ``xyz`` at times ``t``) have the Jacobian ``J``, weights ``w`` and curvature
    ``H``."""
    kt = knots(t, prior.knot_s)
    return covariance(J, w, H, jacobian(xyz, t, pairs, traj, kt), kt, prior)[0]
