"""Benchmark of `aamr synth`: time of the bundled sample, memory against run length.

Each run is a fresh subprocess so its peak RSS is its own. Figures are printed as
ratios against the baseline run of this same call (the bundled sample's length), so
they compare across machines:
- time of the bundled sample (soergel, seed 7) against its 30 s budget;
- peak memory of `random` lanes of growing length against the shortest one: a ratio
  near 1 means memory does not grow with length (the generator works in chunks).

--quick: one lane of 0.5 m (seed 7), with short run-in and run-out, in place of the
bundled sample and standing for the growing lanes too.

Usage: python bench/bench_synth.py [--lengths 100,300,1000] [--quick] [--work DIR]
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from benchkit import QUICK_SYNTH, fig, parser, record, work_dir

CHILD = r"""
import json, sys
import time
from aamr_pipeline.memory import peak_rss_mb
from pathlib import Path
from aamr_pipeline.config import load_named
from aamr_pipeline.synth.generate import run_synth
from aamr_pipeline.synth.scenarios import SynthOptions
t0 = time.perf_counter()
s = run_synth(Path(sys.argv[1]), SynthOptions(**json.loads(sys.argv[2])),
              load_named("laurel"), load_named("aamr"))
wall = time.perf_counter() - t0
rss = peak_rss_mb()
print(json.dumps({"wall_s": wall, "peak_rss_mb": rss, "returns": s.returns,
                  "timings": s.timings}))
"""


def run(out: Path, **opts) -> dict:
    """run_synth with SynthOptions ``opts`` in a fresh subprocess."""
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(out), json.dumps(opts)],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--lengths", default="100,300,1000", help="random-lane window lengths, m")
    args = ap.parse_args()
    lengths = [] if args.quick else [float(v) for v in args.lengths.split(",")]
    short = QUICK_SYNTH if args.quick else {}
    with work_dir(args.work) as tmp:
        if args.quick:
            name, base = (
                "random 0.5 m, seed 7",
                run(tmp / "base", scenario="random", seed=7, length_m=0.5, **short),
            )
        else:
            name, base = (
                "bundled sample (soergel, seed 7)",
                run(tmp / "base", scenario="soergel", seed=7, length_m=13.4),
            )
        du = sum(p.stat().st_size for p in (tmp / "base").rglob("*") if p.is_file()) / 1e6
        print(
            f"{name}: {base['wall_s']:.1f} s "
            f"({base['wall_s'] / 30.0:.2f} x the 30 s budget), {base['returns']} returns, "
            f"{du:.1f} MB on disk, peak RSS {base['peak_rss_mb']:.0f} MB"
        )
        rows = []
        for length in lengths:
            r = run(tmp / f"random-{length:g}", scenario="random", seed=1, length_m=length, **short)
            rows.append((length, r))
            for p in (tmp / f"random-{length:g}").rglob("*"):
                if p.is_file():
                    p.unlink()
        rows = rows or [(0.5, base)]  # --quick: the one lane
        ref = rows[0][1]
        print(
            f"{'length m':>9} {'returns':>10} {'wall s':>8} {'peak RSS MB':>12} "
            f"{'RSS ratio':>10} {'s per 1e6 returns':>18}"
        )
        for length, r in rows:
            print(
                f"{length:9.1f} {r['returns']:10d} {r['wall_s']:8.1f} {r['peak_rss_mb']:12.0f} "
                f"{r['peak_rss_mb'] / ref['peak_rss_mb']:10.2f} "
                f"{r['wall_s'] / r['returns'] * 1e6:18.2f}"
            )
    figures = [
        fig(f"`aamr synth`, {name}", base["wall_s"], "s", "the 30 s budget", base["wall_s"] / 30),
        fig(f"`aamr synth`, {name}: peak memory", base["peak_rss_mb"], "MB"),
        fig(f"`aamr synth`, {name}: on disk", du, "MB"),
    ]
    for length, r in rows:
        ratio = r["peak_rss_mb"] / ref["peak_rss_mb"]
        what = f"`aamr synth`, random {length:g} m: peak memory"
        figures.append(fig(what, r["peak_rss_mb"], "MB", f"the {rows[0][0]:g} m lane's", ratio))
    record("bench_synth", figures, quick=args.quick)


if __name__ == "__main__":
    main()
