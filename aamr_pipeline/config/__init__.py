"""Typed, validated configuration (vehicle and sensors, robot, controllers).

Every field carries its unit in its name; defaults are the paper's (section 6) and
the Laurel vehicle's. ``load_*`` functions read a TOML file and raise a
:class:`ConfigError` whose message names the file, the field and the allowed range.

The models by file and section: config.sensors (`configs/laurel.toml`), config.robot
(the robot, its footprint, tyres and contact), config.stages (terrain, simulation,
ingest, export, compute), config.aamr (`configs/aamr.toml` whole), config.controllers
(`configs/controllers.toml`); config.base holds what they share, config.loading the
reading and writing.
"""

from __future__ import annotations

from ..errors import ConfigError
from .aamr import AamrConfig
from .base import CONFIG_DIR, Angles3, Offset3, Vec2, Vec3, Wheel2
from .controllers import ControllersConfig, PfcConfig, ProportionalConfig
from .loading import (
    DEFAULT_FILES,
    MAX_TOML_BYTES,
    M,
    format_validation_error,
    load_config,
    load_named,
    read_toml,
    to_plain,
    to_toml,
    validate_config,
    without_none,
)
from .robot import (
    CONTACT_MODELS,
    MIN_FOOTPRINT_RATIO,
    PER_MODE_KEYS,
    ContactConfig,
    FootprintConfig,
    RobotConfig,
    TyresConfig,
    principal_spreads,
)
from .sensors import InsConfig, LaserConfig, VehicleConfig, VehicleSensorsConfig
from .stages import (
    KERNELS,
    ComputeConfig,
    ExportConfig,
    IngestConfig,
    SimulationConfig,
    TerrainConfig,
)

__all__ = [
    "CONFIG_DIR",
    "KERNELS",
    "CONTACT_MODELS",
    "DEFAULT_FILES",
    "MAX_TOML_BYTES",
    "MIN_FOOTPRINT_RATIO",
    "PER_MODE_KEYS",
    "AamrConfig",
    "Angles3",
    "ComputeConfig",
    "ConfigError",
    "ContactConfig",
    "ControllersConfig",
    "ExportConfig",
    "FootprintConfig",
    "IngestConfig",
    "InsConfig",
    "LaserConfig",
    "M",
    "Offset3",
    "PfcConfig",
    "ProportionalConfig",
    "RobotConfig",
    "SimulationConfig",
    "TerrainConfig",
    "TyresConfig",
    "Vec2",
    "Vec3",
    "VehicleConfig",
    "VehicleSensorsConfig",
    "Wheel2",
    "format_validation_error",
    "load_config",
    "load_named",
    "principal_spreads",
    "read_toml",
    "to_plain",
    "to_toml",
    "validate_config",
    "without_none",
]
