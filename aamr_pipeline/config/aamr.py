"""`configs/aamr.toml` as one model: its sections and the checks across them."""

from __future__ import annotations

import warnings
from typing import Any

from pydantic import model_validator

from .base import _Model
from .robot import ContactConfig, FootprintConfig, RobotConfig, TyresConfig
from .stages import ComputeConfig, ExportConfig, IngestConfig, SimulationConfig, TerrainConfig


class AamrConfig(_Model):
    """`configs/aamr.toml`: the robot and the paper's parameters."""

    robot: RobotConfig = RobotConfig()
    footprint: FootprintConfig = FootprintConfig()
    contact: ContactConfig = ContactConfig()
    tyres: TyresConfig = TyresConfig()
    terrain: TerrainConfig = TerrainConfig()
    simulation: SimulationConfig = SimulationConfig()
    ingest: IngestConfig = IngestConfig()
    export: ExportConfig = ExportConfig()
    compute: ComputeConfig = ComputeConfig()

    @model_validator(mode="before")
    @classmethod
    def _deprecated_keys(cls, data: Any) -> Any:
        """``[ingest] compiled_core`` (deprecated) read as ``[compute] kernels`` (true:
        "compiled", false: "numpy"), unless [compute] sets kernels itself."""
        ingest = data.get("ingest") if isinstance(data, dict) else None
        if not isinstance(ingest, dict) or "compiled_core" not in ingest:
            return data
        ingest = dict(ingest)
        old = ingest.pop("compiled_core")
        compute = data.get("compute")
        compute = dict(compute) if isinstance(compute, dict) else {}
        warnings.warn(
            "ingest.compiled_core is deprecated: set [compute] kernels "
            '("compiled" or "numpy") instead',
            DeprecationWarning,
            stacklevel=2,
        )
        if isinstance(old, bool):
            compute.setdefault("kernels", "compiled" if old else "numpy")
        else:
            ingest["compiled_core"] = old  # refused as it was: not a boolean
        return {**data, "ingest": ingest, "compute": compute}

    @model_validator(mode="after")
    def _check(self) -> AamrConfig:
        # A body whose mass lies within D of its centre of mass has every moment of
        # inertia at most M D^2 (a thin ring of diameter D has M D^2 / 4): D is the
        # robot's extent, the largest of its legs' spacing, its legs' reach and the
        # footprint's span.
        r, fp = self.robot, self.footprint
        extent = max(r.width_m, r.stroke_max_m, fp.span_m())
        limit = r.mass_kg * extent**2
        for axis, moment in zip("xyz", r.inertia_kg_m2, strict=True):
            if moment > limit:
                raise ValueError(
                    f"robot.inertia_kg_m2: I_{axis} = {moment:g} kg m^2 is more than a body "
                    f"of {r.mass_kg:g} kg the robot's size can have: at most M D^2 = "
                    f"{limit:.4g} kg m^2, D = {extent:.3g} m the largest of robot.width_m, "
                    f"robot.stroke_max_m and the footprint's span (allowed range (0, {limit:.4g}])"
                )
        if self.contact.model == "tyres":
            from ..robot.tyres import tyre_modes

            # Derived here, where the robot, its footprint and its tyres are known.
            self.contact._tyres = tyre_modes(r, fp, self.tyres)
        return self
