"""Procedural true terrain: a plane, multi-scale roughness and scenario features.

The terrain is an analytic function of ENU (x, y), defined in a lane frame (s along the
lane, n to its left). Sampled on a fine grid it is the truth: the laser is ray-cast
into the triangulated grid and the true contacts are taken on the same grid.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..grid import HeightGrid


@dataclass(frozen=True)
class Lane:
    """A straight lane: origin (ENU m) at s = 0, azimuth (rad, CCW from east)."""

    x0: float
    y0: float
    azimuth: float

    def to_lane(self, x, y):
        c, s = np.cos(self.azimuth), np.sin(self.azimuth)
        dx = np.asarray(x, dtype=float) - self.x0
        dy = np.asarray(y, dtype=float) - self.y0
        return c * dx + s * dy, -s * dx + c * dy

    def to_enu(self, s_lane, n_lane):
        c, s = np.cos(self.azimuth), np.sin(self.azimuth)
        s_lane = np.asarray(s_lane, dtype=float)
        n_lane = np.asarray(n_lane, dtype=float)
        return self.x0 + c * s_lane - s * n_lane, self.y0 + s * s_lane + c * n_lane


@dataclass(frozen=True)
class Roughness:
    """Sum of cosines A_k cos(k_k . p + phi_k) about the lane origin."""

    kx: np.ndarray
    ky: np.ndarray
    amp: np.ndarray
    phase: np.ndarray

    @staticmethod
    def none() -> Roughness:
        z = np.zeros(0)
        return Roughness(z, z, z, z)

    @staticmethod
    def random(
        rng: np.random.Generator,
        n: int = 40,
        rms_m: float = 0.04,
        lam_min: float = 0.3,
        lam_max: float = 25.0,
        beta: float = 1.0,
    ) -> Roughness:
        """Wavelengths log-uniform in [lam_min, lam_max], amplitude ~ lambda^beta,
        scaled to a total height RMS of ``rms_m``."""
        lam = np.exp(rng.uniform(np.log(lam_min), np.log(lam_max), n))
        ang = rng.uniform(0, 2 * np.pi, n)
        amp = lam**beta
        amp *= rms_m / np.sqrt(0.5 * np.sum(amp**2))
        k = 2 * np.pi / lam
        return Roughness(k * np.cos(ang), k * np.sin(ang), amp, rng.uniform(0, 2 * np.pi, n))

    def __call__(self, dx, dy):
        out = np.zeros(np.broadcast(dx, dy).shape)
        for kx, ky, a, p in zip(self.kx, self.ky, self.amp, self.phase, strict=True):
            out += a * np.cos(kx * dx + ky * dy + p)
        return out


def smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


@dataclass(frozen=True)
class BankFeature:
    """A bank crossing the lane: its left side rises, then slopes back down; optionally
    its right side sinks into a hollow at the same time (a change of camber).

    height = amp * E(s - obliquity n) * (sigma(n) - hollow_ratio (1 - sigma(n))) with
    sigma(n) = (1 + tanh(n / width_n)) / 2: the full ``amp`` on the left of the lane and
    ``-hollow_ratio * amp`` on its right. E rises over ``onset_m`` from ``s_on``, holds up
    to ``s_plateau_end`` and falls over ``taper_m`` (gently, so the laser sees down the far
    side: a bank that dropped away from the laser would cast an occlusion shadow right
    under the wheels). The rise is a smoothstep (``face_power`` None: gentle at both
    ends) or ((s - s_on) / onset_m) ** face_power: a face that steepens up to a crest
    (face_power > 1), the profile of a bank a wheel climbs and tops, its crest rounded
    by averaging the rise over ``crest_m`` (a moving average, in closed form). The
    footprint's roll
    is about atan(amp * (1 + hollow_ratio) tanh(half track / width_n) / (2 half track)),
    so ``amp`` sets the peak roll.
    """

    amp_m: float
    s_on: float
    onset_m: float
    s_plateau_end: float
    taper_m: float
    width_n: float = 1.2
    obliquity: float = 0.0
    face_power: float | None = None
    crest_m: float = 0.0
    hollow_ratio: float = 0.0

    def _power_integral(self, x):
        """Integral from -inf to x of the clipped power rise (in units of onset_m)."""
        p = self.face_power
        c = np.clip(x, 0.0, 1.0)
        return c ** (p + 1.0) / (p + 1.0) + np.maximum(x - 1.0, 0.0)

    def envelope(self, xi):
        x = (xi - self.s_on) / self.onset_m
        if self.face_power is None:
            rise = smoothstep(x)
        elif self.crest_m > 0.0:
            w = 0.5 * self.crest_m / self.onset_m
            rise = (self._power_integral(x + w) - self._power_integral(x - w)) / (2.0 * w)
        else:
            rise = np.clip(x, 0.0, 1.0) ** self.face_power
        fall = np.where(
            xi <= self.s_plateau_end,
            1.0,
            0.5 * (1 + np.cos(np.pi * np.clip((xi - self.s_plateau_end) / self.taper_m, 0, 1))),
        )
        return rise * fall

    def unit(self, s, n):
        side = 0.5 * (1.0 + np.tanh(n / self.width_n))
        return self.envelope(s - self.obliquity * n) * (side - self.hollow_ratio * (1.0 - side))

    def __call__(self, s, n):
        return self.amp_m * self.unit(s, n)


@dataclass(frozen=True)
class Bump:
    """A Gaussian bump (amp > 0) or hollow (amp < 0) in lane coordinates."""

    s: float
    n: float
    amp_m: float
    sigma_s: float
    sigma_n: float

    def __call__(self, s, n):
        return self.amp_m * np.exp(
            -0.5 * (((s - self.s) / self.sigma_s) ** 2 + ((n - self.n) / self.sigma_n) ** 2)
        )


@dataclass
class TerrainModel:
    """True terrain h(x, y) = base + cross slope + roughness + features (ENU m)."""

    lane: Lane
    base_height_m: float = 0.0
    cross_slope_rad: float = 0.0
    along_slope_rad: float = 0.0
    roughness: Roughness = field(default_factory=Roughness.none)
    bank: BankFeature | None = None
    bumps: list[Bump] = field(default_factory=list)
    half_width_m: float = 8.0  # lateral extent of the modelled ground

    def height(self, x, y):
        s, n = self.lane.to_lane(x, y)
        dx = np.asarray(x, dtype=float) - self.lane.x0
        dy = np.asarray(y, dtype=float) - self.lane.y0
        z = self.base_height_m + np.tan(self.cross_slope_rad) * n
        z = z - np.tan(self.along_slope_rad) * s
        if self.roughness.amp.size:
            z = z + self.roughness(dx, dy)
        if self.bank is not None:
            z = z + self.bank(s, n)
        if self.bumps:
            s_lo, s_hi = float(np.min(s)), float(np.max(s))
            for b in self.bumps:
                # A bump is nil beyond 5 sigma: skip the ones away from these points.
                if b.s + 5 * b.sigma_s >= s_lo and b.s - 5 * b.sigma_s <= s_hi:
                    z = z + b(s, n)
        return z


@dataclass(frozen=True)
class GridSpec:
    """The global truth grid, aligned with the lane: node (ix, iy) at lane coordinates
    (s0 + ix cell, n0 + iy cell); shape (ny, nx). Lane-aligned, it stays a thin strip
    for a lane of any length and heading."""

    lane: Lane
    s0: float
    n0: float
    cell_m: float
    nx: int
    ny: int

    @staticmethod
    def covering(
        lane: Lane, s_min: float, s_max: float, half_width_m: float, cell_m: float
    ) -> GridSpec:
        s0 = np.floor(s_min / cell_m) * cell_m
        n0 = -np.ceil(half_width_m / cell_m) * cell_m
        nx = int(np.ceil((s_max - s0) / cell_m - 1e-9)) + 1
        ny = int(round(-2 * n0 / cell_m)) + 1
        return GridSpec(lane, float(s0), float(n0), cell_m, nx, ny)

    def origin_xy(self, i0: int = 0, j0: int = 0) -> tuple[float, float]:
        x, y = self.lane.to_enu(self.s0 + i0 * self.cell_m, self.n0 + j0 * self.cell_m)
        return float(x), float(y)

    def window(self, x, y, pad_m: float = 0.0):
        """Index window (i0, i1, j0, j1) (half-open) of nodes covering ENU points + pad."""
        s, n = self.lane.to_lane(x, y)
        i0 = max(0, int(np.floor((np.min(s) - pad_m - self.s0) / self.cell_m)))
        i1 = min(self.nx, int(np.ceil((np.max(s) + pad_m - self.s0) / self.cell_m)) + 1)
        j0 = max(0, int(np.floor((np.min(n) - pad_m - self.n0) / self.cell_m)))
        j1 = min(self.ny, int(np.ceil((np.max(n) + pad_m - self.n0) / self.cell_m)) + 1)
        return i0, i1, j0, j1


def sample_grid(terrain: TerrainModel, spec: GridSpec, window) -> HeightGrid:
    """The truth grid over an index window (float64 heights), lane-aligned."""
    i0, i1, j0, j1 = window
    s = spec.s0 + np.arange(i0, i1) * spec.cell_m
    n = spec.n0 + np.arange(j0, j1) * spec.cell_m
    S, N = np.meshgrid(s, n)
    X, Y = terrain.lane.to_enu(S, N)
    x0, y0 = spec.origin_xy(i0, j0)
    return HeightGrid(terrain.height(X, Y), x0, y0, spec.cell_m, yaw=terrain.lane.azimuth)
