"""The stages' sections of `configs/aamr.toml`: the terrain model, the simulation,
the ingest, the export, and how they compute (``[compute]``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from .base import Vec2, _Model


class TerrainConfig(_Model):
    plane_step_m: float = Field(0.02, ge=0.001, le=1.0)
    dem_cell_m: float = Field(0.05, gt=0.001, le=2.0)
    corridor_half_width_m: float = Field(4.0, gt=0.1, le=100.0)
    opening_window_m: float = Field(0.40, gt=0.0, le=10.0)
    max_above_ground_m: float = Field(0.05, gt=0.0, le=5.0)
    max_step_m: float = Field(0.15, gt=0.0, le=5.0)
    fill_passes: int = Field(4, ge=0, le=50)
    fill_min_neighbours: int = Field(2, ge=1, le=8)
    smooth_cells: float = Field(1.0, ge=0.0, le=10.0)
    max_ground_slope: float = Field(0.7, ge=0.0, le=10.0)
    slope_reach_m: float = Field(4.0, gt=0.0, le=100.0)
    island_min_m2: float = Field(2.0, ge=0.0, le=1e6)
    island_gap_m: float = Field(1.0, ge=0.0, le=100.0)
    ground_estimator: Literal["fit", "lowest"] = "fit"
    fit_sigma_cells: float = Field(1.0, ge=0.3, le=10.0)
    fit_band_sigma: float = Field(2.5, gt=0.0, le=100.0)
    fit_band_min_m: float = Field(0.005, ge=0.0, le=1.0)
    fit_band_lines: int = Field(120, ge=0, le=1_000_000)
    level_scan_lines: bool = True
    level_highpass_lines: float = Field(3.0, gt=0.0, le=1000.0)
    min_wheel_coverage: float = Field(0.8, gt=0.0, le=1.0)
    contact_along_m: float = Field(0.01, ge=0.001, le=1.0)
    bridge_max_m: float = Field(0.5, ge=0.0, le=10.0)
    simplify_max_rms_m: float = Field(0.01, gt=0.0, le=1.0)
    simplify_tolerance_m: float = Field(0.01, gt=0.0, le=1.0)
    simplifier: Literal["rtin", "meshoptimizer", "fast-simplification", "open3d"] = "rtin"
    tile_length_m: float = Field(50.0, gt=1.0, le=10000.0)
    max_single_grid_cells: int = Field(8_000_000, ge=1000)


class SimulationConfig(_Model):
    step_s: float = Field(0.02, ge=0.001, le=1.0)
    # The analysed window of l where neither the command nor dataset.toml sets one; unset,
    # the model takes the longest stretch of l whose ground it knows.
    window_l_m: Vec2 | None = None

    @model_validator(mode="after")
    def _check(self) -> SimulationConfig:
        if self.window_l_m is not None and self.window_l_m[1] <= self.window_l_m[0]:
            raise ValueError("window_l_m must be [start, end] with end > start")
        return self


class IngestConfig(_Model):
    # Two pose records further apart than this many of the source's own nominal
    # intervals (the median one) are a gap: no beam between them is registered...
    max_pose_gap_intervals: float = Field(5.0, ge=1.0, le=1000.0)
    # ...or, where set, further apart than this many seconds, whatever the source.
    max_pose_gap_s: float | None = Field(None, gt=0.0, le=60.0)
    # The INS's geodetic positions must lie within this distance of the ENU origin: E^I
    # is the tangent plane there, which tilts against the local level by the distance
    # over the Earth's radius (1 km: 0.009 deg). 5 km keeps it at 0.045 deg, under half
    # the 0.1 deg of Table 1 and of the order of an INS's own attitude error.
    max_origin_distance_m: float = Field(5000.0, gt=0.0, le=2.0e7)
    # A vehicle tilted beyond this for most of the run has its attitude in another frame.
    max_tilt_deg: float = Field(45.0, gt=0.0, le=90.0)
    max_dropped_share: float = Field(0.02, ge=0.0, le=1.0)
    chunk_scans: int = Field(2000, ge=1, le=1_000_000)
    l_smoothing_s: float = Field(0.5, ge=0.0, le=60.0)
    # A ground vehicle's INS: faster between two records is a position jump, refused.
    max_speed_m_s: float = Field(50.0, gt=0.0, le=1000.0)
    # A laser that looks down at the ground for fewer of its returns than this share
    # (beams more than 2 deg below the vehicle's horizontal) has no ground to model.
    min_down_share: float = Field(0.01, ge=0.0, le=1.0)
    # ... and turning faster than this between two records is an attitude jump, refused.
    max_rate_deg_s: float = Field(360.0, gt=0.0, le=100000.0)


class ExportConfig(_Model):
    """`aamr export`: the projected CRS and the classes of the returns (ASPRS)."""

    # "auto": the UTM zone of the ENU origin (WGS 84); else a projected CRS in metres,
    # as pyproj reads it ("EPSG:32617").
    crs: str = "auto"
    # The largest error of lengths (the point scale factor less 1: grid distance over
    # ellipsoid distance) the CRS may have at the run's site; a CRS beyond it is refused.
    # 0.0015 (1500 ppm) passes every UTM zone over its own area of use (up to 990 ppm at
    # a zone's edge on the equator) and the auto zone's widening over south-west Norway
    # (32V: 1320 ppm at 3 E, 56 N); a slope read in the grid is then off by at most half
    # of it (0.04 deg), under half the 0.1 deg of Table 1.
    max_scale_error: float = Field(0.0015, gt=0.0, le=1.0)
    # The LAZ's coordinate resolution (m): 0.1 mm, below any laser's noise; from 1 um (LAS
    # stores int32 multiples of it: 2.1 km either side of the offset at 1 um) to 1 cm.
    scale_m: float = Field(1e-4, ge=1e-6, le=0.01)
    # The ground grid for the classes spans the returns this far from the path (m);
    # returns farther away are unclassified (1).
    classify_half_width_m: float = Field(12.0, gt=0.1, le=200.0)
    # More than this below the ground: noise (7).
    noise_below_m: float = Field(0.15, gt=0.0, le=10.0)
    # Above the ground band: low (3) / medium (4) / high vegetation (5) below / above these.
    vegetation_heights_m: Vec2 = [0.5, 2.0]
    # Obstacles (6): a column of obstacle_cell_m whose returns above the band reach from
    # below obstacle_base_m up to above obstacle_top_m with no vertical gap wider than
    # obstacle_max_gap_m (a trunk, a post, a wall standing on the ground; grass under a
    # canopy leaves a gap).
    obstacle_cell_m: float = Field(0.2, gt=0.01, le=5.0)
    obstacle_base_m: float = Field(0.25, gt=0.0, le=10.0)
    obstacle_top_m: float = Field(0.6, gt=0.0, le=50.0)
    obstacle_max_gap_m: float = Field(0.2, gt=0.0, le=10.0)

    @model_validator(mode="after")
    def _check(self) -> ExportConfig:
        lo, hi = self.vegetation_heights_m
        if not 0 < lo < hi:
            raise ValueError("vegetation_heights_m must be [low, high] with 0 < low < high")
        if self.obstacle_top_m <= self.obstacle_base_m:
            raise ValueError("obstacle_top_m must be above obstacle_base_m")
        return self


KERNELS = ("compiled", "numpy")


class ComputeConfig(_Model):
    """``[compute]``: which of two implementations with the same results every stage and
    the replay runs. ``kernels = "compiled"`` (the default): the numba-compiled kernels,
    compiled once per machine and loaded from numba's cache (about half a second a
    command): ingest's registration core (ingest.register_kernels, 3 times the NumPy
    core's speed), the ground model's local planes (model.ground_kernels; the model
    stage, the export's classes and the replay's ground model) and the PFC's step
    (control.pfc_kernels). ``"numpy"``: the NumPy code they are tested against, the
    reference: the same points, the same grids to the last bit, the PFC's legs equal to
    rounding. Replaces ``[ingest] compiled_core``, still read (deprecated): true is
    ``kernels = "compiled"``, false ``"numpy"``."""

    kernels: Literal["compiled", "numpy"] = "compiled"
