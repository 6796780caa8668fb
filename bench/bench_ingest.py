"""Benchmark of `aamr ingest`, with ratios measured in this one run.

1. Core: the stage's registration of a block of scans (ingest.register.register_block:
   beam times, range checks, locate + interpolate + transform, per beam) over blocks
   read beforehand, on a 1 km synthetic run, one core: points per second, the NumPy
   core (the stage's default) beside the compiled one (`[ingest] compiled_core`).
2. End to end (read -> register -> write points.parquet, cloud.ply, trajectory) on the
   same run, in a fresh subprocess: points per second and peak memory (RSS).
3. A per-scan Python loop written the way the Oxford RobotCar SDK builds its clouds
   (one interpolated pose per scan at its stamp, a 4x4 transform per scan, the cloud
   grown with np.hstack), against the core on the same scans of the same data: speed
   ratio; and the accuracy of both against the truth on an exact (--noise 0) soergel
   run, where the baseline's error is the vehicle's motion during each 6.7 ms sweep.

The 1 km dataset is made once under runs/bench/ (about 6 minutes; --work DIR to put it
elsewhere) and reused. --quick: every figure on one exact 1 m lane, one run of each core,
in a temporary folder.
Usage: python bench/bench_ingest.py [--length 1000] [--baseline-scans 3000] [--quick]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import fields, replace
from pathlib import Path

# One core: keep any threaded library to a single thread.
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from benchkit import ROOT, fig, parser, record, synth, work_dir  # noqa: E402

from aamr_pipeline.config import load_named  # noqa: E402
from aamr_pipeline.frames import euler_to_matrix  # noqa: E402
from aamr_pipeline.ingest.register import register_block  # noqa: E402
from aamr_pipeline.ingest.run import (  # noqa: E402
    IngestOptions,
    open_sources,
    read_navigation,
    registration,
)
from aamr_pipeline.ingest.sources import iter_scans  # noqa: E402
from aamr_pipeline.ingest.types import ScanBlock  # noqa: E402

END_TO_END = r"""
import json, sys
import time
from aamr_pipeline.memory import peak_rss_mb
from aamr_pipeline.config import load_named
from aamr_pipeline.ingest.run import run_ingest
t0 = time.perf_counter()
m = run_ingest(sys.argv[1], sys.argv[2], load_named("aamr"))
wall = time.perf_counter() - t0
rss = peak_rss_mb()
print(json.dumps({"wall_s": wall, "peak_rss_mb": rss, "points": m.counts["points"],
                  "core_s": m.timings["core_s"]}))
"""


class Prepared:
    """A dataset read into memory as the ingest stage reads it (ingest.run: its sources,
    navigation and registration) and every scan block (the I/O is not timed)."""

    def __init__(self, root: Path, cfg, max_scans: int | None = None):
        opts = IngestOptions()
        src = open_sources(root, opts)
        nav = read_navigation(src)
        self.poses = nav.poses
        self.reg = registration(src, nav, cfg.ingest, opts)
        self.lc = src.spec.sensors.laser
        self.blocks = []
        n = 0
        for block in iter_scans(src.laser_path, src.spec.laser, src.laser_format, 2000):
            self.blocks.append((block, self.reg.clock.to_ins(block.stamps)))
            n += len(block)
            if max_scans is not None and n >= max_scans:
                break
        self.root = root


def head(block: ScanBlock, s: int) -> ScanBlock:
    """The first ``s`` scans of a block."""
    return replace(
        block,
        **{f.name: getattr(block, f.name)[:s] for f in fields(block) if f.name != "first_scan"},
    )


def core(prep: Prepared, max_scans: int | None = None, compiled: bool = False):
    """Registration of every beam by the stage's own function (ingest.register.
    register_block, the NumPy core or the compiled one); returns (points, seconds,
    table)."""
    total = 0
    spent = 0.0
    out = []
    done = 0
    for block, _ in prep.blocks:
        if max_scans is not None:
            s = min(len(block), max_scans - done)
            if s <= 0:
                break
            if s < len(block):
                block = head(block, s)
        t0 = time.perf_counter()
        r = register_block(block, prep.reg, compiled=compiled)
        spent += time.perf_counter() - t0
        total += r.n_points
        p = r.points
        out.append(pd.DataFrame({k: p[k] for k in ("scan", "beam", "x", "y", "z")}))
        done += len(block)
    return total, spent, pd.concat(out, ignore_index=True)


def robotcar_baseline(prep: Prepared, max_scans: int):
    """One pose per scan (at its stamp), a 4x4 matrix per scan, a growing hstack."""
    from scipy.spatial.transform import Rotation, Slerp

    lc = prep.lc
    T_vl = np.eye(4)
    T_vl[:3, :3] = euler_to_matrix(*np.radians(lc.mount_rpy_deg))
    T_vl[:3, 3] = lc.mount_xyz_m
    p = prep.poses
    slerp = Slerp(p.t, Rotation.from_quat(p.quat))
    t0 = time.perf_counter()
    pointcloud = np.empty((4, 0))
    scans, beams = [], []
    done = 0
    for block, stamps in prep.blocks:
        for k in range(len(block)):
            if done >= max_scans:
                break
            ts = stamps[k]
            if not p.t[0] <= ts <= p.t[-1]:
                done += 1
                continue
            pos = np.array([np.interp(ts, p.t, p.position[:, i]) for i in range(3)])
            T = np.eye(4)
            T[:3, :3] = slerp([ts]).as_matrix()[0]
            T[:3, 3] = pos
            r = block.ranges[k]
            n = r.size
            bearing = block.angle_min[k] + block.angle_increment[k] * np.arange(n)
            valid = (
                np.isfinite(r)
                & (r > block.range_min[k])
                & (r < block.range_max[k])
                & ~np.isclose(r, lc.no_return_value_m, rtol=0, atol=1e-4)
            )
            xy = np.vstack([r * np.cos(bearing), r * np.sin(bearing), np.zeros(n), np.ones(n)])
            scan_pts = (T @ T_vl @ xy)[:, valid]
            pointcloud = np.hstack([pointcloud, scan_pts])
            scans.append(np.full(valid.sum(), block.first_scan + k))
            beams.append(np.flatnonzero(valid))
            done += 1
    spent = time.perf_counter() - t0
    table = pd.DataFrame(
        {
            "scan": np.concatenate(scans),
            "beam": np.concatenate(beams),
            "x": pointcloud[0],
            "y": pointcloud[1],
            "z": pointcloud[2],
        }
    )
    return pointcloud.shape[1], spent, table


def error_vs_truth(root: Path, table: pd.DataFrame) -> np.ndarray:
    ret = pd.read_parquet(root / "truth" / "returns.parquet")
    m = table.merge(ret, on=["scan", "beam"], suffixes=("", "_true"))
    return np.linalg.norm(
        m[["x", "y", "z"]].to_numpy() - m[["x_true", "y_true", "z_true"]].to_numpy(), axis=1
    )


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--length", type=float, default=1000.0, help="synthetic run length, m")
    ap.add_argument(
        "--baseline-scans",
        type=int,
        default=3000,
        help="scans on which the per-scan loop is timed against the core",
    )
    args = ap.parse_args()
    with work_dir(args.work, None if args.quick else ROOT / "runs" / "bench") as work:
        bench(args, work)


def bench(args, work: Path) -> None:
    cfg = load_named("aamr")
    if args.quick:  # one short exact lane for every figure
        big = exact = synth(
            work / "random-1-exact", True, scenario="random", seed=1, length_m=1.0, noise=False
        )
        scans = 200
    else:
        scans = args.baseline_scans
        big = work / f"random-{args.length:g}"
        if not (big / "dataset.toml").is_file():
            t0 = time.perf_counter()
            synth(big, scenario="random", seed=1, length_m=args.length)
            print(f"made {big} in {time.perf_counter() - t0:.0f} s")
        exact = synth(work / "soergel-exact", scenario="soergel", seed=7, noise=False)

    prep = Prepared(big, cfg)
    core(prep, 1, compiled=True)  # the compiled core loaded (or compiled) first
    n_beams = sum(b.ranges.size for b, _ in prep.blocks)
    median = {}
    repeats = 1 if args.quick else 3
    for compiled, name in ((False, "NumPy core"), (True, "compiled core")):
        runs = [core(prep, compiled=compiled)[:2] for _ in range(repeats)]
        n = runs[0][0]
        rates = sorted(k / s / 1e6 for k, s in runs)
        median[compiled] = rates[len(rates) // 2]
        print(
            f"{name} on {big.name}: {n} points of {n_beams} beams; {repeats} run(s): median "
            f"{median[compiled]:.2f}, slowest {rates[0]:.2f}, fastest {rates[-1]:.2f} M "
            "points/s (one core)"
        )
    print(f"compiled / NumPy core: {median[True] / median[False]:.2f}x")

    nb, sb, _ = robotcar_baseline(prep, scans)
    nc, sc, _ = core(prep, scans)
    print(
        f"per-scan loop (RobotCar SDK style) on the first {scans} scans: "
        f"{nb / sb / 1e6:.3f} M points/s; core {nc / sc / 1e6:.2f} M points/s; "
        f"core / loop speed ratio {(nc / sc) / (nb / sb):.0f}x"
    )
    del prep

    pe = Prepared(exact, cfg)
    _, _, t_core = core(pe)
    _, _, t_loop = robotcar_baseline(pe, 10**9)
    e_core, e_loop = error_vs_truth(exact, t_core), error_vs_truth(exact, t_loop)
    print(
        f"accuracy on {exact.name} (exact data, {len(e_core)} points): per-beam core median "
        f"{np.median(e_core) * 1e3:.3f} mm, p99.9 {np.quantile(e_core, 0.999) * 1e3:.3f} mm; "
        f"per-scan loop median {np.median(e_loop) * 1e3:.2f} mm, p99.9 "
        f"{np.quantile(e_loop, 0.999) * 1e3:.2f} mm"
    )

    out = work / "ingest-run"
    proc = subprocess.run(
        [sys.executable, "-c", END_TO_END, str(big), str(out)],
        capture_output=True,
        text=True,
        check=True,
    )
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    print(
        f"end to end on {big.name}: {r['points']} points in {r['wall_s']:.1f} s = "
        f"{r['points'] / r['wall_s'] / 1e6:.2f} M points/s; peak RSS {r['peak_rss_mb']:.0f} MB "
        f"({r['peak_rss_mb'] / 2048:.2f} x the 2 GB budget)"
    )
    rate = r["points"] / r["wall_s"] / 1e6
    core_s, loop_s = nc / sc / 1e6, nb / sb / 1e6
    figures = [
        fig(f"{big.name}: ingest end to end, in the stage", rate, "M points/s"),
        fig(
            f"{big.name}: ingest's peak memory",
            r["peak_rss_mb"],
            "MB",
            "the 2 GB budget",
            r["peak_rss_mb"] / 2048,
        ),
        fig(
            "registration core, NumPy (the default), one core",
            median[False],
            "M points/s",
            note=f"median of {repeats}",
        ),
        fig(
            "registration core, compiled (`compiled_core = true`), one core",
            median[True],
            "M points/s",
            "the NumPy core",
            median[True] / median[False],
        ),
        fig(
            f"registration core, first {scans} scans",
            core_s,
            "M points/s",
            f"a per-scan loop (RobotCar SDK), {loop_s:.3f}",
            core_s / loop_s,
        ),
        fig(
            f"registration error on {exact.name}, median",
            np.median(e_core) * 1e3,
            "mm",
            f"the per-scan loop, {np.median(e_loop) * 1e3:.2f} mm",
        ),
    ]
    record("bench_ingest", figures, quick=args.quick)


if __name__ == "__main__":
    main()
