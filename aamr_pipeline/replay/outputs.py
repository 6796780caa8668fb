"""The replay's outputs, once the log has played, written by its stage writer (rundir):
timeseries.parquet (simulate's columns, the controller and std, written a chunk of
steps at a time), latency.parquet, planes.parquet, summary.json, and the summary as the
recording's markdown."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from ..memory import peak_rss_mb
from .latency import latency_summary, loop_rtf

if TYPE_CHECKING:
    from ..rundir import StageWriter
    from .loop import Replay


def write_results(rp: Replay, wall: float, rate, out: StageWriter) -> dict:
    """The replay's tables (in the contract's schemas) and summary.json written by
    ``out``; returns the summary."""
    summary, tables = results(rp, wall, rate, out)
    for name, df in tables.items():
        out.table(name, df)
    out.json("summary.json", summary)
    return summary


def results(
    rp: Replay, wall: float, rate, out: StageWriter
) -> tuple[dict, dict[str, pd.DataFrame]]:
    """The summary and the tables of the replay; timeseries.parquet is written by
    ``out`` a chunk of steps at a time (simulate.evaluate_chunks), so that a long
    run's evaluation does not hold every step's figures at once."""
    from ..simulate.core import summarise

    lat = rp.rows.frame()
    series = write_timeseries(rp, lat, out.path("timeseries.parquet"))
    timing = _timing(rp, lat, wall, rate)  # peak memory read before Table 1's rows
    summary = {
        "dataset": str(rp.src.ds.toml.parent),
        "controller": rp.name,
        "rate": "max" if rate is None else rate,
        "window_l_m": list(rp.window),
        "compare_with_paper": rp.src.spec.analysis.compare_with_paper,
        "controllers": summarise(series, rp.cfg.robot),
        **timing,
    }
    g = rp.planes
    tables = {
        "latency.parquet": lat,
        "planes.parquet": pd.DataFrame(
            {
                "l": g.l,
                "h": g.h,
                "roll": g.roll,
                "pitch": g.pitch,
                "valid": g.valid,
                "observed_at": g.observed_at,
            }
        ),
    }
    return summary, tables


def write_timeseries(rp: Replay, lat: pd.DataFrame, path: Path) -> dict:
    """timeseries.parquet: the controller's and std's steps evaluated (simulate's
    columns); returns Table 1's columns of every step of each (summarise)."""
    from ..io import ChunkedParquetWriter
    from ..rundir import TIMESERIES

    K = rp.K
    steps = lat[lat.step >= 0]
    series = {}  # Table 1's columns of every step (summarise), not the whole table
    d0 = np.tile(np.asarray(rp.cfg.robot.d0_m, float), (K, 1))
    with ChunkedParquetWriter(path, TIMESERIES) as out:
        for name, dd, uu in ((rp.name, rp.d, rp.u), ("std", d0, np.zeros((K, 2)))):
            solve = steps.controller_s.to_numpy() if name == rp.name else np.zeros(K)
            kept = _write_series(rp, out, name, dd, uu, solve)
            series[name] = {c: np.concatenate(v) for c, v in kept.items()} | {
                "u1": uu[:, 0],
                "u2": uu[:, 1],
                "solve_s": solve,
            }
    return series


def _write_series(rp: Replay, out, name: str, dd, uu, solve) -> dict[str, list]:
    """One controller's steps (legs ``dd``, commands ``uu``, its solve times) evaluated
    and written to ``out`` chunk by chunk; returns the chunks of Table 1's columns."""
    from types import SimpleNamespace

    from ..rundir import TIMESERIES, conform
    from ..simulate.core import evaluate_chunks, series_table

    cfg, ctx = rp.cfg, rp.ctx
    if ctx.x is None or ctx.y is None:  # online_context gives the path at every step
        raise ValueError("the replay's controller context has no path")
    plant = {"x": ctx.x, "y": ctx.y, "yaw": ctx.yaw, **rp.plant}
    objective = "orientation" if name.endswith("orientation") or name == "std" else "stability"
    kept: dict[str, list] = {c: [] for c in ("h", "roll", "dgamma", "beta")}
    for a, b, ev in evaluate_chunks(
        plant,
        dd[:, 0],
        dd[:, 1],
        cfg.robot,
        cfg.contact,
        rp.T,
        rp.ccfg.pfc.height_scale_m,
        ctx.path_terms,
    ):
        rows = {
            "d1": dd[a:b, 0],
            "d2": dd[a:b, 1],
            "u1": uu[a:b, 0],
            "u2": uu[a:b, 1],
            **ev.series,
            "cost": ev[f"cost_{objective}"],
            "solve_s": solve[a:b],
            "coincident": [
                rp.coincident_at(k).tolist() if name == rp.name else [] for k in range(a, b)
            ],
        }
        at = SimpleNamespace(t=ctx.t[a:b], l=ctx.l[a:b])
        out.write(conform(series_table(name, at, rows), TIMESERIES))
        for c, v in kept.items():
            v.append(ev[c])
    return kept


def _timing(rp: Replay, lat: pd.DataFrame, wall: float, rate) -> dict:
    """The summary's timing: the latency summary, the log's span and the wall time,
    the real-time factors, peak memory, the ground model's schedule and the counts."""
    T = rp.T
    span = (lat.t.iloc[-1] - lat.t.iloc[0] + T) if len(lat) else 0.0
    # The kernel's high-water mark and the resident set sampled each cycle are both
    # read from its per-CPU counters, each within a few dozen pages: the peak is no
    # less than any sample.
    sampled = float(lat.rss_mb.max()) if len(lat) else float("nan")
    loop_peak = max(peak_rss_mb(), sampled) if np.isfinite(sampled) else peak_rss_mb()
    return {
        "latency": latency_summary(lat, T),
        "log_s": span,
        "wall_s": wall,
        "real_time_factor": span / wall if wall > 0 else None,
        "loop_real_time_factor": loop_rtf(span, wall, lat, rp.tail_s, rate),
        "peak_rss_mb": loop_peak + rp.ground.peak_rss_mb,
        "peak_rss_mb_loop": loop_peak,
        "peak_rss_mb_ground": rp.ground.peak_rss_mb,
        "ground_start_s": rp.ground.start_s,
        "ground_processes": rp.ground.processes,
        "ground_update_s": rp.due + 1e-9,
        "ground_latency_s": rp.delay * T,
        "loop_scheduling": rp.scheduling,
        "counts": rp.tally | {"cycles": len(rp.rows), "steps": rp.K},
    }


def summary_markdown(s: dict) -> str:
    lat = s["latency"]
    rows = "\n".join(
        f"| {k} | {v['median_ms']:.2f} | {v['p99_ms']:.2f} | {v['max_ms']:.2f} |"
        for k, v in lat.items()
        if isinstance(v, dict) and v.get("n")
    )
    c = s["controllers"][s["controller"]]
    return (
        f"# replay of {s['dataset']} ({s['controller']})\n\n"
        f"dh max {c['dh_max_m'] * 100:.2f} cm, roll max {c['roll_max_deg']:.2f} deg, "
        f"dgamma max {c['dgamma_max_deg']:.2f} deg, beta min {c['beta_min_deg']:.2f} deg\n\n"
        f"| step | median ms | p99 ms | max ms |\n|---|---|---|---|\n{rows}\n\n"
        f"cycles past the {lat['deadline_ms']:.0f} ms deadline: {lat['cycles_past_deadline']} "
        f"of {lat['cycles']}; real-time factor {s['real_time_factor']:.1f}"
        + (
            f" (the loop alone {s['loop_real_time_factor']:.1f})"
            if s.get("loop_real_time_factor")
            else ""
        )
        + "\n"
    )
