"""The replay's ground model alone (replay.ground.OnlineGround, in this one process):
what an update costs, and how each of the estimator's numerical choices moves it.

The bundled sample's registered returns (ingest's points.parquet) are handed over in the
order of their scans, an update every --period s of log (0.2: the replay's default) with
the returns that came before it, the ones behind the robot dropped as the replay drops
them. For each variant: the update's median / p99 time, the real-time factor the
ground model alone would allow (the period over the mean update: the replay at --rate
max cannot go faster), and how far its last planes lie from the default's (largest
|dh| in mm and |droll|, |dpitch| in degrees over the analysed window). The default runs
first and last (its two medians show the host's drift within the run); the last but one
variant makes every cheaper choice at once. The ground model runs the local planes'
compiled kernels, as the replay's process does (model.ground.load_compiled_kernels); the
second variant is the default on the NumPy path (`kernels = "numpy"`), the same planes.

--quick: the default on both paths (compiled, NumPy), on the bundled sample cut down to the
scans of a 2.5 m window (benchkit.quick_sample), its first 2 s of returns.

Usage: python bench/bench_ground_online.py [--period 0.2] [--quick] [--work DIR]
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pandas as pd
from benchkit import BUNDLED, fig, parser, quick_sample, record, work_dir

from aamr_pipeline.config import load_named
from aamr_pipeline.ingest.dataset import Dataset
from aamr_pipeline.ingest.run import run_ingest
from aamr_pipeline.model import ground
from aamr_pipeline.replay.ground import OnlineGround
from aamr_pipeline.rundir import RunDir

# (name, terrain overrides of the config, GroundParams overrides, OnlineGround's reach_m)
VARIANTS = [
    ("default", {}, {}, 1.0),
    ("default, NumPy local planes", {}, {}, 1.0),
    ("dem cell 0.10 m", {"dem_cell_m": 0.10}, {}, 1.0),
    ("fit iterations 1 (3)", {}, {"fit_iterations": 1}, 1.0),
    ("levelling iterations 1 (3)", {}, {"level_iterations": 1}, 1.0),
    ("no scan-line levelling", {"level_scan_lines": False}, {}, 1.0),
    ("no twicing", {}, {"fit_twicing": False}, 1.0),
    ("one band per grid (fit_band_lines 0)", {"fit_band_lines": 0}, {}, 1.0),
    ("corridor +-2.5 m (4)", {"corridor_half_width_m": 2.5}, {}, 1.0),
    ("reach 0.5 m (1)", {}, {}, 0.5),
    ("band groups of 60 lines (120)", {"fit_band_lines": 60}, {}, 1.0),
    ("band groups of 240 lines (120)", {"fit_band_lines": 240}, {}, 1.0),
    ("levelling planes sigma 2 cells (3)", {}, {"level_sigma_cells": 2.0}, 1.0),
    ("fit planes sigma 0.75 cells (1)", {"fit_sigma_cells": 0.75}, {}, 1.0),
    ("opening window 0.25 m (0.40)", {"opening_window_m": 0.25}, {}, 1.0),
    (
        "all of the above at once",
        {
            "dem_cell_m": 0.10,
            "level_scan_lines": False,
            "fit_band_lines": 0,
            "corridor_half_width_m": 2.5,
        },
        {"fit_iterations": 1, "fit_twicing": False},
        0.5,
    ),
    ("default, again", {}, {}, 1.0),
]


def feed(points: pd.DataFrame, plan: pd.DataFrame, cfg, g_over: dict, reach: float, period):
    """Every update's seconds and the ground model at the end."""
    og = OnlineGround(plan, cfg, reach_m=reach)
    if g_over:
        og.p = replace(og.p, **g_over)
    t_scan = points.groupby("scan").t.transform("max").to_numpy()
    slot = np.floor((t_scan - t_scan.min()) / period).astype(np.int64)
    cols = {k: points[k].to_numpy() for k in ("x", "y", "z", "t")}
    scan = points.scan.to_numpy()
    cuts = np.flatnonzero(np.diff(slot)) + 1
    bounds = np.concatenate([[0], cuts, [slot.size]])
    plan_t, plan_l = plan.t.to_numpy(float), plan.l.to_numpy(float)
    took = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        og.receive({**{k: v[a:b] for k, v in cols.items()}, "scan": scan[a:b]})
        t_now = float(t_scan[b - 1])
        og.forget_behind(float(np.interp(t_now, plan_t, plan_l)))  # where the robot is
        if og.pending:
            c = time.perf_counter()
            og.update()
            took.append(time.perf_counter() - c)
    return np.asarray(took), og


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--period", type=float, default=0.2, help="s of log between updates")
    args = ap.parse_args()
    base = load_named("aamr")
    with work_dir(args.work) as tmp:
        dataset = quick_sample(tmp / "quick-sample") if args.quick else BUNDLED
        window = Dataset(dataset).spec.analysis.window_l_m
        run_ingest(dataset, tmp / "run", base)
        run = RunDir(tmp / "run")
        points = run.read_table("ingest/points.parquet")
        points = points.sort_values(["scan", "t"], kind="stable").reset_index(drop=True)
        plan = run.read_table("ingest/trajectory.parquet")
        variants = VARIANTS
        if args.quick:
            points = points[points.t <= points.t.min() + 2.0]
            variants = VARIANTS[:2]
        ref = None
        print(f"an update every {args.period:g} s of log, {len(points)} returns")
        print(
            f"  {'variant':<38} {'updates':>7} {'median':>7} {'p99':>7} {'RTF bound':>9}"
            f"  {'|dh| mm':>7} {'|droll|':>7} {'|dpitch|':>8}"
        )
        ground.load_compiled_kernels()
        figures = []
        default_ms = None
        for name, t_over, g_over, reach in variants:
            kernels = "numpy" if "NumPy" in name else "compiled"
            cfg = base.model_copy(
                update={
                    "terrain": base.terrain.model_copy(update=t_over),
                    "compute": base.compute.model_copy(update={"kernels": kernels}),
                }
            )
            took, og = feed(points, plan, cfg, g_over, reach, args.period)
            inside = (og.l >= window[0]) & (og.l <= window[1])
            planes = np.column_stack([og.h, np.degrees(og.roll), np.degrees(og.pitch)])[inside]
            if ref is None:
                ref = planes
            d = (
                np.nanmax(np.abs(planes - ref), axis=0)
                if np.isfinite(planes).any()
                else [np.nan] * 3
            )
            print(
                f"  {name:<38} {took.size:>7} {np.median(took) * 1e3:>7.1f} "
                f"{np.quantile(took, 0.99) * 1e3:>7.1f} {args.period / took.mean():>9.2f}"
                f"  {d[0] * 1e3:>7.2f} {d[1]:>7.3f} {d[2]:>8.3f}"
            )
            med = float(np.median(took) * 1e3)
            default_ms = med if default_ms is None else default_ms
            against = None if name == "default" else f"the default, {default_ms:.1f} ms"
            note = f"RTF bound {args.period / took.mean():.2f}x; dh up to {d[0] * 1e3:.2f} mm"
            what = f"the replay's ground model, {name}: update, median"
            ratio = None if against is None else default_ms / med
            figures.append(fig(what, med, "ms", against, ratio, note))
    period = "" if args.period == 0.2 else f" --period {args.period:g}"
    record("bench_ground_online", figures, args.quick, f"bench/bench_ground_online.py{period}")


if __name__ == "__main__":
    main()
