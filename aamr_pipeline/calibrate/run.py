"""`aamr calibrate DATASET`: read the log as `aamr ingest` does, estimate the laser's
clock offset, boresight and lever arm (calibrate.core), write calibration.json and its
figures (the cost along each parameter, a cross-section before and after), and with
``write`` the estimates into dataset.toml, its previous text kept as comments."""

from __future__ import annotations

import time
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..config import AamrConfig
from ..errors import DataError
from ..io import atomic_path, write_json, write_text
from ..results import CalibrationResult
from .core import (
    NAMES,
    CalibrationOptions,
    Estimate,
    Problem,
    cost_profile,
    estimate,
    subsample,
)
from .drift import DriftPrior

CONVENTION = "t_ins = t_laser + time_offset_s"
# calibration.json, the cost along each parameter (where any is constrained), a section.
FILES = ("calibration.json", "calibration-cost.png", "calibration-section.png")


def load_problem(dataset: Path | str, cfg: AamrConfig, opts: CalibrationOptions):
    """The dataset read as `aamr ingest` reads it (sources, checked poses, the laser's
    clock and mount), its scans subsampled; returns (problem, sources, scan step)."""
    from ..ingest.core import IngestOptions, open_sources, read_navigation, registration
    from ..ingest.register import PoseInterpolator
    from ..ingest.sources import iter_scans, sharing

    src = open_sources(dataset, IngestOptions())
    with sharing(src.ins_path, src.ins_format, src.laser_path, src.laser_format):
        nav = read_navigation(src, cfg.ingest)
        reg = registration(src, nav, cfg.ingest, IngestOptions())
        blocks = list(
            iter_scans(src.laser_path, src.spec.laser, src.laser_format, cfg.ingest.chunk_scans)
        )
    # Positions about their mean: the candidates' differences are of micrometres.
    centre = nav.poses.position.mean(axis=0)
    reg = replace(reg, interp=PoseInterpolator(nav.poses.position - centre, nav.poses.quat))
    block, step = subsample(blocks, reg, opts)
    lc = src.spec.sensors.laser
    if lc.mount_rpy_deg is None or lc.mount_xyz_m is None:  # ingest's rig check refuses it
        raise DataError(
            f"{src.ds.toml}: sensors.laser: the mount (mount_xyz_m, mount_rpy_deg) is not stated"
        )
    theta0 = np.array([reg.clock.offset_s, *lc.mount_rpy_deg, *lc.mount_xyz_m], dtype=float)
    drift = DriftPrior.of(src.spec.sensors.ins)
    return Problem(block, reg, theta0, centre, drift), src, step


def check_out(dataset: Path, out: Path | None) -> Path:
    """The folder calibration.json goes to: ``out`` (made if missing), else the dataset."""
    folder = Path(dataset) if out is None else Path(out)
    if folder.exists() and not folder.is_dir():
        raise DataError(f"--out {folder}: not a folder")
    return folder


def run_calibrate(
    dataset: Path | str,
    cfg: AamrConfig,
    opts: CalibrationOptions | None = None,
    out: Path | str | None = None,
    write: bool = False,
    figures: bool = True,
) -> CalibrationResult:
    """Calibrate ``dataset``; returns what calibration.json holds."""
    t0 = time.perf_counter()
    opts = opts or CalibrationOptions()
    dataset = Path(dataset)
    folder = check_out(dataset, None if out is None else Path(out))
    problem, src, step = load_problem(dataset, cfg, opts)
    t_load = time.perf_counter() - t0
    est = estimate(problem, opts)
    result = describe(est, problem, src, opts, step)
    folder.mkdir(parents=True, exist_ok=True)
    t1 = time.perf_counter()
    if figures:
        if est.constrained.any():
            cost_figure(folder / FILES[1], problem, est, opts)
        section_figure(folder / FILES[2], problem, est, opts)
    result["timings"] = {
        "load_s": t_load,
        **est.timings,
        "figures_s": time.perf_counter() - t1,
        "total_s": time.perf_counter() - t0,
    }
    if write:
        result["wrote"] = write_dataset_toml(src.ds.toml, result)
    write_json(folder / FILES[0], result)
    return CalibrationResult.of(result)


def describe(est: Estimate, problem: Problem, src, opts: CalibrationOptions, step: int) -> dict:
    """calibration.json: each parameter's stated and estimated value, its 1 sigma,
    whether it was estimated and whether the log constrains it."""

    def entry(idx: list[int], scale: float = 1.0) -> dict:
        def v(a):
            vals = [None if not np.isfinite(a[i]) else float(a[i]) * scale for i in idx]
            return vals[0] if len(idx) == 1 else vals

        def b(a):
            vals = [bool(a[i]) for i in idx]
            return vals[0] if len(idx) == 1 else vals

        return {
            "value": v(est.theta),
            "stated": v(problem.theta0),
            "sigma": v(est.sigma),
            "sigma_drift": v(est.sigma_drift),
            "estimated": b(est.estimated),
            "constrained": b(est.constrained),
        }

    free = [i for i in range(len(NAMES)) if est.estimated[i]]
    corr = {
        NAMES[i]: {NAMES[j]: float(est.correlation[i, j]) for j in free if est.constrained[j]}
        for i in free
        if est.constrained[i]
    }
    return {
        "dataset": src.ds.name,
        "convention": CONVENTION,
        "time_offset_s": entry([0]),
        "mount_rpy_deg": entry([1, 2, 3]),
        "mount_xyz_m": entry([4, 5, 6]),
        "unconstrained": est.weak,
        "correlation": corr,
        "measure": {
            "name": f"point-to-plane distance between returns seen {opts.rule.min_gap_s:g} s "
            "or more apart (calibrate.measure)",
            "before": est.before,
            "after": est.after,
        },
        "options": {
            "params": list(opts.params),
            "measure": opts.measure,
            "scan_step": step,
            "scans": len(problem.block),
            "returns": problem.n_points,
            "radius_m": opts.rule.radius_m,
            "min_gap_s": opts.rule.min_gap_s,
            "neighbours": opts.rule.neighbours,
            "max_plane_rms_m": opts.rule.max_plane_rms_m,
            "max_queries": opts.rule.max_queries,
            "loss_scale_m": opts.loss_scale_m,
        },
        "rounds": est.rounds,
    }


def write_dataset_toml(toml: Path, result: dict) -> list[str]:
    """dataset.toml with the estimated, constrained values in [sensors.laser]; the text
    it replaces kept at its end as comments. Returns the keys changed."""
    old = toml.read_text(encoding="utf-8")
    doc = tomllib.loads(old)
    laser = doc.setdefault("sensors", {}).setdefault("laser", {})
    changed = []
    for key in ("time_offset_s", "mount_rpy_deg", "mount_xyz_m"):
        e = result[key]
        value, ok = e["value"], e["constrained"]
        if isinstance(value, list):
            if not any(ok):
                continue
            stated = e["stated"]
            laser[key] = [
                round(v if c else s, 9) for v, s, c in zip(value, stated, ok, strict=True)
            ]
        elif ok:
            laser[key] = round(value, 9)
        else:
            continue
        changed.append(key)
    if not changed:
        return []
    import tomli_w

    text = tomli_w.dumps(doc)
    text += "\n# The dataset.toml this one replaced (aamr calibrate --write):\n" + "".join(
        f"# {line}\n" for line in old.splitlines()
    )
    write_text(toml, text)
    return changed


# --------------------------------------------------------------------------- figures
def cost_figure(path: Path, problem: Problem, est: Estimate, opts: CalibrationOptions) -> None:
    """The cost along each parameter about the estimate (the others held), pairs made
    at the estimate; the estimate and its 1 sigma marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    prof = cost_profile(problem, est.theta, est.theta, opts)
    units = [("ms", 1e3), ("deg", 1.0), ("deg", 1.0), ("deg", 1.0)] + [("mm", 1e3)] * 3
    fig, axes = plt.subplots(2, 4, figsize=(13, 6), constrained_layout=True)
    for i, (name, ax) in enumerate(zip(NAMES, axes.ravel(), strict=False)):
        vals, costs = prof[name]
        unit, f = units[i]
        ax.plot(vals * f, costs * 1e6, "o-", ms=3)
        ax.axvline(est.theta[i] * f, color="k", lw=0.8)
        if np.isfinite(est.sigma[i]):
            for s in (-1, 1):
                ax.axvline((est.theta[i] + s * est.sigma[i]) * f, color="k", lw=0.5, ls=":")
        state = "constrained" if est.constrained[i] else "unconstrained"
        if not est.estimated[i]:
            state = "not estimated"
        ax.set_title(f"{name.rsplit('_', 1)[0]} ({state})", fontsize=9)
        ax.set_xlabel(unit)
        if i % 4 == 0:
            ax.set_ylabel("mean soft-L1 cost (mm²)")
    axes.ravel()[-1].axis("off")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)


def section_figure(
    path: Path, problem: Problem, est: Estimate, opts: CalibrationOptions, half_m: float = 0.15
) -> None:
    """A cross-section of the subsample's cloud, across the vehicle's track where the
    passes overlap most, at the stated and at the estimated calibration; the returns
    coloured by time (the passes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .measure import make_pairs

    xyz0, t0 = problem.cloud(problem.theta0)
    pairs = make_pairs(xyz0, t0, replace(opts.rule, max_queries=5000))
    at = np.median(xyz0[pairs.query], axis=0) if len(pairs) else xyz0.mean(axis=0)
    # The track's direction there: the poses' nearest to it.
    ip = problem.reg.interp
    pos = np.column_stack([ip.px, ip.py])
    k = int(np.argmin(np.hypot(*(pos - at[:2]).T)))
    d = pos[min(k + 1, len(pos) - 1)] - pos[max(k - 1, 0)]
    d = d / max(np.hypot(*d), 1e-9)
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True, constrained_layout=True)
    for ax, theta, title in (
        (axes[0], problem.theta0, "stated calibration"),
        (axes[1], est.theta, "estimated calibration"),
    ):
        xyz, t = problem.cloud(theta)
        rel = xyz[:, :2] - at[:2]
        along = rel @ d
        across = rel @ np.array([-d[1], d[0]])
        sel = np.abs(along) <= half_m
        sc = ax.scatter(across[sel], xyz[sel, 2], c=t[sel] - t.min(), s=2, cmap="viridis")
        ax.set_title(f"{title}: returns within {half_m:g} m of a section across the track")
        ax.set_ylabel("z (m, about the poses' mean)")
        ax.set_aspect("equal", adjustable="datalim")
    axes[1].set_xlabel("across the track (m)")
    fig.colorbar(sc, ax=axes, label="time (s)")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
