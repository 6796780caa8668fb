"""Accuracy of theta(l) against the generator's truth: roll and pitch RMS and max (deg),
the height's common offset and its spread with the offset removed (cm), and the same for
the wheel-contact heights (model/contacts.parquet against truth/contacts.parquet, every
wheel: the common offset, the spread and the largest error with it removed), for the bundled
sample and noise-free (--noise 0) soergel, slope and random runs, with the ground
estimator of the model stage ("fit") beside the lowest-return grid it replaced
("lowest", wheel footprints sampled at the cell, no scan-line levelling), both measured
in this run on the same ingest.

Targets (issue: theta(l) to a tenth of a degree): bundled sample roll and pitch RMS <=
0.10, max <= 0.40 deg, height std <= 0.3 cm; noise-free runs RMS <= 0.05, max <= 0.25.
--quick: the bundled sample only, cut down to the scans of a 2.5 m window
(benchkit.quick_sample), over that window.
Usage: python bench/bench_planes.py [--quick] [--work DIR]
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from benchkit import BUNDLED, QUICK_WINDOW, fig, parser, quick_sample, record, synth, work_dir

from aamr_pipeline.config import load_named
from aamr_pipeline.ingest.run import run_ingest
from aamr_pipeline.model.run import run_model
from aamr_pipeline.rundir import RunDir

CFG = load_named("aamr")
LOWEST = CFG.model_copy(
    update={
        "terrain": CFG.terrain.model_copy(
            update={
                "ground_estimator": "lowest",
                "level_scan_lines": False,
                "contact_along_m": CFG.terrain.dem_cell_m,
            }
        )
    }
)
TARGETS = {"sample": (0.10, 0.40), "noise-free": (0.05, 0.25)}


def errors(run, ds, window) -> dict[str, float]:
    est = RunDir(run).read_table("model/planes.parquet")
    truth = pd.read_parquet(ds / "truth" / "planes.parquet")
    m = est.merge(truth, on="l", suffixes=("", "_t"))
    m = m[(m.l >= window[0] - 1e-9) & (m.l <= window[1] + 1e-9) & m.valid]
    dr, dp = (np.degrees(m[c] - m[f"{c}_t"]).to_numpy() for c in ("roll", "pitch"))
    dh = (m.h - m.h_t).to_numpy() * 100
    return {
        "roll_rms": float(np.sqrt(np.mean(dr**2))),
        "roll_max": float(np.abs(dr).max()),
        "pitch_rms": float(np.sqrt(np.mean(dp**2))),
        "pitch_max": float(np.abs(dp).max()),
        "h_offset_cm": float(dh.mean()),
        "h_std_cm": float(dh.std()),
    } | contact_errors(run, ds, window)


def planes_figures(name: str, fit: dict, low: dict, target: float) -> list[dict]:
    """The model's roll and pitch RMS beside the lowest-return grid's, its height spread."""
    out = []
    for key, what in (("roll_rms", "roll"), ("pitch_rms", "pitch")):
        ratio = low[key] / fit[key] if fit[key] > 0 else None
        base = f"the lowest-return grid, {low[key]:.3f}°"
        out.append(
            fig(f"ϑ(l) {what} error, {name}, RMS", fit[key], "°", base, ratio, f"target {target}°")
        )
    out.append(fig(f"ϑ(l) height spread, {name}", fit["h_std_cm"], "cm"))
    return out


def contact_errors(run, ds, window) -> dict[str, float]:
    """Contact heights of every wheel against the truth's: common offset, spread and
    largest error with the offset removed (cm)."""
    est = RunDir(run).read_table("model/contacts.parquet")
    truth = pd.read_parquet(ds / "truth" / "contacts.parquet")
    m = est.merge(truth, on=["l", "wheel"], suffixes=("", "_t"))
    m = m[(m.l >= window[0] - 1e-9) & (m.l <= window[1] + 1e-9) & m.valid & m.valid_t]
    dz = (m.z - m.z_t).to_numpy() * 100
    return {
        "c_offset_cm": float(dz.mean()),
        "c_std_cm": float(dz.std()),
        "c_max_cm": float(np.abs(dz - dz.mean()).max()),
    }


def main() -> None:
    args = parser(__doc__).parse_args()
    with work_dir(args.work) as work:
        if args.quick:
            cases = [("sample", quick_sample(work / "quick-sample"), QUICK_WINDOW)]
        else:
            cases = [("sample", BUNDLED, (0.0, 13.4))]
        scenarios = [] if args.quick else ["soergel", "slope", "random"]
        for sc in scenarios:
            length = 2.0 if args.quick else 13.4
            ds = synth(work / f"{sc}-n0", scenario=sc, seed=7, noise=False, length_m=length)
            cases.append((f"{sc} --noise 0", ds, (0.0, length)))
        print(
            f"{'run':<18} {'estimator':<8} {'roll RMS':>8} {'max':>6} {'pitch RMS':>9} "
            f"{'max':>6} {'h off cm':>8} {'h std cm':>8} | contacts: {'off cm':>6} "
            f"{'std cm':>6} {'max cm':>6} | target (RMS, max)"
        )
        figures = []
        for name, ds, window in cases:
            run = work / f"run-{name.split()[0]}"
            run_ingest(ds, run, CFG)
            target = TARGETS["sample" if name == "sample" else "noise-free"]
            got = {}
            for label, cfg in (("lowest", LOWEST), ("fit", CFG)):
                run_model(run, cfg, window=window)
                e = errors(run, ds, window)
                print(
                    f"{name:<18} {label:<8} {e['roll_rms']:8.3f} {e['roll_max']:6.3f} "
                    f"{e['pitch_rms']:9.3f} {e['pitch_max']:6.3f} {e['h_offset_cm']:8.3f} "
                    f"{e['h_std_cm']:8.3f} |           {e['c_offset_cm']:6.3f} "
                    f"{e['c_std_cm']:6.3f} {e['c_max_cm']:6.3f} | <= {target[0]}, {target[1]} deg",
                    flush=True,
                )
                got[label] = e
            figures += planes_figures(name, got["fit"], got["lowest"], target[0])
    record("bench_planes", figures, quick=args.quick)


if __name__ == "__main__":
    main()
