"""`aamr export`: its time per file, the files' sizes and the peak memory.

On the bundled sample (its run made here), or with --run RUN on a finished run
directory (e.g. the 1 km `aamr synth --scenario random --length 1000` run through
`aamr run`): the export in its own process (peak memory is per process), its steps'
times from its manifest, each file's size; beside it, in the same process, a baseline:
the same returns written as an uncompressed LAS in the ENU frame (no classes, no
projection), which shows what the classes, the exact projection and the compression
cost. The export goes to a folder of the bench (--to), never into RUN/export.

--quick: the bundled sample cut down to the scans of a 2.5 m window (benchkit.quick_sample),
its ingest, model and simulate only (what the export reads).

Usage: python bench/bench_export.py [--run RUN] [--quick] [--work DIR]
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from benchkit import BUNDLED, fig, parser, prepared, record, work_dir

ONE = """
import json, sys
from aamr_pipeline.memory import peak_rss_mb
from aamr_pipeline.config import load_named
from aamr_pipeline.export.run import run_export
m = run_export(sys.argv[1], load_named("aamr"), to=sys.argv[2]).to_dict()
m["peak_rss_mb"] = peak_rss_mb()
print(json.dumps({k: m[k] for k in ("timings", "bytes", "counts", "peak_rss_mb")}))
"""


def export(run: Path, to: Path) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", ONE, str(run), str(to)], capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def plain_las(run: Path, path: Path) -> float:
    """Seconds to write the returns as an uncompressed LAS in ENU (the baseline)."""
    import laspy
    import numpy as np
    import pyarrow.parquet as pq

    t0 = time.perf_counter()
    from aamr_pipeline.rundir import RunDir

    points = RunDir(run).file("ingest/points.parquet")
    pts = pq.read_table(points, columns=["t", "x", "y", "z"])
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.full(3, 1e-4)
    header.offsets = np.zeros(3)
    with laspy.open(path, mode="w", header=header) as out:
        for batch in pts.to_batches(max_chunksize=1 << 20):
            rec = laspy.ScaleAwarePointRecord.zeros(batch.num_rows, header=header)
            rec.x, rec.y, rec.z = (batch.column(c).to_numpy() for c in ("x", "y", "z"))
            rec.gps_time = batch.column("t").to_numpy()
            out.write_points(rec)
    return time.perf_counter() - t0


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--run", type=Path, default=None, help="a finished run directory")
    args = ap.parse_args()
    from aamr_pipeline.config import load_named
    from aamr_pipeline.pipeline import run_pipeline

    with work_dir(args.work) as tmp:
        run = args.run
        if run is None:
            run = tmp / "sample"
            if args.quick:  # the stages the export reads (no report)
                from aamr_pipeline.simulate.run import run_simulate

                prepared(run, load_named("aamr"), quick=True)
                run_simulate(run, load_named("aamr"), load_named("controllers"))
            else:
                run_pipeline(BUNDLED, run, load_named("aamr"), load_named("controllers"))
        m = export(run, tmp / "export")
        base = plain_las(run, tmp / "plain.las")
        t = m["timings"]
        n = m["counts"]["points"]
        peak = m["peak_rss_mb"]
        print(f"export of {run} ({n} returns): {t['export_s']:.1f} s, peak {peak:.0f} MB")
        for step in ("read_s", "classify_s", "laz_s", "dem_s", "mesh_s", "gpkg_s"):
            print(f"  {step[:-2]:<9} {t[step]:7.2f} s")
        for name, size in m["bytes"].items():
            print(f"  {name:<24} {size / 1e6:8.1f} MB")
        print(
            f"baseline (the returns as plain LAS in ENU, same process): {base:.2f} s; "
            f"export / baseline {t['export_s'] / base:.1f}; LAZ alone / baseline "
            f"{t['laz_s'] / base:.1f}"
        )
    what = "1 km run" if args.run is not None else "bundled sample"
    figures = [
        fig(
            f"{what}: `aamr export`, wall",
            t["export_s"],
            "s",
            "the returns as plain LAS in ENU",
            t["export_s"] / base,
            f"{n} returns",
        ),
        fig(f"{what}: `aamr export`, peak memory", peak / 1024, "GB"),
    ]
    steps = (
        ("classify_s", "classes"),
        ("laz_s", "LAZ"),
        ("dem_s", "GeoTIFF"),
        ("gpkg_s", "GeoPackage"),
    )
    figures += [fig(f"{what}: export, {name}", t[step], "s") for step, name in steps]
    figures += [fig(f"{what}: {name}", size / 1e6, "MB") for name, size in m["bytes"].items()]
    if args.run is None:
        record("bench_export", figures, quick=args.quick)
    else:  # another dataset's figures: a file of their own
        record("bench_export-run", figures, args.quick, "bench/bench_export.py --run RUN")


if __name__ == "__main__":
    main()
