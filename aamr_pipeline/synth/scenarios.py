"""Scenarios: the worlds `aamr synth` can make.

- ``soergel``: an orchard lane with tree rows and grass patches, driven at about
  1.5 m/s; at about t = 7 s the left wheels climb a bank that crests sharply while the
  right ones sink into a shallow hollow: the terrain roll under the footprint jumps to
  16 deg within about half a second (the event of the paper's Figs 6-9).
- ``soergel-gentle``: the same lane with the earlier, gentler event: the bank rises
  obliquely over 0.5 m with a smooth crest, the roll peaks at 16 deg near l = 7 m, at
  about 1 m/s.
- ``bank-shadow``: the orchard lane with a bank whose far side drops away from the
  laser within 1.15 m: behind its crest the laser cannot see the ground under the left
  wheels (an occlusion shadow, bridged by the model stage).
- ``slope``: a plane with a constant cross slope, straight path, constant speed.
- ``flat``: a horizontal plane, straight path, constant speed.
- ``random``: a seeded lane of any length with roughness, bumps and hollows, trees, grass.

Any of them is driven once along the lane (``path = "single"``) or out and back
(``"out-and-back"``: a U-turn of ``turn_radius_m`` at the lane's far end, the way back
at ``return_speed_ratio`` times the speed out), which a calibration of the laser needs.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TypedDict

import numpy as np
from scipy.optimize import brentq

from ..errors import AamrError
from .choices import FORMATS, PATHS, RESOLUTIONS_DEG, ROS_INS, SCENARIOS
from .motion import OutAndBack, PassSpeeds, Path, SpeedProfile
from .scene import Grass, Trees, grow_grass, plant_rows
from .terrain import BankFeature, Bump, GridSpec, Lane, Roughness, TerrainModel
from .truth import true_planes


class OrchardEvent(TypedDict):
    bank: dict[str, float]  # BankFeature's fields but its amplitude
    speed_m_s: float
    min_window_m: float


# The orchard lanes' events: the bank (its amplitude is calibrated on the footprint's
# peak roll), the mean speed (m/s) and the shortest window (m) that holds the event.
ORCHARD: dict[str, OrchardEvent] = {
    "soergel": {
        "bank": dict(
            s_on=9.55,
            onset_m=0.45,
            s_plateau_end=11.35,
            taper_m=5.0,
            width_n=0.65,
            obliquity=0.0,
            face_power=3.0,
            crest_m=0.3,
            hollow_ratio=0.8,
        ),
        "speed_m_s": 1.5,
        "min_window_m": 12.0,
    },
    # A bank whose far side drops away from the laser: an occlusion shadow under the
    # left wheels, short enough to be bridged.
    "bank-shadow": {
        "bank": dict(
            s_on=4.0,
            onset_m=1.5,
            s_plateau_end=5.5,
            taper_m=1.15,
            width_n=0.6,
            obliquity=0.0,
        ),
        "speed_m_s": 1.0,
        "min_window_m": 9.0,
    },
    "soergel-gentle": {
        "bank": dict(
            s_on=5.85,
            onset_m=0.5,
            s_plateau_end=7.65,
            taper_m=5.0,
            width_n=0.6,
            obliquity=0.25,
        ),
        "speed_m_s": 1.0,
        "min_window_m": 9.0,
    },
}

# The bank calibration solves on the poses this near the roll peak (m of l), and
# moves with the peak at most this many times.
CALIBRATION_NEAR_M = 0.3
CALIBRATION_ROUNDS = 4

# Soergel orchard, Wexford PA (approximate), ellipsoidal height.
SOERGEL_ORIGIN = {"lat_deg": 40.6359, "lon_deg": -80.0684, "h_m": 312.0}


@dataclass(frozen=True)
class SynthOptions:
    scenario: str = "soergel"
    seed: int = 7
    length_m: float | None = None  # analysed window; default 13.4 m (the paper's)
    noise: bool = True
    cross_slope_deg: float = 10.0
    speed_m_s: float | None = None
    terrain_cell_m: float = 0.02
    chunk_s: float = 20.0
    run_in_m: float = 7.0
    run_out_m: float = 4.0
    roll_peak_deg: float = 16.0
    resolution_deg: float | None = None  # override the laser's angular resolution
    origin: tuple[float, float, float] | None = None  # ENU origin (lat deg, lon deg, h m)
    format: str = "native"  # raw log format: synth.choices.FORMATS
    ros_ins: str = "navsat_imu"  # ROS bags: NavSatFix + Imu, or Odometry
    path: str = "single"  # synth.choices.PATHS
    turn_radius_m: float = 1.0  # out-and-back: the U-turn's radius
    return_speed_ratio: float = 1.5  # out-and-back: speed back / speed out
    # Errors of the laser's mount and clock that the dataset.toml does not declare: the
    # laser is simulated at the declared values plus these (truth/calibration.json).
    inject_mount_rpy_deg: tuple[float, float, float] | None = None
    inject_mount_xyz_m: tuple[float, float, float] | None = None
    inject_clock_s: float | None = None
    # The orchard bank's crest (m along the lane over which its rise is rounded; None: the
    # scenario's, 0.3 m for soergel): a longer crest is a gentler top for the wheels.
    bank_crest_m: float | None = None

    def __post_init__(self) -> None:
        for what, value, allowed in (
            ("scenario", self.scenario, SCENARIOS),
            ("path", self.path, PATHS),
            ("format", self.format, FORMATS),
            ("ros_ins", self.ros_ins, ROS_INS),
        ):
            if value not in allowed:
                raise AamrError(
                    f"synth: unknown {what} {value!r}; choose from {', '.join(allowed)}"
                )
        if self.origin is not None:
            lat, lon, h = (float(v) for v in self.origin)
            if not (-90 < lat < 90 and -180 <= lon <= 180 and -500 < h < 9000):
                raise AamrError(
                    "--origin: lat in (-90, 90), lon in [-180, 180], h in (-500, 9000) m; "
                    f"got {lat:g},{lon:g},{h:g}"
                )
        if self.resolution_deg is not None and self.resolution_deg not in RESOLUTIONS_DEG:
            raise AamrError(f"--resolution-deg: must be 1.0 or 0.5, got {self.resolution_deg}")
        if not 0.5 <= self.turn_radius_m <= 5.0:
            raise AamrError(f"synth: turn_radius_m must be in [0.5, 5] m, got {self.turn_radius_m}")
        if not 0.2 <= self.return_speed_ratio <= 5.0:
            raise AamrError(
                f"synth: return_speed_ratio must be in [0.2, 5], got {self.return_speed_ratio}"
            )
        if self.bank_crest_m is not None:
            event = ORCHARD.get(self.scenario)
            if event is None or "crest_m" not in event["bank"]:
                raise AamrError(f"synth: bank_crest_m: the {self.scenario} scenario has no crest")
            if not 0.0 <= self.bank_crest_m <= 3.0:
                raise AamrError(f"synth: bank_crest_m must be in [0, 3] m, got {self.bank_crest_m}")
        for what, given, limit, unit in (
            ("--inject-mount-rpy", self.inject_mount_rpy_deg, 10.0, "deg"),
            ("--inject-mount-xyz", self.inject_mount_xyz_m, 0.5, "m"),
            ("--inject-clock", self.inject_clock_s, 1.0, "s"),
        ):
            if given is None:
                continue
            v = np.atleast_1d(np.asarray(given, dtype=float))
            if v.size != (1 if unit == "s" else 3) or not np.all(np.abs(v) <= limit):
                raise AamrError(
                    f"{what}: must be {'a number' if unit == 's' else 'three numbers'} "
                    f"within +-{limit:g} {unit}, got {given!r}"
                )

    @property
    def injects(self) -> bool:
        """Whether the laser is simulated off its declared mount or clock."""
        return any(
            v is not None
            for v in (self.inject_mount_rpy_deg, self.inject_mount_xyz_m, self.inject_clock_s)
        )

    @property
    def window_m(self) -> float:
        return 13.4 if self.length_m is None else float(self.length_m)


@dataclass
class World:
    opts: SynthOptions
    lane: Lane
    terrain: TerrainModel
    path: Path
    speed: SpeedProfile
    trees: Trees
    grass: Grass
    s_min: float  # lane extent of the modelled ground
    s_max: float
    arc_l0: float  # path arc length at l = 0
    grid: GridSpec
    notes: dict


def _rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([seed, stream])


def build_world(opts: SynthOptions, footprint) -> World:
    """The true world of a scenario. ``footprint`` (aamr FootprintConfig) is used to
    calibrate the soergel event on the footprint's own terrain roll."""
    event = _check_scenario(opts)
    rng = _rng(opts.seed, 0)
    sc = opts.scenario
    azimuth = {
        "soergel": 0.35,
        "soergel-gentle": 0.35,
        "bank-shadow": 0.35,
        "slope": 0.6,
        "flat": 0.0,
    }.get(sc, float(rng.uniform(-np.pi, np.pi)))
    lane = Lane(12.0, 6.0, azimuth)
    s_start, s_end = -opts.run_in_m, opts.window_m + opts.run_out_m
    s_min, s_max = s_start - 3.0, s_end + 9.0
    notes: dict = {"scenario": sc}
    if event is not None:
        parts = _orchard_parts(opts, event, lane, s_start, s_end, s_min, s_max)
    elif sc in ("slope", "flat"):
        parts = _plane_parts(opts, lane, s_start, s_end, notes)
    else:
        parts = _random_parts(opts, rng, lane, s_start, s_end, s_min, s_max)
    path, speed, terrain, trees, grass = parts
    if opts.path == "out-and-back":
        path = OutAndBack(lane, s_start, s_end, radius_m=opts.turn_radius_m)
        v0 = speed.v0_m_s
        speed = PassSpeeds(v0, v0 * opts.return_speed_ratio, path.turn_arc, path.length_m)
        notes["path"] = {
            "kind": "out-and-back",
            "turn_radius_m": opts.turn_radius_m,
            "speed_out_m_s": v0,
            "speed_back_m_s": v0 * opts.return_speed_ratio,
        }
    arc_l0 = float(path.arc_at(0.0))
    grid = GridSpec.covering(lane, s_min, s_max, terrain.half_width_m, opts.terrain_cell_m)
    world = World(opts, lane, terrain, path, speed, trees, grass, s_min, s_max, arc_l0, grid, notes)
    if event is not None:
        _calibrate_bank(world, footprint)
    return world


def _check_scenario(opts: SynthOptions) -> OrchardEvent | None:
    """The scenario's orchard roll event (None for the others), refused if the analysed
    window is too short to hold it."""
    if opts.scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {opts.scenario!r}")
    event = ORCHARD.get(opts.scenario)
    if event is not None and opts.window_m < event["min_window_m"]:
        bank = event["bank"]
        raise AamrError(
            f"the {opts.scenario} scenario needs an analysed window of at least "
            f"{event['min_window_m']:g} m, not {opts.window_m:g} m (its roll event is at "
            f"l = {bank['s_on']:g}-{bank['s_plateau_end']:g} m)"
        )
    return event


def _orchard_parts(opts: SynthOptions, event: OrchardEvent, lane, s_start, s_end, s_min, s_max):
    """(path, speed, terrain, trees, grass) of a soergel lane with its bank event."""
    path = Path(lane, s_start, s_end, amp_m=0.25, wavelength_m=30.0, phase=-2 * np.pi * 7.0 / 30.0)
    speed = SpeedProfile(opts.speed_m_s or event["speed_m_s"], eps=0.08, period_s=11.0, phase=0.4)
    terrain = TerrainModel(
        lane,
        roughness=Roughness.random(_rng(opts.seed, 1), n=40, rms_m=0.035),
        bank=BankFeature(amp_m=0.35, **_bank_fields(opts, event)),
        half_width_m=8.0,
    )
    trees = plant_rows(_rng(opts.seed, 2), terrain, s_min, s_max)
    grass = grow_grass(_rng(opts.seed, 3), lane, s_start, s_end)
    return path, speed, terrain, trees, grass


def _bank_fields(opts: SynthOptions, event: OrchardEvent) -> dict[str, float]:
    """The scenario's bank, its crest replaced by the options' if they set one."""
    bank = dict(event["bank"])
    if opts.bank_crest_m is not None:
        bank["crest_m"] = float(opts.bank_crest_m)
    return bank


def _plane_parts(opts: SynthOptions, lane, s_start, s_end, notes: dict):
    """(path, speed, terrain, trees, grass) of a straight run on a plane, bare of trees
    and grass; the plane's cross slope goes into ``notes``."""
    path = Path(lane, s_start, s_end)
    speed = SpeedProfile(opts.speed_m_s or 1.0)
    slope = np.radians(opts.cross_slope_deg) if opts.scenario == "slope" else 0.0
    terrain = TerrainModel(lane, cross_slope_rad=slope, half_width_m=8.0)
    notes["cross_slope_deg"] = float(np.degrees(slope))
    return path, speed, terrain, Trees.empty(), Grass.none(lane)


def _random_parts(opts: SynthOptions, rng, lane, s_start, s_end, s_min, s_max):
    """(path, speed, terrain, trees, grass) of a random lane: path and speed drawn from
    ``rng``, bumps from their own stream."""
    path = Path(
        lane,
        s_start,
        s_end,
        amp_m=float(rng.uniform(0.1, 0.4)),
        wavelength_m=float(rng.uniform(25, 60)),
        phase=float(rng.uniform(0, 6.3)),
    )
    speed = SpeedProfile(
        opts.speed_m_s or float(rng.uniform(0.8, 1.2)),
        eps=0.08,
        period_s=float(rng.uniform(8, 15)),
        phase=float(rng.uniform(0, 6.3)),
    )
    terrain = TerrainModel(
        lane,
        roughness=Roughness.random(_rng(opts.seed, 1), n=40, rms_m=0.035),
        bumps=_random_bumps(_rng(opts.seed, 4), s_start, s_end),
        half_width_m=8.0,
    )
    trees = plant_rows(_rng(opts.seed, 2), terrain, s_min, s_max)
    grass = grow_grass(_rng(opts.seed, 3), lane, s_start, s_end)
    return path, speed, terrain, trees, grass


def _random_bumps(brng, s_start: float, s_end: float) -> list[Bump]:
    """One bump per 8 m of lane (at least one), placed and sized by ``brng``."""
    n_b = max(1, int((s_end - s_start) / 8.0))
    return [
        Bump(
            float(brng.uniform(s_start, s_end)),
            float(brng.uniform(-1.2, 1.2)),
            float(brng.choice([-1, 1]) * brng.uniform(0.05, 0.2)),
            float(brng.uniform(0.3, 1.5)),
            float(brng.uniform(0.3, 1.2)),
        )
        for _ in range(n_b)
    ]


def _footprint_roll(terrain: TerrainModel, x, y, yaw, footprint) -> np.ndarray:
    """The footprint's true terrain roll (rad) at poses (x, y, yaw) (synth.truth)."""
    planes, _ = true_planes(
        terrain.height,
        x,
        y,
        yaw,
        footprint.wheels_xy_m,
        footprint.wheel_radius_m,
        footprint.wheel_width_m,
    )
    return planes.roll


def _calibrate_bank(world: World, footprint) -> None:
    """Scale the banked section so the footprint's true terrain roll (the truth of
    theta(l), synth.truth) peaks at the target over the analysed window.

    The peak roll is solved for the amplitude by Brent's method over the poses within
    CALIBRATION_NEAR_M of the peak, then checked over the whole window: when the peak has
    moved elsewhere, the solve is repeated around it. The root is then one of the
    whole window's peak, at a fraction of the cost of solving over every pose.
    """
    opts, terrain = world.opts, world.terrain
    l = np.arange(0.0, opts.window_m + 1e-9, 0.02)
    x, y, yaw = world.path.at_arc(l + world.arc_l0)
    bank = terrain.bank
    assert bank is not None  # an orchard scenario's terrain has its bank
    target = np.radians(opts.roll_peak_deg)

    def with_amp(amp: float) -> TerrainModel:
        return dataclasses.replace(terrain, bank=dataclasses.replace(bank, amp_m=float(amp)))

    def rolls(amp: float, sel) -> np.ndarray:
        return _footprint_roll(with_amp(amp), x[sel], y[sel], yaw[sel], footprint)

    amp = bank.amp_m
    k = int(np.nanargmax(rolls(amp, slice(None))))
    for _ in range(CALIBRATION_ROUNDS):
        near = np.abs(l - l[k]) <= CALIBRATION_NEAR_M
        amp = brentq(
            lambda a, near=near: float(np.nanmax(rolls(a, near))) - target, 0.02, 2.0, xtol=1e-6
        )
        full = rolls(amp, slice(None))
        k = int(np.nanargmax(full))
        if near[k]:
            break
    else:
        raise RuntimeError("bank calibration: the roll peak kept moving")
    terrain.bank = dataclasses.replace(bank, amp_m=float(amp))
    world.notes["bank_amp_m"] = float(amp)
