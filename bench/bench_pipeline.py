"""The whole pipeline per kilometre: `aamr ingest`, `model`, `simulate` and `report` of
the 1 km synthetic run (`aamr synth --scenario random --seed 1 --length 1000`, the
dataset bench/bench_ingest.py makes under runs/bench/), each command a fresh process as
a user runs them one after the other: wall time, CPU time (user + system), peak memory
(the command's resident set) and each stage's share of the four commands' wall time,
scaled to a kilometre of trajectory (the range of theta(l) in the model's manifest).
Then `aamr run` of the same dataset into a new run directory (the four stages in one
process).

Beside them, in this one run and on the same dataset, a baseline revision's code
(default BASELINE: the revision the throughput work started from), taken from this
checkout's git history with its own configs/; --baseline none runs the new code alone.

--quick: the bundled sample cut down to the scans of a 2.5 m window (benchkit.quick_sample),
the new code only, `aamr run` of the four commands' run directory (every stage up to
date: the command's checks, not its stages).

Usage: python bench/bench_pipeline.py [--length 1000] [--baseline REV|none] [--quick]
       [--work DIR]
"""

from __future__ import annotations

import json
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from bench_model import Stage, baseline_tree, run_stage
from benchkit import ROOT, fig, parser, quick_sample, record, work_dir

from aamr_pipeline.rundir import RunDir

BASELINE = "1cd64bf"
STAGES = ("ingest", "model", "simulate", "report")


@dataclass
class Pipeline:
    name: str
    stages: dict[str, Stage]
    whole: Stage  # `aamr run`
    length_m: float

    def per_km(self, seconds: float) -> float:
        return seconds * 1000.0 / self.length_m


def measure(name: str, code: Path, dataset: Path, runs: Path, quick: bool = False) -> Pipeline:
    """The four commands one after the other, then `aamr run`, with the code at ``code``
    and its own configs (``quick``: `aamr run` of the four commands' run directory, every
    stage up to date)."""
    robot = ["--robot-config", str(code / "configs" / "aamr.toml")]
    controllers = ["--controllers-config", str(code / "configs" / "controllers.toml")]
    run = runs / f"{name}-stages"
    args = {
        "ingest": ["ingest", str(dataset), "--out", str(run), *robot],
        "model": ["model", str(run), *robot],
        "simulate": ["simulate", str(run), *robot, *controllers],
        "report": ["report", str(run)],
    }
    stages = {s: run_stage(code, args[s]) for s in STAGES}
    whole_run = run if quick else runs / f"{name}-run"
    whole = run_stage(code, ["run", str(dataset), "--out", str(whole_run), *robot, *controllers])
    return Pipeline(name, stages, whole, trajectory_m(run))


def trajectory_m(run: Path) -> float:
    """The range of theta(l) the model stage wrote (its manifest, read as JSON: an older
    revision's manifest has fewer keys than this checkout's RunDir asks of one)."""
    m = json.loads((RunDir(run).folder("model") / "manifest.json").read_text())
    l0, l1 = m["planes"]["l_range_m"]
    return l1 - l0


def report(results: list[Pipeline]) -> None:
    for p in results:
        total = sum(s.wall_s for s in p.stages.values())
        cpu = sum(s.cpu_s for s in p.stages.values())
        peak = max(p.stages.values(), key=lambda s: s.peak_mb)
        peak_stage = next(k for k, s in p.stages.items() if s is peak)
        print(f"{p.name}: {p.length_m:.0f} m of trajectory (the range of theta(l)); per km:")
        for k, s in p.stages.items():
            print(
                f"  {k:<9} {p.per_km(s.wall_s):7.1f} s wall ({s.wall_s / total:4.0%}), "
                f"CPU {p.per_km(s.cpu_s):7.1f} s, peak {s.peak_mb / 1024:5.2f} GB"
            )
        print(
            f"  four commands {p.per_km(total):.1f} s wall, CPU {p.per_km(cpu):.1f} s, peak "
            f"{peak.peak_mb / 1024:.2f} GB ({peak_stage}); `aamr run` "
            f"{p.per_km(p.whole.wall_s):.1f} s wall, CPU {p.per_km(p.whole.cpu_s):.1f} s, "
            f"peak {p.whole.peak_mb / 1024:.2f} GB"
        )
    if len(results) == 2:
        old, new = results
        four = [sum(s.wall_s for s in p.stages.values()) for p in results]
        print(
            f"new against old: the four commands {four[0] / four[1]:.2f}x faster, `aamr run` "
            f"{old.whole.wall_s / new.whole.wall_s:.2f}x; per stage: "
            + ", ".join(f"{k} {old.stages[k].wall_s / new.stages[k].wall_s:.2f}x" for k in STAGES)
        )


def figures(results: list[Pipeline], dataset: str, rev: str) -> list[dict]:
    """The figures record() keeps, per km: each command's wall (beside the baseline
    revision's), CPU and peak memory, the four commands' and `aamr run`'s."""
    new, old = results[-1], (results[0] if len(results) > 1 else None)
    total = sum(s.wall_s for s in new.stages.values())

    def against(seconds_new: float, seconds_old: float | None) -> tuple:
        if old is None or seconds_old is None:
            return None, None
        return f"revision {rev}, {old.per_km(seconds_old):.1f} s", seconds_old / seconds_new

    out = []
    for k, s in new.stages.items():
        base = against(s.wall_s, old.stages[k].wall_s if old else None)
        what = f"{dataset}, per km: `aamr {k}`, wall"
        out.append(fig(what, new.per_km(s.wall_s), "s", *base, f"{s.wall_s / total:.0%} of four"))
        out.append(fig(f"{dataset}, per km: `aamr {k}`, CPU", new.per_km(s.cpu_s), "s"))
        out.append(fig(f"{dataset}: `aamr {k}`, peak memory", s.peak_mb / 1024, "GB"))
    old_total = sum(s.wall_s for s in old.stages.values()) if old else None
    base = against(total, old_total)
    out.append(fig(f"{dataset}, per km: the four commands, wall", new.per_km(total), "s", *base))
    base = against(new.whole.wall_s, old.whole.wall_s if old else None)
    out.append(
        fig(f"{dataset}, per km: `aamr run`, wall", new.per_km(new.whole.wall_s), "s", *base)
    )
    out.append(fig(f"{dataset}: `aamr run`, peak memory", new.whole.peak_mb / 1024, "GB"))
    return out


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--length", type=float, default=1000.0)
    ap.add_argument(
        "--baseline",
        default=None,
        help=f"git revision to compare with (default {BASELINE}; --quick: none), or 'none'",
    )
    args = ap.parse_args()
    rev = args.baseline or ("none" if args.quick else BASELINE)
    with work_dir(args.work, None if args.quick else ROOT / "runs" / "bench") as work:
        ds = quick_sample(work / "quick-sample") if args.quick else work / f"random-{args.length:g}"
        if not (ds / "dataset.toml").is_file():
            sys.exit(f"{ds}: missing; run bench/bench_ingest.py first (it makes the dataset)")
        with tempfile.TemporaryDirectory(dir=work) as tmp:
            tmp = Path(tmp)
            results = []
            old = baseline_tree(rev, tmp) if rev != "none" else None
            if old is not None:
                results.append(measure("old", old, ds, tmp))
            results.append(measure("new", ROOT, ds, tmp, args.quick))
    print(f"dataset {ds.name}; baseline {rev}")
    report(results)
    record("bench_pipeline", figures(results, ds.name, rev), quick=args.quick)


if __name__ == "__main__":
    main()
