"""`dataset.toml`: the raw dataset's sources, formats, time bases and sensors.

Validated on load; a bad or missing field stops with one message naming the file and
the field. Source paths are relative to the dataset folder and may not leave it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ..config import VehicleSensorsConfig, read_toml, validate_config
from ..errors import DataError
from ..geodesy import EnuOrigin
from ..preflight import dataset_folder
from .formats import INS_FORMATS, LASER_FORMATS


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class OriginSpec(_Model):
    lat_deg: float = Field(ge=-90.0, le=90.0)
    lon_deg: float = Field(ge=-180.0, le=180.0)
    h_m: float = Field(ge=-1000.0, le=10000.0)

    def origin(self) -> EnuOrigin:
        return EnuOrigin(self.lat_deg, self.lon_deg, self.h_m)


class FrameSpec(_Model):
    enu_origin: OriginSpec | None = None


class TimeSpec(_Model):
    gps_week: int | None = Field(None, ge=0, le=10000)
    leap_seconds_s: float = Field(18.0, ge=0.0, le=100.0)


TimeBase = Literal["gps_sow", "unix"]
# The time base a source's stamps are in when dataset.toml does not say: a ROS bag's
# header stamps are UNIX (or simulated) seconds, an Applanix log's GPS seconds of week.
DEFAULT_TIME_BASE = {"rosbag": "unix", "native": "gps_sow", "sbet": "gps_sow", "pospac": "gps_sow"}


class InsSource(_Model):
    """The pose source. ``altitude``: the datum of a GNSS source's heights (ROS
    NavSatFix): "ellipsoidal" (WGS 84, as sensor_msgs defines it) or "msl" (above mean
    sea level, as many receivers write it; converted with the geoid of pyproj's data)."""

    format: Literal[("auto", *INS_FORMATS)] = "auto"  # type: ignore[valid-type]
    path: str
    time_base: TimeBase | None = None
    position: Literal["geodetic", "local_enu"] = "geodetic"
    attitude: Literal["ned_frd", "enu_flu"] = "ned_frd"
    altitude: Literal["ellipsoidal", "msl"] | None = None
    # ROS bags: an Odometry/PoseStamped topic, or a NavSatFix topic plus an Imu topic.
    topic: str | None = None
    fix_topic: str | None = None
    imu_topic: str | None = None


class LaserSource(_Model):
    """The laser source. ``interlace`` here is the older place of
    ``[sensors.laser] interlace`` (a property of the sensor); either may state it."""

    format: Literal[("auto", *LASER_FORMATS)] = "auto"  # type: ignore[valid-type]
    path: str
    time_base: TimeBase | None = None
    interlace: int | None = Field(None, ge=1, le=8)
    topic: str | None = None


class AnalysisSpec(_Model):
    """What is analysed: the origin of the travelled distance l, the window of l, and
    whether the dataset is a reproduction of the paper's experiment (the bundled sample):
    only then are Table 1's results set beside the paper's."""

    l_origin_time_s: float | None = None
    compare_with_paper: bool = False
    window_l_m: list[float] | None = Field(None, min_length=2, max_length=2)

    @model_validator(mode="after")
    def _check(self) -> AnalysisSpec:
        if self.window_l_m is not None and not self.window_l_m[1] > self.window_l_m[0]:
            raise ValueError("window_l_m must be [start, end] with end > start")
        return self


class DatasetSpec(_Model):
    dataset: dict = Field(default_factory=dict)
    frame: FrameSpec = FrameSpec()
    time: TimeSpec = TimeSpec()
    ins: InsSource
    laser: LaserSource
    analysis: AnalysisSpec = AnalysisSpec()
    sensors: VehicleSensorsConfig = VehicleSensorsConfig()

    @model_validator(mode="after")
    def _check(self) -> DatasetSpec:
        # The interlace stated twice must be stated once: a wrong one times every beam a
        # whole mirror sweep off.
        if (
            self.laser.interlace is not None
            and self.stated("laser", "interlace")
            and self.laser.interlace != self.sensors.laser.interlace
        ):
            raise ValueError(
                f"laser.interlace {self.laser.interlace} does not match "
                f"sensors.laser.interlace {self.sensors.laser.interlace}"
            )
        return self

    def stated(self, sensor: str, key: str) -> bool:
        """Whether ``[sensors.<sensor>] <key>`` is written in the file (not a default)."""
        return sensor in self.sensors.model_fields_set and (
            key in getattr(self.sensors, sensor).model_fields_set
        )

    @property
    def interlace(self) -> int:
        """Mirror sweeps merged into one scan ([sensors.laser] or [laser] interlace)."""
        if self.stated("laser", "interlace") or self.laser.interlace is None:
            return self.sensors.laser.interlace
        return self.laser.interlace

    def time_base(self, which: str, fmt: str) -> tuple[str, bool]:
        """(time base of the ``which`` ("ins" / "laser") source read as ``fmt``, whether
        dataset.toml states it)."""
        tb = getattr(self, which).time_base
        return (tb, True) if tb is not None else (DEFAULT_TIME_BASE.get(fmt, "unix"), False)


class Dataset:
    """A raw dataset folder with its validated spec."""

    def __init__(self, root: Path | str):
        self.root = Path(root)
        self.toml = dataset_folder(self.root)
        self.spec = validate_config(read_toml(self.toml), DatasetSpec, self.toml)

    @property
    def name(self) -> str:
        return str(self.spec.dataset.get("name", self.root.name))

    def source(self, rel: str, what: str) -> Path:
        """The file a source path names, refused if it leaves the dataset folder."""
        p = Path(rel)
        if p.is_absolute():
            raise DataError(
                f"{self.toml}: {what}.path {rel!r} is absolute; source paths are "
                "relative to the dataset folder"
            )
        named = self.root / p
        full = self._resolve(named, f"the {what} source named in {self.toml}")
        if not full.is_relative_to(self.root.resolve()):
            if named.is_symlink():
                raise DataError(
                    f"{named}: the {what} source named in {self.toml} is a link to {full}, "
                    "outside the dataset folder"
                )
            raise DataError(f"{self.toml}: {what}.path {rel!r} points outside the dataset folder")
        if not full.exists():
            link = f" (a link to {full})" if named.is_symlink() else ""
            raise DataError(f"{named}: {what} source named in {self.toml} does not exist{link}")
        if full.is_dir():
            for f in sorted(full.rglob("*")):
                self._confined(f, f"a file of the {what} source {full}")
        elif not full.is_file():
            raise DataError(f"{full}: {what} source is not a regular file (a FIFO or device?)")
        return full

    @staticmethod
    def _resolve(f: Path, what: str) -> Path:
        try:
            return f.resolve()
        except (OSError, RuntimeError) as err:  # a loop of links
            raise DataError(f"{f}: {what}, cannot be followed ({err})") from None

    def _confined(self, f: Path, what: str) -> None:
        """``f`` resolves inside the dataset folder and is a regular file or a folder."""
        r = self._resolve(f, what)
        if not r.is_relative_to(self.root.resolve()):
            raise DataError(f"{f}: {what}, points outside the dataset folder {self.root}")
        if not (r.is_file() or r.is_dir()):
            raise DataError(f"{f}: {what}, is not a regular file (a FIFO or device?)")
