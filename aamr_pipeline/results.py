"""What the stages' runners return: typed results, read by attribute.

A runner writes its files and returns one of these: a stage's manifest (ingest, model,
report, export), the simulate and replay summaries (summary.json), the calibration
(calibration.json), a synthesised dataset's summary and a run of the pipeline.
``to_dict()`` gives the JSON the runner wrote (for a run of the pipeline, the row a
batch tabulates)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, Self

Row = dict[str, Any]  # one controller's Table 1 figures (simulate.core.summarise)


def _values(cls: type, data: Mapping[str, Any], skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """``data``'s value of each of ``cls``'s fields (but ``skip``); a field with a default
    may be absent."""
    out = {}
    for f in fields(cls):
        if f.name in skip:
            continue
        if f.name in data:
            out[f.name] = data[f.name]
        elif f.default is not MISSING:  # a default (None): the key is optional
            continue
        else:
            raise KeyError(f.name)
    return out


@dataclass(frozen=True)
class StageManifest:
    """A stage's manifest (its manifest.json) as its runner returns it: the fields the
    commands read, and the whole of it."""

    stage: str
    counts: Mapping[str, Any]
    timings: Mapping[str, float]
    warnings: list[str]
    manifest: Mapping[str, Any] = field(repr=False, compare=False)

    @classmethod
    def of(cls, manifest: Mapping[str, Any]) -> Self:
        return cls(**_values(cls, manifest, ("manifest",)), manifest=manifest)

    def to_dict(self) -> dict[str, Any]:
        """The manifest as written."""
        return dict(self.manifest)


@dataclass(frozen=True)
class IngestResult(StageManifest):
    """ingest/manifest.json: counts, the passes' agreement and the throughput."""

    consistency: Mapping[str, Any]
    throughput: Mapping[str, Any]


@dataclass(frozen=True)
class ModelResult(StageManifest):
    """model/manifest.json: the window, the ground model's cells, the mesh, the planes."""

    window_l_m: list[float]
    dem: Mapping[str, Any]
    mesh: Mapping[str, Any]
    planes: Mapping[str, Any]


@dataclass(frozen=True)
class ReportResult(StageManifest):
    """report/manifest.json: the figures and the recording's size."""

    figures: list[str]
    recording_bytes: int


@dataclass(frozen=True)
class ExportResult(StageManifest):
    """export/manifest.json: the CRS and each file's size in bytes."""

    crs: Mapping[str, Any]
    bytes: Mapping[str, int]


@dataclass(frozen=True)
class Ceiling:
    """The stability ceiling (simulate.ceiling): the best beta_min (deg) with clearance
    errors up to ``dh_max_m``, where it binds (l_m, t_s), the lattice's step and what it
    is a bound on."""

    beta_min_deg: float
    dh_max_m: float
    l_m: float
    t_s: float
    lattice_m: float
    bounds: str

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class SimulateResult:
    """simulate/summary.json: Table 1 per controller, the window, the plant, the preview,
    whether Table 1 is shown beside the paper's, the steps, the timings and the
    stability ceiling (None unless asked for)."""

    controllers: dict[str, Row]
    window_l_m: list[float]
    plant: str
    preview: str
    compare_with_paper: bool
    steps: int
    step_s: float
    timings: dict[str, float]
    ceiling: Ceiling | None = None

    def to_dict(self) -> dict[str, Any]:
        """summary.json."""
        out: dict[str, Any] = {"stage": "simulate"}
        out |= {f.name: getattr(self, f.name) for f in fields(self) if f.name != "ceiling"}
        if self.ceiling is not None:
            out["ceiling"] = self.ceiling.to_dict()
        return out


@dataclass(frozen=True)
class ReplayResult:
    """replay/summary.json: Table 1 of the replay, each step's latency, the counts, the
    real-time factors, the memory and the ground model's processes."""

    dataset: str
    controller: str
    rate: float | str
    window_l_m: list[float]
    compare_with_paper: bool
    controllers: dict[str, Row]
    latency: dict[str, Any]
    log_s: float
    wall_s: float
    real_time_factor: float | None
    loop_real_time_factor: float | None
    peak_rss_mb: float
    peak_rss_mb_loop: float
    peak_rss_mb_ground: float
    ground_start_s: float
    ground_processes: int
    ground_update_s: float
    ground_latency_s: float
    loop_scheduling: str
    counts: dict[str, int]

    @classmethod
    def of(cls, summary: Mapping[str, Any]) -> Self:
        return cls(**_values(cls, summary))

    def to_dict(self) -> dict[str, Any]:
        """summary.json."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class CalibrationResult:
    """calibration.json: each parameter's stated and estimated value, 1 sigma, whether
    it was estimated and constrained; the measure before and after; the keys written
    into dataset.toml (None without --write)."""

    dataset: str
    convention: str
    time_offset_s: dict[str, Any]
    mount_rpy_deg: dict[str, Any]
    mount_xyz_m: dict[str, Any]
    unconstrained: list[dict[str, Any]]
    correlation: dict[str, dict[str, float]]
    measure: dict[str, Any]
    options: dict[str, Any]
    rounds: Any
    timings: dict[str, float]
    wrote: list[str] | None = None

    @classmethod
    def of(cls, result: Mapping[str, Any]) -> Self:
        return cls(**_values(cls, result))

    def to_dict(self) -> dict[str, Any]:
        """calibration.json."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "wrote"}
        if self.wrote is not None:
            out["wrote"] = self.wrote
        return out


@dataclass(frozen=True)
class SynthResult:
    """A synthesised dataset's summary: the fields its table shows, and the whole of it
    (truth/meta.json's ``summary``)."""

    scenario: str
    seed: int
    noise: Any
    duration_s: float
    path_length_m: float
    scans: int
    returns: int
    roll_peak_deg: float
    roll_peak_l_m: float
    ground_ahead_of_laser_m: float
    labels: dict[str, int]
    timings: dict[str, float]
    summary: Mapping[str, Any] = field(repr=False, compare=False)

    @classmethod
    def of(cls, summary: Mapping[str, Any]) -> Self:
        return cls(**_values(cls, summary, ("summary",)), summary=summary)

    def to_dict(self) -> dict[str, Any]:
        return dict(self.summary)


@dataclass(frozen=True)
class StageRun:
    """A stage in a run of the pipeline: whether it ran (else it was up to date) and
    for how long."""

    ran: bool
    seconds: float


@dataclass(frozen=True)
class PipelineResult:
    """A run of the pipeline on one dataset: each stage's StageRun, Table 1, whether it
    is shown beside the paper's."""

    dataset: str
    run: str
    stages: dict[str, StageRun]
    controllers: dict[str, Row]
    compare_with_paper: bool

    def to_dict(self) -> dict[str, Any]:
        """The row of a batch."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["stages"] = {k: {"ran": v.ran, "seconds": v.seconds} for k, v in self.stages.items()}
        return out
