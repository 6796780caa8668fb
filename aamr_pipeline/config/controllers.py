"""`configs/controllers.toml`: the P controllers' and the PFC's settings."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field

from .base import _Model


class ProportionalConfig(_Model):
    kp_1_s: float = Field(20.0, gt=0.0, le=1e4)
    stability_wrench: Literal["measured", "static"] = "measured"


class PfcConfig(_Model):
    alpha: float = Field(0.15, gt=0.0, lt=1.0)
    # Eq 20's pole as the closed-loop time constant tau (s): alpha = exp(-T / tau) per
    # step T. When set, it replaces ``alpha`` (which is per step).
    reference_tau_s: float | None = Field(None, gt=0.0, le=60.0)
    horizon_orientation_s: float = Field(3.0, gt=0.0, le=60.0)
    horizon_stability_s: float = Field(2.0, gt=0.0, le=60.0)
    lambda_u: float = Field(0.0, ge=0.0, le=1e6)
    coincident_policy: Literal["extrema", "extrema+uniform", "uniform"] = "extrema+uniform"
    uniform_points: int = Field(10, ge=0, le=1000)
    max_points: int = Field(16, ge=1, le=1000)
    min_spacing_s: float = Field(0.20, ge=0.0, le=60.0)
    stability_prediction: Literal["dynamic", "static"] = "dynamic"
    height_scale_m: float = Field(0.02, ge=0.001, le=10.0)
    # |h_R - h*| at every coincident point as a constraint of the optimisation (None:
    # the clearance only in the cost).
    clearance_band_m: float | None = Field(0.02, gt=0.0, le=1.0)

    def alpha_per_step(self, T: float) -> float:
        """Eq 20's alpha for steps of T seconds: ``alpha``, or exp(-T / reference_tau_s)."""
        return self.alpha if self.reference_tau_s is None else math.exp(-T / self.reference_tau_s)


class ControllersConfig(_Model):
    """`configs/controllers.toml`."""

    proportional: ProportionalConfig = ProportionalConfig()
    pfc: PfcConfig = PfcConfig()
