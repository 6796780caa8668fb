"""The robot's sections of `configs/aamr.toml`: the robot, its footprint, its tyres
and how its body follows the terrain (the contact modes)."""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import Field, PrivateAttr, model_validator

from .base import Vec2, Vec3, Wheel2, _Model


class RobotConfig(_Model):
    width_m: float = Field(1.0, gt=0.05, le=10.0)
    # A wheeled robot: from a 1 kg laboratory rover to a 10 t field machine.
    mass_kg: float = Field(100.0, ge=1.0, le=10_000.0)
    # Principal moments about x, y, z of E^R: each at most M D^2 (AamrConfig: D the
    # robot's extent) and no one larger than the other two together.
    inertia_kg_m2: Vec3 = [8.42, 0.17, 8.42]
    u_max_m_s: float = Field(0.10, gt=0.0, le=10.0)
    # The legs' acceleration limit (robot.actuator); None: the paper's plant (each leg's
    # rate steps to the command, the legs quasi-static in the wrench).
    a_max_m_s2: float | None = Field(None, gt=0.0, le=1000.0)
    stroke_min_m: float = Field(0.30, ge=0.0, le=10.0)
    stroke_max_m: float = Field(0.90, gt=0.0, le=10.0)
    h_star_m: float = Field(0.60, gt=0.0, le=10.0)
    d0_m: Vec2 = [0.60, 0.60]

    @model_validator(mode="after")
    def _check(self) -> RobotConfig:
        if self.stroke_max_m <= self.stroke_min_m:
            raise ValueError("stroke_max_m must be greater than stroke_min_m")
        for d in self.d0_m:
            if not self.stroke_min_m <= d <= self.stroke_max_m:
                raise ValueError(
                    f"d0_m entries must lie in the leg stroke "
                    f"[{self.stroke_min_m}, {self.stroke_max_m}] m"
                )
        if any(i <= 0 for i in self.inertia_kg_m2):
            raise ValueError("inertia_kg_m2 entries must be positive")
        # The principal moments of a rigid body: I_a + I_b >= I_c (the moments are sums
        # of m (y^2 + z^2) and the like over its mass).
        moments = self.inertia_kg_m2
        for c in range(3):
            a, b = (moments[k] for k in range(3) if k != c)
            if a + b < moments[c] * (1.0 - 1e-9):
                axes = "xyz"
                raise ValueError(
                    f"inertia_kg_m2: no rigid body has these principal moments: "
                    f"I_{axes[c]} = {moments[c]:g} kg m^2 is more than the other two "
                    f"together ({a + b:g} kg m^2; each must be at most the sum of the others)"
                )
        # Level on flat ground h_R = d (eq 7 with d1 = d2 = d): the set point must be a
        # height the legs reach, or every controller misses it by the difference.
        if not self.stroke_min_m <= self.h_star_m <= self.stroke_max_m:
            raise ValueError(
                f"h_star_m {self.h_star_m:g} m is out of the legs' reach: it must lie in "
                f"the stroke [{self.stroke_min_m:g}, {self.stroke_max_m:g}] m"
            )
        return self


class FootprintConfig(_Model):
    wheels_xy_m: list[Wheel2] = Field(
        default_factory=lambda: [[0.15, 0.5], [0.15, -0.5], [-0.15, 0.5], [-0.15, -0.5]],
        min_length=3,
    )
    wheel_radius_m: float = Field(0.15, gt=0.0, le=2.0)
    wheel_width_m: float = Field(0.10, ge=0.0, le=2.0)

    @model_validator(mode="after")
    def _check(self) -> FootprintConfig:
        # The plane z = a x' + b y' + c through the wheels' contacts needs wheels that
        # span an area: on one line (or one point) its roll or pitch is undetermined.
        small, large = principal_spreads(self.wheels_xy_m)
        if small < 1e-6:
            raise ValueError(
                "wheels_xy_m: the wheels lie on one line (or at one point); the terrain "
                "plane under them needs wheels that span an area"
            )
        if small < MIN_FOOTPRINT_RATIO * large:
            raise ValueError(
                f"wheels_xy_m: the wheels lie nearly on one line: their spread across it is "
                f"{small:.4g} m, {small / large:.2%} of the {large:.4g} m along it (at least "
                f"{MIN_FOOTPRINT_RATIO:.0%} is needed for the terrain plane under them)"
            )
        return self

    def span_m(self) -> float:
        """The footprint's size: the largest distance between two wheels' centres plus a
        wheel's diameter."""
        xy = self.wheels_xy_m
        d = max(math.dist(p, q) for p in xy for q in xy)
        return d + 2.0 * self.wheel_radius_m


# The wheels' smaller principal spread must be at least this share of the larger: the
# terrain plane's tilt across the footprint is a height difference over the smaller, and
# a ground error under one wheel turns the plane about the long axis by the inverse of
# the ratio (20 times at 5 %) more than about the short one. A wheeled vehicle's track
# is far more than 5 % of its wheelbase (the paper's robot: 30 %); wheels 1.5 mm off a
# 1 m line (0.2 %) read a roll of 100 deg on a flat lane.
MIN_FOOTPRINT_RATIO = 0.05


def principal_spreads(xy) -> tuple[float, float]:
    """(smaller, larger) RMS distance (m) of the points ``xy`` from their centroid along
    the principal axes of their spread (0 across a line of them)."""
    n = len(xy)
    cx = sum(x for x, _ in xy) / n
    cy = sum(y for _, y in xy) / n
    sxx = sum((x - cx) ** 2 for x, _ in xy) / n
    syy = sum((y - cy) ** 2 for _, y in xy) / n
    sxy = sum((x - cx) * (y - cy) for x, y in xy) / n
    half = (sxx + syy) / 2
    root = math.sqrt(max(half**2 - (sxx * syy - sxy**2), 0.0))
    return math.sqrt(max(half - root, 0.0)), math.sqrt(half + root)


class TyresConfig(_Model):
    """The robot's tyres (robot.tyres), for ``[contact] model = "tyres"``: per wheel (one
    value for every wheel, or one per wheel in footprint.wheels_xy_m's order) the
    vertical stiffness (N/m) and viscous damping (N s/m, a coefficient, not a ratio: the
    modes' damping ratios follow from it, the wheels' positions and the body), and the
    unloaded radius (m; the contact patch follows from it and the static deflection)."""

    stiffness_n_m: float | list[Annotated[float, Field(ge=1e3, le=1e7)]] = Field(
        50_000.0, ge=1e3, le=1e7
    )
    damping_n_s_m: float | list[Annotated[float, Field(gt=0.0, le=1e6)]] = Field(
        220.0, gt=0.0, le=1e6
    )
    unloaded_radius_m: float = Field(0.15, gt=0.0, le=2.0)


CONTACT_MODELS = ("per-mode", "tyres")
# The keys of the modes set one by one: only with model = "per-mode".
PER_MODE_KEYS = (
    "heave_hz",
    "heave_damping_ratio",
    "roll_hz",
    "roll_damping_ratio",
    "pitch_hz",
    "pitch_damping_ratio",
    "tyre_patch_m",
)


class ContactConfig(_Model):
    """How the body follows the terrain plane through its tyres (robot.contact): the
    terrain averaged over the tyres' contact patch, then a base-excited second-order
    mode per degree of freedom; the planar path's derivatives over ``path_window_s``.

    ``model = "per-mode"``: each mode's natural frequency (Hz) and damping ratio and the
    patch (``tyre_patch_m``, along the path) set one by one (not derived from a tyre;
    docs/control.md). ``model = "tyres"``: all of them derived from ``[tyres]``, the
    wheels' positions and the body (robot.tyres); the per-mode keys are then refused."""

    model: Literal["per-mode", "tyres"] = "per-mode"
    heave_hz: float = Field(3.0, gt=0.05, le=100.0)
    heave_damping_ratio: float = Field(0.4, gt=0.0, lt=1.0)
    roll_hz: float = Field(2.4, gt=0.05, le=100.0)
    roll_damping_ratio: float = Field(0.4, gt=0.0, lt=1.0)
    pitch_hz: float = Field(3.0, gt=0.05, le=100.0)
    pitch_damping_ratio: float = Field(0.4, gt=0.0, lt=1.0)
    path_window_s: float = Field(0.5, gt=0.0, le=60.0)
    tyre_patch_m: float = Field(0.15, ge=0.0, le=2.0)
    # The modes derived from [tyres] (robot.tyres.TyreModes; AamrConfig sets it).
    _tyres: Any = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _check(self) -> ContactConfig:
        if self.model == "tyres":
            given = [k for k in PER_MODE_KEYS if k in self.model_fields_set]
            if given:
                raise ValueError(
                    f'{given[0]}: set with model = "tyres", where the modes and the '
                    "patch follow from [tyres] (stiffness_n_m, damping_n_s_m, "
                    'unloaded_radius_m); remove it, or set model = "per-mode"'
                )
        return self

    @property
    def tyres(self):
        """robot.tyres.TyreModes of model = "tyres" (None for "per-mode")."""
        return self._tyres

    def _derived(self):
        if self._tyres is None:
            raise ValueError(
                'contact: model = "tyres" needs the robot and its footprint '
                "(a ContactConfig of an AamrConfig)"
            )
        return self._tyres

    def mode(self, name: str) -> tuple[float, float]:
        """(natural frequency Hz, damping ratio) of the mode ``name`` (heave, roll, pitch)."""
        f, z, _, _ = self.mode_terms(name)
        return f, z

    def mode_terms(self, name: str) -> tuple[float, float, float, float]:
        """(natural frequency Hz, damping ratio, static gain, gravity's share beta) of
        the mode ``name`` (robot.tyres.Mode; gain 1 and beta 0 for "per-mode")."""
        if self.model == "tyres":
            m = self._derived().modes[name]
            return m.f_hz, m.zeta, m.gain, m.beta
        return getattr(self, f"{name}_hz"), getattr(self, f"{name}_damping_ratio"), 1.0, 0.0

    def patch_m(self) -> float:
        """The contact patch the tyres envelop the terrain over (m)."""
        return self._derived().patch_m if self.model == "tyres" else self.tyre_patch_m
