"""Benchmark of `aamr calibrate`: accuracy against synth's truth and speed.

1. Accuracy: synthetic `random` lanes driven out and back (16 m, the way back 1.5 times
   faster, noise on or off), each with its own seed and a draw of undeclared mount and
   clock errors (uniform within 1 deg per axis, 50 ms, 2 cm); the estimate's error per
   parameter, "-" where it is reported unconstrained (left at its stated value).
   The point-to-point measure beside the point-to-plane one on the first lane.
2. Speed: a lane of about one minute driven out and back, calibrated on two cores.

Writes the accuracy table between the markers of docs/calibration.md (``--doc``).
--quick: one short lane, noise off, also the speed's lane (without the figures the first
calibration drew), calibrated with two rounds of two iterations on at most 50 000
returns (QUICK); no table written.
Usage: python bench/bench_calibrate.py [--seeds 5] [--doc]
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from benchkit import ROOT, fig, parser, record, work_dir

from aamr_pipeline.calibrate.core import CalibrationOptions
from aamr_pipeline.calibrate.run import run_calibrate
from aamr_pipeline.config import load_named

DOC = ROOT / "docs" / "calibration.md"
BEGIN, END = "<!-- bench_calibrate: begin -->", "<!-- bench_calibrate: end -->"
UNITS = [("clock ms", 1e3), ("roll deg", 1), ("pitch deg", 1), ("yaw deg", 1)]
UNITS += [("x mm", 1e3), ("y mm", 1e3), ("z mm", 1e3)]
# --quick: the fewest rounds, iterations and returns (the code paths, not the accuracy).
QUICK = {"rounds": 2, "iterations": 2, "max_points": 50_000}


def synth(out: Path, **opts) -> Path:
    """A synthetic dataset at ``out`` (made once, reused when it is there)."""
    if not (out / "dataset.toml").is_file():
        from aamr_pipeline.synth.generate import run_synth
        from aamr_pipeline.synth.scenarios import SynthOptions

        run_synth(out, SynthOptions(**opts), load_named("laurel"), load_named("aamr"), force=True)
    return out


def draw(seed: int) -> dict:
    rng = np.random.default_rng([seed, 34])
    return {
        "inject_mount_rpy_deg": tuple(float(v) for v in rng.uniform(-1, 1, 3)),
        "inject_mount_xyz_m": tuple(float(v) for v in rng.uniform(-0.02, 0.02, 3)),
        "inject_clock_s": float(rng.uniform(-0.05, 0.05)),
    }


def errors(ds: Path, out: Path, measure: str = "plane", **opts) -> tuple[list, dict]:
    r = run_calibrate(ds, load_named("aamr"), CalibrationOptions(measure=measure, **opts), out=out)
    truth = json.loads((ds / "truth" / "calibration.json").read_text())["true"]
    est = [r.time_offset_s["value"], *r.mount_rpy_deg["value"], *r.mount_xyz_m["value"]]
    ok = [r.time_offset_s["constrained"], *r.mount_rpy_deg["constrained"]]
    ok += r.mount_xyz_m["constrained"]
    tru = [truth["time_offset_s"], *truth["mount_rpy_deg"], *truth["mount_xyz_m"]]
    row = [(e - t) * f if c else None for e, t, c, (_, f) in zip(est, tru, ok, UNITS, strict=True)]
    return row, r


def fmt(v) -> str:
    return "-" if v is None else f"{v:+.3f}"


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--doc", action="store_true", help="write the table into the docs")
    a = ap.parse_args()
    quick = a.quick
    opts = QUICK if quick else {}
    length = 4.0 if quick else 16.0
    rows = []
    with work_dir(a.work) as work:
        seeds = [1] if quick else list(range(1, a.seeds + 1))
        for noise in (False,) if quick else (False, True):
            for seed in seeds:
                kw = dict(scenario="random", seed=seed, length_m=length, run_in_m=0.5)
                kw |= dict(run_out_m=1.0, noise=noise, path="out-and-back", **draw(seed))
                ds = synth(work / f"lane-{seed}-{int(noise)}", **kw)
                try:
                    row, r = errors(ds, work / f"cal-{seed}-{int(noise)}", **opts)
                except Exception as err:  # a lane too short to overlap (quick)
                    print(f"seed {seed}: {err}")
                    continue
                rows.append((seed, noise, row, r))
                t = r.timings["total_s"]
                m = r.measure
                print(
                    f"seed {seed} noise {int(noise)}: "
                    + " ".join(f"{n}={fmt(v)}" for (n, _), v in zip(UNITS, row, strict=True))
                    + f"  median {m['before']['median_point_to_plane_m'] * 1e3:.1f} -> "
                    f"{(m['after']['median_point_to_plane_m'] or 0) * 1e3:.1f} mm, {t:.1f} s",
                    flush=True,
                )
        if rows and not quick:
            ds = work / "lane-1-1"
            prow, pr = errors(ds, work / "cal-point", "point")
            print("point-to-point, seed 1 noise 1: " + " ".join(map(fmt, prow)), flush=True)
        # Speed: about one minute of log (44 m of lane out and back).
        if quick:
            ds = work / "lane-1-0"
        else:
            ds = synth(
                work / "minute",
                scenario="random",
                seed=11,
                length_m=44.0,
                run_in_m=0.5,
                run_out_m=1.0,
                path="out-and-back",
                **draw(11),
            )
        t0 = time.perf_counter()
        speed = None
        try:
            r = run_calibrate(
                ds,
                load_named("aamr"),
                CalibrationOptions(**opts),
                out=work / "cal-minute",
                figures=not quick,  # --quick: the accuracy lane drew them
            )
            wall = time.perf_counter() - t0
            meta = json.loads((ds / "truth" / "meta.json").read_text())["summary"]
            speed = (wall, meta)
            print(
                f"speed: {meta['duration_s']:.1f} s of log, {meta['scans']} scans: "
                f"calibrated in {wall:.1f} s (load {r.timings['load_s']:.1f} s, "
                f"estimate {r.timings['estimate_s']:.1f} s, figures "
                f"{r.timings['figures_s']:.1f} s)",
                flush=True,
            )
        except Exception as err:
            print(f"speed: {err}")
    if a.doc and not quick:
        write_table(rows, prow, wall, meta)
    figures = headline(rows, speed)
    if figures:
        record("bench_calibrate", figures, quick=quick)


def headline(rows, speed) -> list[dict]:
    """The speed, and the worst clock and yaw errors with the noise off and on (the
    full table: docs/calibration.md)."""
    out = []
    if speed is not None:
        wall, meta = speed
        what = f"`aamr calibrate`, {meta['duration_s']:.0f} s of log out and back"
        out.append(fig(what, wall, "s", note=f"{meta['scans']} scans, two cores"))
    for noise in (False, True):
        sel = [r for _, n, r, _ in rows if n == noise]
        for j in (0, 3):  # clock ms, yaw deg
            vals = [abs(r[j]) for r in sel if r[j] is not None]
            if vals:
                name, unit = UNITS[j][0].split()
                what = f"`aamr calibrate`: worst {name} error, noise {'on' if noise else 'off'}"
                out.append(fig(what, max(vals), unit, note=f"{len(sel)} lanes"))
    return out


def write_table(rows, prow, wall: float, meta: dict) -> None:
    head = "| lane | noise | " + " | ".join(n for n, _ in UNITS) + " |"
    lines = [head, "|" + "---|" * (len(UNITS) + 2)]
    for seed, noise, row, _ in rows:
        lines.append(
            f"| seed {seed} | {'on' if noise else 'off'} | "
            + " | ".join(fmt(v) for v in row)
            + " |"
        )
    for noise in (False, True):
        sel = [r for _, n, r, _ in rows if n == noise]
        if not sel:
            continue
        worst = []
        for j in range(len(UNITS)):
            vals = [abs(r[j]) for r in sel if r[j] is not None]
            worst.append(f"{max(vals):.3f}" if vals else "-")
        lines.append(f"| worst | {'on' if noise else 'off'} | " + " | ".join(worst) + " |")
    lines.append("| point-to-point, seed 1 | on | " + " | ".join(fmt(v) for v in prow) + " |")
    lines.append("")
    lines.append(
        f"Speed: {meta['duration_s']:.0f} s of log ({meta['scans']} scans) calibrated in "
        f"{wall:.0f} s on two cores."
    )
    text = DOC.read_text()
    a, b = text.index(BEGIN) + len(BEGIN), text.index(END)
    DOC.write_text(text[:a] + "\n" + "\n".join(lines) + "\n" + text[b:])


if __name__ == "__main__":
    main()
