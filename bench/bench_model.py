"""Benchmark of `aamr model` on a 1 km synthetic run: seconds per metre of trajectory by
step (grid, mesh, simplify, contacts and planes, observed_at), and ingest + model of the
run end to end in one fresh subprocess, with its peak memory.

The 1 km dataset is the one bench/bench_ingest.py makes (runs/bench/random-1000, or
under the same --work DIR). --quick: the bundled sample, the run in a temporary folder.
Budget: ingest + model <= 60 s, peak memory <= 4 GB.
Usage: python bench/bench_model.py [--length 1000] [--quick] [--work DIR]
"""

from __future__ import annotations

import json
import subprocess
import sys

from benchkit import BUNDLED, ROOT, parser, work_dir

CHILD = r"""
import json, resource, sys, time
from aamr_pipeline.config import load_named
from aamr_pipeline.ingest.run import run_ingest
from aamr_pipeline.model.run import run_model
cfg = load_named("aamr")
t0 = time.perf_counter()
run_ingest(sys.argv[1], sys.argv[2], cfg)
t1 = time.perf_counter()
m = run_model(sys.argv[2], cfg)
t2 = time.perf_counter()
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
print(json.dumps({"ingest_s": t1 - t0, "model_s": t2 - t1, "peak_rss_mb": rss,
                  "model": {k: m[k] for k in ("timings", "seconds_per_metre", "mesh", "dem",
                                               "planes")}}))
"""


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--length", type=float, default=1000.0)
    args = ap.parse_args()
    with work_dir(args.work, None if args.quick else ROOT / "runs" / "bench") as work:
        ds = BUNDLED if args.quick else work / f"random-{args.length:g}"
        if not (ds / "dataset.toml").is_file():
            sys.exit(f"{ds}: missing; run bench/bench_ingest.py first (it makes the dataset)")
        run = work / "model-run"
        proc = subprocess.run(
            [sys.executable, "-c", CHILD, str(ds), str(run)],
            capture_output=True,
            text=True,
            check=True,
        )
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    m = r["model"]
    length = m["planes"]["l_range_m"][1] - m["planes"]["l_range_m"][0]
    print(f"model of {ds.name} ({length:.0f} m of trajectory, {m['dem']['tiles']} tiles):")
    for step, per_m in m["seconds_per_metre"].items():
        sec = m["timings"][step]
        print(f"  {step:<20} {sec:7.2f} s  {per_m * 1e3:7.2f} ms/m")
    me = m["mesh"]
    print(
        f"  mesh: {me['triangles_full']} -> {me['triangles_simplified']} triangles "
        f"({me['kept_fraction']:.1%}), vertical RMS {me['vertical_rms_m'] * 100:.2f} cm, "
        f"max {me['vertical_max_m'] * 100:.1f} cm ({me['simplifier']})"
    )
    total = r["ingest_s"] + r["model_s"]
    print(
        f"ingest {r['ingest_s']:.1f} s + model {r['model_s']:.1f} s = {total:.1f} s "
        f"({total / 60:.2f} x the 60 s budget); peak RSS {r['peak_rss_mb']:.0f} MB "
        f"({r['peak_rss_mb'] / 4096:.2f} x the 4 GB budget)"
    )


if __name__ == "__main__":
    main()
