"""Vehicle motion: a gently curving planar path in the lane (or the lane driven out and
back with a U-turn between the passes), a speed profile, and the 6-DoF pose from
settling the vehicle's wheels on the true terrain."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from ..frames import euler_to_matrix, plane_angles
from ..grid import HeightGrid
from ..model.contacts import fit_planes, wheel_contacts
from .terrain import Lane


@dataclass(frozen=True)
class Path:
    """Lateral offset n(s) = amp sin(2 pi s / wavelength + phase) from the lane axis,
    for lane coordinate s in [s_start, s_end]."""

    lane: Lane
    s_start: float
    s_end: float
    amp_m: float = 0.0
    wavelength_m: float = 40.0
    phase: float = 0.0
    step_m: float = 0.005
    # Set by __post_init__: the lane coordinates sampled and their arc lengths.
    _s: np.ndarray = field(init=False, repr=False, compare=False)
    _arc: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        s = np.arange(self.s_start, self.s_end + self.step_m / 2, self.step_m)
        x, y = self.lane.to_enu(s, self.offset(s))
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
        object.__setattr__(self, "_s", s)
        object.__setattr__(self, "_arc", arc)

    def offset(self, s):
        return self.amp_m * np.sin(2 * np.pi * np.asarray(s) / self.wavelength_m + self.phase)

    def slope(self, s):
        k = 2 * np.pi / self.wavelength_m
        return self.amp_m * k * np.cos(k * np.asarray(s) + self.phase)

    @property
    def length_m(self) -> float:
        return float(self._arc[-1])

    def arc_at(self, s):
        return np.interp(s, self._s, self._arc)

    def at_arc(self, arc):
        """ENU x, y and yaw at arc lengths ``arc`` from the path start."""
        s = np.interp(arc, self._arc, self._s)
        x, y = self.lane.to_enu(s, self.offset(s))
        yaw = self.lane.azimuth + np.arctan(self.slope(s))
        return x, y, yaw


@dataclass(frozen=True)
class OutAndBack:
    """The lane driven out and back: out along n = -radius from s_start to s_end, a
    half circle of ``radius_m`` about (s_end, 0) (a U-turn, counter-clockwise), and back
    along n = +radius to s_start. The same interface as :class:`Path`: arc length
    from the path start, ``arc_at`` of a lane coordinate on the out pass."""

    lane: Lane
    s_start: float
    s_end: float
    radius_m: float = 1.0
    step_m: float = 0.005
    # Set by __post_init__: the samples' lane coordinates, headings and arc lengths, and
    # the arc lengths where the turn starts and ends.
    _s: np.ndarray = field(init=False, repr=False, compare=False)
    _n: np.ndarray = field(init=False, repr=False, compare=False)
    _head: np.ndarray = field(init=False, repr=False, compare=False)
    _arc: np.ndarray = field(init=False, repr=False, compare=False)
    turn_arc: tuple[float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        r = self.radius_m
        n_out = max(2, int(np.ceil((self.s_end - self.s_start) / self.step_m)) + 1)
        n_turn = max(8, int(np.ceil(np.pi * r / self.step_m)) + 1)
        s_out = np.linspace(self.s_start, self.s_end, n_out)
        phi = np.linspace(-np.pi / 2, np.pi / 2, n_turn)
        s = np.concatenate([s_out, self.s_end + r * np.cos(phi[1:]), s_out[::-1][1:]])
        n = np.concatenate([np.full(n_out, -r), r * np.sin(phi[1:]), np.full(n_out - 1, r)])
        # Heading in the lane frame, continuous: 0 out, pi back.
        head = np.concatenate([np.zeros(n_out), phi[1:] + np.pi / 2, np.full(n_out - 1, np.pi)])
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(s), np.diff(n)))])
        object.__setattr__(self, "_s", s)
        object.__setattr__(self, "_n", n)
        object.__setattr__(self, "_head", head)
        object.__setattr__(self, "_arc", arc)
        turn = (float(arc[n_out - 1]), float(arc[n_out + n_turn - 2]))
        object.__setattr__(self, "turn_arc", turn)

    @property
    def length_m(self) -> float:
        return float(self._arc[-1])

    def arc_at(self, s):
        """Arc length at lane coordinate ``s`` on the out pass."""
        return np.asarray(s, dtype=float) - self.s_start

    def at_arc(self, arc):
        """ENU x, y and yaw (continuous through the turn) at arc lengths ``arc``."""
        s = np.interp(arc, self._arc, self._s)
        n = np.interp(arc, self._arc, self._n)
        x, y = self.lane.to_enu(s, n)
        return x, y, self.lane.azimuth + np.interp(arc, self._arc, self._head)


@dataclass(frozen=True)
class PassSpeeds:
    """Speed by arc length: ``out_m_s`` on the out pass, ``back_m_s`` on the way back,
    changing smoothly (a cosine ramp) over the turn between arc lengths ``turn_arc``;
    t(arc) integrated numerically on a fine grid of arc lengths."""

    out_m_s: float
    back_m_s: float
    turn_arc: tuple[float, float]
    length_m: float
    step_m: float = 0.002
    # Set by __post_init__: arc lengths on a fine grid and the times they are reached.
    _arc: np.ndarray = field(init=False, repr=False, compare=False)
    _t: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        arc = np.linspace(0.0, self.length_m, max(2, int(self.length_m / self.step_m) + 1))
        a0, a1 = self.turn_arc
        u = np.clip((arc - a0) / max(a1 - a0, 1e-9), 0.0, 1.0)
        v = self.out_m_s + (self.back_m_s - self.out_m_s) * 0.5 * (1 - np.cos(np.pi * u))
        inv = 1.0 / v
        t = np.concatenate([[0.0], np.cumsum(0.5 * (inv[1:] + inv[:-1]) * np.diff(arc))])
        object.__setattr__(self, "_arc", arc)
        object.__setattr__(self, "_t", t)

    def distance(self, t):
        return np.interp(np.asarray(t, dtype=float), self._t, self._arc)

    def duration_for(self, length_m: float) -> float:
        return float(np.interp(length_m, self._arc, self._t))


@dataclass(frozen=True)
class SpeedProfile:
    """v(t) = v0 (1 + eps sin(2 pi t / period + phase)), integrated analytically."""

    v0_m_s: float = 1.0
    eps: float = 0.0
    period_s: float = 11.0
    phase: float = 0.0

    def distance(self, t):
        w = 2 * np.pi / self.period_s
        t = np.asarray(t, dtype=float)
        return self.v0_m_s * (t - self.eps / w * (np.cos(w * t + self.phase) - np.cos(self.phase)))

    def duration_for(self, length_m: float) -> float:
        hi = 2.0 * length_m / (self.v0_m_s * (1 - abs(self.eps))) + 1.0
        return float(brentq(lambda t: float(self.distance(t)) - length_m, 0.0, hi, xtol=1e-12))


def settle(
    grid: HeightGrid,
    x,
    y,
    yaw,
    wheels_xy_m,
    wheel_radius_m,
    wheel_width_m,
    spacing_m: float | None = None,
):
    """Rest a rigid vehicle on the terrain: least-squares plane through its wheel
    contacts. Returns z (plane height at the reference point), roll, pitch, rotation
    matrices (N, 3, 3) and the validity of every pose."""
    _, _, cz, ok = wheel_contacts(
        grid, x, y, yaw, wheels_xy_m, wheel_radius_m, wheel_width_m, spacing_m
    )
    c, normal, valid = fit_planes(wheels_xy_m, cz, ok)
    roll, pitch = plane_angles(normal)
    return c, roll, pitch, euler_to_matrix(roll, pitch, yaw), valid
