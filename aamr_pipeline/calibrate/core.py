"""The laser's clock offset, boresight and lever arm from the log itself.

A subsample of the scans is registered (ingest.register.register_block, the compiled
core) under candidate calibrations theta = (time_offset_s, mount roll, pitch, yaw,
mount x, y, z); the cost is the sum of robust (soft-L1) squared point-to-plane
residuals of pairs made between returns seen at least ``min_gap_s`` apart
(calibrate.measure). scipy.optimize.least_squares minimises it with the pairs fixed;
the pairs are made again at the new calibration and the minimisation repeated, a few
rounds. 1 sigma from the Gauss-Newton curvature at the optimum (J^T W J, central
differences, scaled by the residuals' own variance). A parameter is constrained when
its 1 sigma is at most its ``resolution``; when one is not, the weakest direction of the
curvature (its eigenvector, in units of the resolutions) names the parameters it mixes,
which are left at their stated values, and the others are estimated again.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import DataError
from ..ingest.register import Registration, register_block
from ..ingest.types import ScanBlock
from . import drift
from .drift import DriftPrior
from .measure import MEASURES, PairRule, Pairs, make_pairs, residuals

# theta, in this order; the groups `--params` names; the units of the scaled problem
# (one unit moves a return by about a millimetre at the laser's ranges) and the 1 sigma
# beyond which a parameter counts as unconstrained.
NAMES = ("time_offset_s", "roll_deg", "pitch_deg", "yaw_deg", "x_m", "y_m", "z_m")
GROUPS = {"offset": (0,), "boresight": (1, 2, 3), "lever": (4, 5, 6)}
SCALE = np.array([1e-3, 0.01, 0.01, 0.01, 1e-3, 1e-3, 1e-3])
RESOLUTION = np.array([1e-3, 0.02, 0.02, 0.02, 0.005, 0.005, 0.005])
MAX_OFFSET_SEARCH_S = 0.25  # the clock offset may move this far from its stated value
MIN_PAIRS = 500  # fewer pairs than this: the log does not overlap itself
FD_STEP = 0.25  # finite-difference step, scaled units
WEAK_SHARE = 0.3  # a parameter whose share of the weakest direction exceeds this is weak


@dataclass(frozen=True)
class CalibrationOptions:
    """What is estimated (a subset of GROUPS) and how: the measure, the subsample (every
    ``scan_step``-th scan, at most ``max_points`` returns), the pairs, the robust loss
    scale and the rounds of re-pairing."""

    params: tuple[str, ...] = ("offset", "boresight", "lever")
    measure: str = "plane"
    scan_step: int | None = None
    max_points: int = 250_000
    rule: PairRule = PairRule()
    loss_scale_m: float = 0.02
    rounds: int = 12
    iterations: int = 4

    def __post_init__(self) -> None:
        bad = [p for p in self.params if p not in GROUPS]
        if bad or not self.params:
            raise DataError(
                f"--params: {','.join(bad) or 'nothing'}: choose from {', '.join(GROUPS)}"
            )
        if self.measure not in MEASURES:
            raise DataError(f"--measure: {self.measure!r}: choose from {', '.join(MEASURES)}")

    @property
    def free(self) -> np.ndarray:
        return np.array(sorted(i for g in self.params for i in GROUPS[g]))


@dataclass
class Problem:
    """The subsampled scans and a registration to vary: the stated calibration
    ``theta0`` and the poses (positions about ``centre``, for precision)."""

    block: ScanBlock
    reg: Registration
    theta0: np.ndarray
    centre: np.ndarray
    drift: DriftPrior | None = None
    n_points: int = 0
    scan_beam: tuple = ()

    def cloud(self, theta: np.ndarray, block: ScanBlock | None = None):
        """The returns (N, 3) about ``centre`` and their times of ``block`` (default:
        the whole subsample) under calibration ``theta``."""
        from ..frames import euler_to_matrix

        reg = replace(
            self.reg,
            t_vl=np.asarray(theta[4:7], dtype=float),
            R_vl=euler_to_matrix(*np.radians(theta[1:4])),
            clock=replace(self.reg.clock, offset_s=float(theta[0])),
        )
        r = register_block(self.block if block is None else block, reg, compiled=True)
        p = r.points
        if block is None:
            if self.n_points and r.n_points != self.n_points:
                raise RuntimeError("calibrate: the subsample's returns changed with theta")
            self.n_points = r.n_points
            self.scan_beam = (p["scan"], p["beam"])
        return np.column_stack([p["x"], p["y"], p["z"]]), p["t"]

    def restricted(self, keep: np.ndarray) -> ScanBlock:
        """The subsample with only the returns ``keep`` (sorted indices into its cloud)
        left: the others get no range, so the compiled core skips them and the cloud
        of the block holds the kept returns in their order."""
        s, b = self.scan_beam
        ranges = np.full(self.block.ranges.shape, np.nan)
        ranges[s[keep], b[keep]] = self.block.ranges[s[keep], b[keep]]
        return replace(self.block, ranges=ranges)


@dataclass
class Estimate:
    """The outcome: theta, 1 sigma per parameter (NaN where not estimated; the
    residuals' scatter and the INS's drift together) and the drift's part of it,
    whether the log constrains each, the correlation of the estimated ones, the measure
    at the stated and the estimated calibration."""

    theta: np.ndarray
    sigma: np.ndarray
    sigma_drift: np.ndarray
    constrained: np.ndarray
    estimated: np.ndarray
    correlation: np.ndarray
    before: dict
    after: dict
    weak: list[dict] = field(default_factory=list)
    rounds: list[dict] = field(default_factory=list)
    timings: dict = field(default_factory=dict)


def subsample(
    blocks: list[ScanBlock], reg: Registration, opts: CalibrationOptions
) -> tuple[ScanBlock, int]:
    """Every ``scan_step``-th scan (chosen so at most ``max_points`` beams are kept)
    whose beams stay inside the pose span under any clock offset searched; one block."""
    n_scans = sum(len(b) for b in blocks)
    n_beams = blocks[0].ranges.shape[1] if blocks else 0
    if n_scans == 0 or n_beams == 0:
        raise DataError("calibrate: the log has no laser scans")
    step = opts.scan_step or max(1, int(np.ceil(n_scans * n_beams / opts.max_points)))
    parts: dict[str, list[np.ndarray]] = {
        k: [] for k in ("stamps", "ranges", "intensities", "angle_min")
    }
    parts |= {k: [] for k in ("angle_increment", "time_increment", "range_min", "range_max")}
    lo = reg.pose_t[0] + MAX_OFFSET_SEARCH_S
    first = 0
    for b in blocks:
        sel = np.flatnonzero((b.first_scan + np.arange(len(b))) % step == 0)
        t0 = reg.clock.to_ins(b.stamps[sel])
        t1 = t0 + np.abs(b.time_increment[sel]) * n_beams + reg.mirror_period_s * reg.interlace
        hi = reg.pose_t[-1] - MAX_OFFSET_SEARCH_S
        sel = sel[(t0 >= lo) & (t1 <= hi)]
        for k in parts:
            parts[k].append(getattr(b, k)[sel])
    block = ScanBlock(**{k: np.concatenate(v) for k, v in parts.items()}, first_scan=first)
    if len(block) == 0:
        raise DataError("calibrate: no laser scan lies inside the INS span")
    return block, step


def _scaled(problem: Problem, free: np.ndarray, pairs: Pairs, measure: str):
    """The residual function of the scaled free parameters u (theta = theta0 + u SCALE),
    registering only the returns the pairs use."""
    keep = np.unique(np.concatenate([pairs.query, pairs.neighbours.ravel()]))
    block = problem.restricted(keep)
    local = Pairs(
        np.searchsorted(keep, pairs.query),
        np.searchsorted(keep, pairs.neighbours),
        pairs.normal_ref,
    )

    def theta_of(u: np.ndarray) -> np.ndarray:
        th = problem.theta0.copy()
        th[free] += u * SCALE[free]
        return th

    def fun(u: np.ndarray) -> np.ndarray:
        xyz, _ = problem.cloud(theta_of(u), block)
        return residuals(xyz, local, measure)

    return fun, theta_of


def _bounds(free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scaled bounds of the search: +-0.25 s, +-5 deg, +-0.5 m about the stated values."""
    lim = np.array([MAX_OFFSET_SEARCH_S, 5.0, 5.0, 5.0, 0.5, 0.5, 0.5]) / SCALE
    return -lim[free], lim[free]


def curvature(fun, u: np.ndarray, loss_scale: float):
    """(H = J^T W J, residual variance s^2, J, w) at ``u`` by central differences in
    the scaled units, W = diag(w) the soft-L1 loss's weights of the residuals."""
    r0 = fun(u)
    J = _central(fun)(u)
    z = (r0 / loss_scale) ** 2
    w = 1.0 / np.sqrt(1.0 + z)
    H = J.T @ (w[:, None] * J)
    dof = max(r0.size - u.size, 1)
    s2 = float(np.sum(w * r0**2) / dof)
    return H, s2, J, w


def _solve(problem: Problem, free: np.ndarray, u: np.ndarray, opts: CalibrationOptions, log):
    """Rounds of pairing and a few least-squares iterations over the ``free``
    parameters from ``u``, until a round moves them less than a tenth of a unit;
    returns (theta, fun, u, pairs of the last round)."""
    from scipy.optimize import least_squares

    lo, hi = _bounds(free)
    for k in range(opts.rounds):
        th = problem.theta0.copy()
        th[free] += u * SCALE[free]
        xyz, t = problem.cloud(th)
        pairs = make_pairs(xyz, t, opts.rule)
        if len(pairs) < MIN_PAIRS:
            raise DataError(
                f"calibrate: only {len(pairs)} returns were seen twice at the candidate "
                f"calibration of round {k + 1} (from poses {opts.rule.min_gap_s:g} s apart, "
                f"within {opts.rule.radius_m:g} m): the log hardly overlaps itself"
            )
        fun, theta_of = _scaled(problem, free, pairs, opts.measure)
        res = least_squares(
            fun,
            u,
            jac=_central(fun),
            bounds=(lo, hi),
            loss="soft_l1",
            f_scale=opts.loss_scale_m,
            x_scale=1.0,
            method="trf",
            max_nfev=opts.iterations,
        )
        step = float(np.abs(res.x - u).max()) if u.size else 0.0
        u = res.x
        log.append(
            {
                "round": k + 1,
                "free": [NAMES[i] for i in free],
                "pairs": len(pairs),
                "evaluations": int(res.nfev),
                "cost": float(res.cost),
                "step_units": step,
            }
        )
        if step < 0.1:
            break
    return theta_of(u), fun, u, pairs


def _central(fun, h: float = FD_STEP):
    """The Jacobian of ``fun`` by central differences of ``h`` scaled units: wider than
    the rounding of the poses' interpolation, narrower than the cost's curvature."""

    def jac(u: np.ndarray, *_) -> np.ndarray:
        cols = []
        for j in range(u.size):
            e = np.zeros_like(u)
            e[j] = h
            cols.append((fun(u + e) - fun(u - e)) / (2 * h))
        return np.column_stack(cols)

    return jac


def summary_of(r: np.ndarray, pairs: int) -> dict:
    a = np.abs(r)
    return {
        "pairs": int(pairs),
        "median_point_to_plane_m": float(np.median(a)) if a.size else None,
        "p90_point_to_plane_m": float(np.quantile(a, 0.9)) if a.size else None,
    }


def measure_at(problem: Problem, theta: np.ndarray, rule: PairRule) -> dict:
    """The point-to-plane measure of the cloud under ``theta``, pairs made in it."""
    xyz, t = problem.cloud(theta)
    pairs = make_pairs(xyz, t, rule)
    return (
        summary_of(residuals(xyz, pairs, "plane"), len(pairs))
        if len(pairs)
        else {
            "pairs": 0,
            "median_point_to_plane_m": None,
            "p90_point_to_plane_m": None,
        }
    )


def estimate(problem: Problem, opts: CalibrationOptions) -> Estimate:
    """Minimise the measure over the chosen parameters; those the log does not
    constrain are found from the curvature and left at their stated values."""
    import time

    t0 = time.perf_counter()
    xyz, _ = problem.cloud(problem.theta0)
    problem.n_points = len(xyz)
    before = measure_at(problem, problem.theta0, opts.rule)
    if before["pairs"] < MIN_PAIRS:
        return _unpaired(problem, opts, before, t0)
    free = opts.free
    weak: list[dict] = []
    rounds: list[dict] = []
    n = len(NAMES)
    u = np.zeros(free.size)
    while True:
        theta, fun, u, pairs = _solve(problem, free, u, opts, rounds)
        H, s2, J, w = curvature(fun, u, opts.loss_scale_m)
        cov = _inverse(H) * s2
        sig = np.sqrt(np.maximum(np.diag(cov), 0.0)) * SCALE[free]
        bad = ~(sig <= RESOLUTION[free])
        if not bad.any():
            break
        out, direction = _weakest(H, s2, free)
        weak.append(direction)
        # Those left at their stated values; the others go on from where they are.
        free, u = free[~out], u[~out]
        if free.size == 0:
            break
    cov_drift = _drift_cov(problem, theta, pairs, J, w, H) if free.size else np.zeros((0, 0))
    sigma, constrained, corr = _spread(free, cov + cov_drift)
    sigma_drift = _spread(free, cov_drift)[0]
    if not free.size:
        theta = problem.theta0.copy()
    estimated = np.zeros(n, bool)
    estimated[opts.free] = True
    after = measure_at(problem, theta, opts.rule)
    return Estimate(
        theta,
        sigma,
        sigma_drift,
        constrained,
        estimated,
        corr,
        before,
        after,
        weak,
        rounds,
        {"estimate_s": time.perf_counter() - t0},
    )


def _unpaired(problem: Problem, opts: CalibrationOptions, before: dict, t0: float) -> Estimate:
    """The estimate of a log with too little of the ground seen twice: nothing is
    constrained (a single pass), every parameter at its stated value."""
    import time

    n = len(NAMES)
    free = opts.free
    estimated = np.zeros(n, bool)
    estimated[free] = True
    weak = [
        {
            "parameters": [NAMES[i] for i in free],
            "reason": f"only {before['pairs']} returns were seen twice (from poses "
            f"{opts.rule.min_gap_s:g} s or more apart, within {opts.rule.radius_m:g} m; "
            f"{MIN_PAIRS} needed): the log does not overlap itself",
        }
    ]
    return Estimate(
        problem.theta0.copy(),
        np.full(n, np.nan),
        np.full(n, np.nan),
        np.zeros(n, bool),
        estimated,
        np.full((n, n), np.nan),
        before,
        before,
        weak,
        [],
        {"estimate_s": time.perf_counter() - t0},
    )


def _weakest(H: np.ndarray, s2: float, free: np.ndarray) -> tuple[np.ndarray, dict]:
    """The weakest direction of the curvature in units of the resolutions: the
    parameters it mixes (a mask over ``free``) and its record."""
    D = RESOLUTION[free] / SCALE[free]
    Hs = H / s2 * np.outer(D, D)
    w, v = np.linalg.eigh(Hs)
    share = v[:, 0] ** 2
    out = (share >= WEAK_SHARE) | (share == share.max())
    return out, {
        "parameters": [NAMES[i] for i in free[out]],
        "direction": {NAMES[i]: float(c) for i, c in zip(free, v[:, 0], strict=True)},
        "sigma_in_resolutions": float(1.0 / np.sqrt(max(w[0], 1e-300))),
    }


def _drift_cov(problem: Problem, theta, pairs: Pairs, J, w, H) -> np.ndarray:
    """The INS drift's share of the estimate's covariance (scaled units; zero without
    a drift prior): calibrate.drift, on the pairs of the last round."""
    if problem.drift is None:
        return np.zeros_like(H)
    xyz, t = problem.cloud(theta)
    return drift.share(xyz, t, pairs, drift.trajectory_of(problem.reg), J, w, H, problem.drift)


def _spread(free: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """1 sigma (physical units), constrained and the correlation of every parameter
    from the covariance ``cov`` of the ``free`` ones in scaled units (NaN, False and
    NaN elsewhere)."""
    n = len(NAMES)
    sigma = np.full(n, np.nan)
    constrained = np.zeros(n, bool)
    corr = np.full((n, n), np.nan)
    if free.size:
        sigma[free] = np.sqrt(np.maximum(np.diag(cov), 0.0)) * SCALE[free]
        constrained[free] = True
        d = np.sqrt(np.maximum(np.diag(cov), 1e-300))
        corr[np.ix_(free, free)] = cov / np.outer(d, d)
    return sigma, constrained, corr


def _inverse(H: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return np.linalg.pinv(H)


def cost_profile(
    problem: Problem,
    theta: np.ndarray,
    pairs_theta: np.ndarray,
    opts: CalibrationOptions,
    spans: np.ndarray | None = None,
    n: int = 11,
) -> dict:
    """The cost (mean soft-L1 of the point-to-plane residuals, pairs made at
    ``pairs_theta``) along each parameter around ``theta``: {name: (values, costs)}."""
    xyz, t = problem.cloud(pairs_theta)
    pairs = make_pairs(xyz, t, opts.rule)
    spans = spans if spans is not None else 6 * RESOLUTION
    f = opts.loss_scale_m
    out = {}
    for i, name in enumerate(NAMES):
        vals = theta[i] + np.linspace(-spans[i], spans[i], n)
        costs = []
        for v in vals:
            th = theta.copy()
            th[i] = v
            r = residuals(problem.cloud(th)[0], pairs, opts.measure)
            costs.append(float(np.mean(2 * f**2 * (np.sqrt(1 + (r / f) ** 2) - 1))))
        out[name] = (vals, np.array(costs))
    return out
