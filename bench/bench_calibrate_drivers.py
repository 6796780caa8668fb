"""What drives `aamr calibrate`'s errors with the noise on: one choice changed at a time.

The lanes of bench_calibrate (16 m `random` lanes out and back, the way back 1.5 times
faster, each seed its own draw of undeclared errors), the noise on, with one physical or
numerical choice changed from the baseline:
- the INS's error model (sensors.ins: position drift, attitude drift) and the laser's
  range noise, switched off or halved;
- the drive: a lane twice as long, the way back twice as fast, a wider U-turn;
- the measure (calibrate.measure.PairRule's radius, flatness and time gap, the loss's
  scale, the subsample), the search's rounds and iterations, and the search started at
  the true calibration instead of the stated one;
- exact data (the noise off), with the measure's radius and neighbours changed.
Per variant over the seeds: the median and largest |estimate - truth| of each parameter
(where reported constrained), how many were reported unconstrained, and the median of
|error| / 1 sigma (the reported sigma, with the INS's drift; about 0.67 when it is
honest).

Writes the table between the markers of docs/calibration.md (``--doc``) and the runs to
docs/figures/calibration-drivers.json. --quick: one short lane, noise on, two variants,
QUICK's rounds.
Usage: python bench/bench_calibrate_drivers.py [--seeds 5] [--only NAME,...] [--doc]
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
from bench_calibrate import QUICK, UNITS, draw
from benchkit import ROOT, parser, work_dir

from aamr_pipeline.calibrate.core import CalibrationOptions
from aamr_pipeline.calibrate.run import run_calibrate
from aamr_pipeline.config import load_named

DOC = ROOT / "docs" / "calibration.md"
JSON = ROOT / "docs" / "figures" / "calibration-drivers.json"
BEGIN, END = "<!-- bench_calibrate_drivers: begin -->", "<!-- bench_calibrate_drivers: end -->"
INS_OFF = {
    "position drift off": {"position_drift_sigma_m": [0.0, 0.0, 0.0]},
    "position drift halved": {"position_drift_sigma_m": [0.01, 0.01, 0.015]},
    "attitude drift off": {"attitude_drift_sigma_deg": [0.0, 0.0, 0.0]},
}
# name: (changes to the rig's sensors, to SynthOptions, to CalibrationOptions)
VARIANTS: dict[str, tuple[dict, dict, dict]] = {
    "baseline": ({}, {}, {}),
    **{k: ({"ins": v}, {}, {}) for k, v in INS_OFF.items()},
    "both drifts off": (
        {"ins": {"position_drift_sigma_m": [0.0] * 3, "attitude_drift_sigma_deg": [0.0] * 3}},
        {},
        {},
    ),
    "both drifts off, radius 0.1 m": (
        {"ins": {"position_drift_sigma_m": [0.0] * 3, "attitude_drift_sigma_deg": [0.0] * 3}},
        {},
        {"rule": {"radius_m": 0.1}},
    ),
    "range noise off": ({"laser": {"range_noise_sigma_m": 0.0}}, {}, {}),
    "lane 32 m": ({}, {"length_m": 32.0}, {}),
    "back twice as fast": ({}, {"return_speed_ratio": 2.0}, {}),
    "U-turn of 2 m": ({}, {"turn_radius_m": 2.0}, {}),
    "radius 0.5 m": ({}, {}, {"rule": {"radius_m": 0.5}}),
    "radius 0.1 m": ({}, {}, {"rule": {"radius_m": 0.1}}),
    "planes to 2 cm": ({}, {}, {"rule": {"max_plane_rms_m": 0.02}}),
    "loss scale 5 mm": ({}, {}, {"loss_scale": 0.005}),
    "gap 6 s": ({}, {}, {"rule": {"min_gap_s": 6.0}}),
    "500 000 returns": ({}, {}, {"max_points": 500_000}),
    "24 rounds of 8 iterations": ({}, {}, {"rounds": 24, "iterations": 8}),
    # The search started at the true calibration instead of the stated one.
    "started at the truth": ({}, {}, {"start": "truth"}),
    # Exact data: what the measure itself leaves.
    "noise off": ({}, {"noise": False}, {}),
    "noise off, radius 0.5 m": ({}, {"noise": False}, {"rule": {"radius_m": 0.5}}),
    "noise off, radius 0.1 m": ({}, {"noise": False}, {"rule": {"radius_m": 0.1}}),
    "noise off, 16 neighbours": ({}, {"noise": False}, {"rule": {"neighbours": 16}}),
    "noise off, 4 neighbours": ({}, {"noise": False}, {"rule": {"neighbours": 4}}),
    "noise off, started at the truth": ({}, {"noise": False}, {"start": "truth"}),
}


def rig_with(changes: dict):
    """The laurel rig with ``changes`` ({section: {field: value}}) to its sensors."""
    rig = load_named("laurel")
    upd = {sec: getattr(rig, sec).model_copy(update=v) for sec, v in changes.items()}
    return rig.model_copy(update=upd)


def options(changes: dict, quick: bool) -> CalibrationOptions:
    opts = CalibrationOptions(**(QUICK if quick else {}))
    if "rule" in changes:
        opts = replace(opts, rule=replace(opts.rule, **changes["rule"]))
    if "loss_scale" in changes:
        opts = replace(opts, loss_scale_m=changes["loss_scale"])
    for key in ("max_points", "rounds", "iterations"):
        if key in changes:
            opts = replace(opts, **{key: changes[key]})
    return opts


def lane(work: Path, seed: int, rig_changes: dict, synth_changes: dict, quick: bool) -> Path:
    """The seed's lane (made once per rig and drive; the measure's variants share it)."""
    import hashlib

    from aamr_pipeline.synth.generate import run_synth
    from aamr_pipeline.synth.scenarios import SynthOptions

    key = json.dumps([rig_changes, synth_changes], sort_keys=True).encode()
    out = work / f"lane-{seed}-{hashlib.sha1(key).hexdigest()[:8]}"
    if not (out / "dataset.toml").is_file():
        kw = dict(scenario="random", seed=seed, length_m=4.0 if quick else 16.0)
        kw |= dict(run_in_m=0.5, run_out_m=1.0, noise=True, path="out-and-back", **draw(seed))
        opts = SynthOptions(**(kw | synth_changes))
        run_synth(out, opts, rig_with(rig_changes), load_named("aamr"), force=True)
    return out


def from_truth(ds: Path, out: Path, opts: CalibrationOptions) -> dict:
    """calibrate.core.estimate started at the true calibration (truth/calibration.json);
    written to ``out``/calibration.json as the command's entries."""
    from aamr_pipeline.calibrate.core import estimate
    from aamr_pipeline.calibrate.run import load_problem

    truth = json.loads((ds / "truth" / "calibration.json").read_text())["true"]
    problem = load_problem(ds, load_named("aamr"), opts)[0]
    problem.theta0 = np.array(
        [truth["time_offset_s"], *truth["mount_rpy_deg"], *truth["mount_xyz_m"]], dtype=float
    )
    est = estimate(problem, opts)

    def entry(idx):
        return {
            "value": [float(est.theta[i]) for i in idx],
            "sigma": [None if not np.isfinite(est.sigma[i]) else float(est.sigma[i]) for i in idx],
            "constrained": [bool(est.constrained[i]) for i in idx],
        }

    r = {"time_offset_s": entry([0]), "mount_rpy_deg": entry([1, 2, 3])}
    r |= {"mount_xyz_m": entry([4, 5, 6]), "timings": {"total_s": est.timings["estimate_s"]}}
    out.mkdir(parents=True, exist_ok=True)
    (out / "calibration.json").write_text(json.dumps(r))
    return r


def one(ds: Path, out: Path, opts: CalibrationOptions, start: str = "stated") -> dict:
    """The calibration's errors against the truth (a calibration.json already in
    ``out``, from an earlier run with the same --work, is read, not made again)."""
    done = out / "calibration.json"
    if done.is_file():
        r = json.loads(done.read_text())
    elif start == "truth":
        r = from_truth(ds, out, opts)
    else:
        r = run_calibrate(ds, load_named("aamr"), opts, out=out, figures=False).to_dict()
    truth = json.loads((ds / "truth" / "calibration.json").read_text())["true"]
    est, sig, ok = [], [], []
    for key in ("time_offset_s", "mount_rpy_deg", "mount_xyz_m"):
        e = r[key]
        est += np.atleast_1d(e["value"]).tolist()
        sig += [np.nan if s is None else s for s in np.atleast_1d(e["sigma"]).tolist()]
        ok += np.atleast_1d(e["constrained"]).tolist()
    tru = [truth["time_offset_s"], *truth["mount_rpy_deg"], *truth["mount_xyz_m"]]
    f = np.array([u for _, u in UNITS])
    err = (np.array(est) - np.array(tru)) * f
    return {
        "error": [float(v) if c else None for v, c in zip(err, ok, strict=True)],
        "sigma": [float(s * u) if c else None for s, u, c in zip(sig, f, ok, strict=True)],
        "seconds": r["timings"]["total_s"],
    }


def summarise(runs: list[dict]) -> dict:
    """Median and largest |error| per parameter, unconstrained counts, median |z|."""
    out: dict = {"lanes": len(runs), "median": [], "worst": [], "unconstrained": [], "z": []}
    for j in range(len(UNITS)):
        e = [abs(r["error"][j]) for r in runs if r["error"][j] is not None]
        z = [
            abs(r["error"][j]) / r["sigma"][j]
            for r in runs
            if r["error"][j] is not None and r["sigma"][j]
        ]
        out["median"].append(float(np.median(e)) if e else None)
        out["worst"].append(float(max(e)) if e else None)
        out["unconstrained"].append(len(runs) - len(e))
        out["z"].append(float(np.median(z)) if z else None)
    return out


def table(summary: dict[str, dict]) -> str:
    names = [n for n, _ in UNITS[:6]]  # the height of the lever arm: never constrained
    lines = ["| variant | " + " | ".join(names) + " | median \\|error\\| / σ |"]
    lines.append("|" + "---|" * (len(names) + 2))

    def cell(s, j):
        if s["median"][j] is None:
            return "-"
        un = f" ({s['unconstrained'][j]} -)" if s["unconstrained"][j] else ""
        return f"{s['median'][j]:.3f} / {s['worst'][j]:.3f}{un}"

    for name, s in summary.items():
        z = [v for v in s["z"][:6] if v is not None]
        lines.append(
            f"| {name} | "
            + " | ".join(cell(s, j) for j in range(len(names)))
            + f" | {np.median(z):.2f} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--only", default=None, help="comma-separated variant names")
    ap.add_argument("--doc", action="store_true", help="write the table into the docs")
    a = ap.parse_args()
    names = ["baseline", "radius 0.5 m"] if a.quick else list(VARIANTS)
    if a.only:
        names = [n for n in a.only.split(",") if n in VARIANTS]
    seeds = [1] if a.quick else list(range(1, a.seeds + 1))
    runs: dict[str, list[dict]] = {}
    with work_dir(a.work) as work:
        for name in names:
            rig_c, synth_c, cal_c = VARIANTS[name]
            runs[name] = []
            for seed in seeds:
                ds = lane(work, seed, rig_c, synth_c, a.quick)
                tag = f"{name.replace(' ', '-')}-{seed}"
                try:
                    opts = options(cal_c, a.quick)
                    r = one(ds, work / f"cal-{tag}", opts, cal_c.get("start", "stated"))
                except Exception as err:  # a lane too short to overlap (quick)
                    print(f"{name}, seed {seed}: {err}", flush=True)
                    continue
                runs[name].append(r | {"seed": seed})
                print(f"{name}, seed {seed}: {r['error']}", flush=True)
    summary = {n: summarise(r) for n, r in runs.items() if r}
    if summary:
        print(table(summary))
    if a.doc and not a.quick:
        JSON.write_text(json.dumps({"units": [n for n, _ in UNITS], "runs": runs}, indent=1))
        text = DOC.read_text()
        i, j = text.index(BEGIN) + len(BEGIN), text.index(END)
        DOC.write_text(text[:i] + "\n" + table(summary) + "\n" + text[j:])


if __name__ == "__main__":
    main()
