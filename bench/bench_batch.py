"""`aamr batch` on Dask: the same batch of small synthetic datasets with 1 and with 2
worker processes (LocalCluster on 127.0.0.1), every stage redone, each batch an `aamr
batch` command of its own (as a user runs it: its interpreter, its cluster); the
speed-up is the ratio of the two wall times, measured in this one call. Beside each
batch: the CPU the whole machine spent meanwhile (cores busy on average), each
dataset's task and what is left of the wall time (cluster start-up, hand-over).

A worker keeps its share of the machine's cores busy with its own threads (one worker
on two cores: both, for the model's tiles and hashing), so one worker already keeps
more than one core busy. The speed-up is then (CPU of one worker / CPU of two) x (cores
busy with two / cores busy with one), and the most two workers could reach at the CPU
one spends is 2 / (cores busy with one). The bench also runs one worker held to one
core (AAMR_CORES=1): two workers against it are the batch's scaling per core.

Then, for comparison, the same datasets as independent `aamr run --force` commands (no
Dask), one at a time and then in two lanes at once: the ratio of those walls is what two
processes gain over one when they share nothing but the machine (its cores, caches and
memory bandwidth), each command paying its own interpreter and imports.

--quick: one dataset (the bundled sample cut down to the scans of a 2.5 m window,
benchkit.quick_sample), one batch (one worker, held to one core) standing for all three,
and `aamr run` in two lanes (one idle) of the run directory that batch made (every stage
up to date) standing for both: the code paths, not the figures.

Usage: python bench/bench_batch.py [--datasets 4] [--length 3] [--quick] [--work DIR]
"""

from __future__ import annotations

import csv
import subprocess
import sys
import time
from pathlib import Path

from benchkit import fig, parser, quick_sample, record, synth, work_dir


def batch(root: Path, out: Path, workers: int, cores: int | None = None) -> tuple:
    """`aamr batch ROOT --out OUT --workers N --force` (``cores``: AAMR_CORES); prints
    its figures, returns its wall time, the machine's CPU and cores busy."""
    import os

    import psutil

    aamr = Path(sys.executable).with_name("aamr")
    cmd = [str(aamr) if aamr.exists() else "aamr", "batch", str(root), "--out", str(out)]
    c0 = busy_s(psutil.cpu_times())
    t0 = time.perf_counter()
    env = os.environ | ({"AAMR_CORES": str(cores)} if cores else {})
    proc = subprocess.run(
        [*cmd, "--workers", str(workers), "--force"], capture_output=True, text=True, env=env
    )
    wall = time.perf_counter() - t0
    cpu = busy_s(psutil.cpu_times()) - c0
    rows = list(csv.DictReader((out / "batch.csv").open())) if proc.returncode == 0 else []
    if proc.returncode != 0 or any(r["status"] != "ok" for r in rows):
        sys.exit(f"aamr batch ({workers} workers) failed:\n{proc.stderr[-3000:]}")
    tasks = [float(r["seconds"]) for r in rows]
    rest = wall - sum(tasks) / min(workers, len(tasks))  # the tasks spread evenly
    held = f" held to {cores} core(s)" if cores else ""
    print(
        f"{workers} worker(s){held}: {len(rows)} datasets in {wall:.1f} s; machine CPU "
        f"{cpu:.1f} s ({cpu / wall:.2f} cores busy on average); each dataset's task (s): "
        f"{', '.join(f'{t:.1f}' for t in tasks)}; the rest (interpreter, cluster start-up, "
        f"hand-over) {rest:.1f} s"
    )
    return wall, cpu, cpu / wall


def aamr_run_lanes(datasets: list[Path], out: Path, lanes: int, force: bool = True) -> float:
    """Wall time of `aamr run DS --out OUT/<lane>-<k> --force` for every dataset, in
    ``lanes`` concurrent lanes (dataset k in lane k % lanes, each lane one command after
    the other); without ``force``, `aamr run DS --out OUT/<DS's name>` (the run
    directories `aamr batch` made under OUT, their stages up to date)."""
    from concurrent.futures import ThreadPoolExecutor

    aamr = Path(sys.executable).with_name("aamr")
    exe = str(aamr) if aamr.exists() else "aamr"

    def lane(i: int) -> None:
        for k, ds in enumerate(datasets):
            if k % lanes == i:
                run = out / f"{i}-{k}" if force else out / ds.name
                proc = subprocess.run(
                    [exe, "run", str(ds), "--out", str(run), *(["--force"] if force else [])],
                    capture_output=True,
                    text=True,
                )
                if proc.returncode != 0:
                    sys.exit(f"aamr run {ds} failed:\n{proc.stderr[-3000:]}")

    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=lanes) as pool:
        list(pool.map(lane, range(lanes)))
    return time.perf_counter() - t0


def busy_s(t) -> float:
    """The machine's CPU seconds not idle (psutil.cpu_times)."""
    return t.user + t.nice + t.system + getattr(t, "irq", 0.0) + getattr(t, "softirq", 0.0)


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--datasets", type=int, default=4)
    ap.add_argument("--length", type=float, default=3.0, help="each dataset's length (m)")
    args = ap.parse_args()
    with work_dir(args.work) as tmp:
        root = tmp / "datasets"
        if args.quick:
            quick_sample(root / "lane-0")
            one = batch(root, tmp / "runs-1c", 1, cores=1)
            runs = dict.fromkeys((1, 2, "1c"), one)
            datasets = sorted(root.iterdir())  # one, so the second lane is idle
            alone = dict.fromkeys((1, 2), aamr_run_lanes(datasets, tmp / "runs-1c", 2, False))
        else:
            for k in range(args.datasets):
                synth(root / f"lane-{k}", scenario="random", seed=k, length_m=args.length)
            runs = {n: batch(root, tmp / f"runs-{n}", n) for n in (1, 2)}
            runs["1c"] = batch(root, tmp / "runs-1c", 1, cores=1)
            datasets = sorted(root.iterdir())
            alone = {n: aamr_run_lanes(datasets, tmp / f"alone-{n}", n) for n in (1, 2)}
    (w1, c1, u1), (w2, c2, u2), (w1c, _, u1c) = runs[1], runs[2], runs["1c"]
    print(
        f"speed-up with 2 workers: {w1 / w2:.2f}x = (CPU {c1:.1f} / {c2:.1f} s) x (cores busy "
        f"{u2:.2f} / {u1:.2f}) = {c1 / c2:.2f} x {u2 / u1:.2f}; at one worker's CPU two "
        f"could reach at most 2 / {u1:.2f} = {2 / u1:.2f}x"
    )
    print(
        f"against one worker held to one core ({w1c:.1f} s, {u1c:.2f} cores busy): "
        f"{w1c / w2:.2f}x (ideal 2.00x on 2 cores)"
    )
    walls = {1: w1, 2: w2}
    print(
        f"the same {len(datasets)} datasets as independent `aamr run` commands: one at a "
        f"time {alone[1]:.1f} s, two at a time {alone[2]:.1f} s: {alone[1] / alone[2]:.2f}x "
        f"(two processes against one, sharing only the machine); the batch reaches "
        f"{(walls[1] / walls[2]) / (alone[1] / alone[2]):.0%} of that"
    )
    lanes = f"{len(datasets)} x {args.length:g} m"
    figures = [
        fig(
            f"`aamr batch`, {lanes}: 2 workers against 1",
            w1 / w2,
            "x",
            note=f"{w1:.1f} / {w2:.1f} s",
        ),
        fig(
            f"`aamr batch`, {lanes}: cores one worker keeps busy",
            u1,
            "cores",
            note=f"so two reach at most {2 / u1:.2f}x at its CPU",
        ),
        fig(f"`aamr batch`, {lanes}: 2 workers against 1 held to one core", w1c / w2, "x"),
        fig(
            f"`aamr batch`, {lanes}: the batch's gain against independent `aamr run`s'",
            100 * (w1 / w2) / (alone[1] / alone[2]),
            "%",
            note=f"independent commands {alone[1] / alone[2]:.2f}x",
        ),
    ]
    record(
        "bench_batch",
        figures,
        quick=args.quick,
        command=f"bench/bench_batch.py --length {args.length:g}",
    )


if __name__ == "__main__":
    main()
