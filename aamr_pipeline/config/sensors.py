"""`configs/laurel.toml`'s sections: the logging vehicle, its INS and its laser."""

from __future__ import annotations

import math

from pydantic import Field, model_validator

from .base import Angles3, Offset3, Vec3, _Model


class VehicleConfig(_Model):
    """The logging vehicle's size: `aamr synth` drives it; ingest checks with it that no
    return hits the vehicle itself (where dataset.toml states it; the defaults are a
    mid-size field vehicle's, Laurel's, and ingest does not check with them)."""

    name: str = "unknown"
    wheelbase_m: float = Field(1.83, gt=0.1, le=10.0)
    track_m: float = Field(1.22, gt=0.1, le=10.0)
    wheel_radius_m: float = Field(0.29, gt=0.01, le=2.0)
    wheel_width_m: float = Field(0.20, gt=0.0, le=2.0)
    height_m: float = Field(1.5, gt=0.05, le=10.0)

    def wheels_xy_m(self) -> list[list[float]]:
        """Wheel centres in the vehicle frame (FL, FR, RL, RR)."""
        a, b = self.wheelbase_m / 2, self.track_m / 2
        return [[a, b], [a, -b], [-a, b], [-a, -b]]


class InsConfig(_Model):
    """The pose source on the vehicle. ``lever_arm_m`` (where it reports its position, in
    the vehicle frame) has no default: every rig states its own (ingest refuses a dataset
    that does not; ``[0, 0, 0]`` for odometry of the vehicle frame itself).
    ``boresight_rpy_deg`` rotates its attitude into the vehicle frame (an IMU mounted
    rotated); unstated it is zero, and ingest says so in its warnings. The remaining
    fields are the error model of `aamr synth`."""

    model: str = "unknown"
    rate_hz: float = Field(100.0, gt=0.0, le=2000.0)
    lever_arm_m: Offset3 | None = None
    boresight_rpy_deg: Angles3 = [0.0, 0.0, 0.0]
    position_drift_sigma_m: Vec3 = [0.02, 0.02, 0.03]
    position_drift_tau_s: float = Field(100.0, gt=0.0)
    position_white_sigma_m: float = Field(0.003, ge=0.0, le=10.0)
    attitude_drift_sigma_deg: Vec3 = [0.02, 0.02, 0.04]
    attitude_drift_tau_s: float = Field(60.0, gt=0.0)
    attitude_white_sigma_deg: float = Field(0.005, ge=0.0, le=10.0)


class LaserConfig(_Model):
    """The 2D laser on the vehicle.

    ``mount_xyz_m`` / ``mount_rpy_deg`` (T_vehicle_laser; ZYX roll, pitch, yaw, pitch > 0
    looks down; roll 180 is upside down) have no default: every rig states its own.
    ``interlace`` (mirror sweeps merged into one scan: the LMS 291's 0.5 deg mode is 2,
    its 0.25 deg mode 4; 1 for nearly every other scanner) is a property of the sensor,
    with ``mirror_hz`` timing the sweeps. A beam whose range is 0, not finite or beyond
    range_max is no echo; ``no_return_value_m`` names one more value a sensor writes for
    none, and ``no_return_at_range_max`` says that the sensor writes range_max itself
    for none. ``fov_deg`` and ``resolution_deg`` (its sign the scan's direction) are the
    geometry `aamr synth` simulates; ingest reads each scan's own from its messages.
    """

    model: str = "unknown"
    mount_xyz_m: Offset3 | None = None
    mount_rpy_deg: Angles3 | None = None
    fov_deg: float = Field(180.0, gt=0.0, le=360.0)
    resolution_deg: float = Field(1.0, ge=-10.0, le=10.0)
    interlace: int = Field(1, ge=1, le=8)
    mirror_hz: float = Field(75.0, gt=0.0, le=1000.0)
    range_min_m: float = Field(0.10, ge=0.0, le=10.0)
    range_max_m: float = Field(80.0, gt=0.0, le=1000.0)
    no_return_value_m: float | None = Field(None, gt=0.0)
    no_return_at_range_max: bool = False
    range_resolution_m: float = Field(0.01, ge=0.0, le=1.0)
    range_noise_sigma_m: float = Field(0.01, ge=0.0, le=1.0)
    dropout_probability: float = Field(0.005, ge=0.0, le=1.0)
    time_offset_s: float = Field(0.0, ge=-10.0, le=10.0)

    @model_validator(mode="after")
    def _check(self) -> LaserConfig:
        if abs(self.resolution_deg) < 1e-4:
            raise ValueError("resolution_deg must not be 0 (its sign is the scan's direction)")
        if self.range_max_m <= self.range_min_m:
            raise ValueError("range_max_m must be greater than range_min_m")
        return self

    @property
    def n_beams(self) -> int:
        """Beams over the field of view: every whole step of the resolution, both ends
        included where the view is a whole number of steps (a 360 deg scanner's last
        beam is not its first again)."""
        steps = self.fov_deg / abs(self.resolution_deg)
        n = int(math.floor(steps + 1e-6))
        full_turn = self.fov_deg >= 360.0 - 1e-9
        return n if full_turn else n + 1


class VehicleSensorsConfig(_Model):
    """`configs/laurel.toml`: the field vehicle with its INS and laser."""

    vehicle: VehicleConfig = VehicleConfig()
    ins: InsConfig = InsConfig()
    laser: LaserConfig = LaserConfig()
