"""`aamr ingest` of ROS bags: points per second end to end in the stage (read ->
register -> write every output), with the messages read a chunk at a time (the stage's
way: ROS 1 chunks and MCAP message indexes gathered with NumPy) beside the baseline in
the same run, rosbags' own message-by-message reading (AnyReader.messages). Each ingest
runs in its own process, the two alternating, three of each; medians.

The bags: --bag DATASET (repeatable; e.g. 10-minute runs made with `aamr synth
--scenario random --length 600 --format rosbag1` / `rosbag2-mcap`), else a --length
(default 100 m) random run in both formats made under --work.

--quick: 1 m bags (one native lane made once, then written as each format the way `aamr
synth --format` writes it), one run of each.

Usage: python bench/bench_rosbag.py [--bag DATASET ...] [--length M] [--quick] [--work DIR]
"""

from __future__ import annotations

import json
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

from benchkit import fig, parser, record, synth, work_dir

ONE = """
import json, sys
import aamr_pipeline.ingest.readers.rosbag_chunks as rb
if sys.argv[3] == "rosbags":
    def message_by_message(reader, conns):
        return False
        yield
    rb._chunk_raws = message_by_message
from aamr_pipeline.config import load_named
from aamr_pipeline.ingest.run import run_ingest
m = run_ingest(sys.argv[1], sys.argv[2], load_named("aamr"))
print(json.dumps({"points": m.counts["points"], "timings": m.timings,
                  "rate": m.throughput["end_to_end_points_per_s"]}))
"""


def ingest(dataset: Path, run: Path, reading: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", ONE, str(dataset), str(run), reading],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def quick_bag(native: Path, out: Path, fmt: str) -> None:
    """A quick lane (made once at ``native``) copied to ``out`` and converted to ``fmt``
    there, as run_synth converts its native output."""
    from aamr_pipeline.synth.formats.convert import convert_in_place

    synth(native, True, scenario="random", seed=1, length_m=1.0)
    shutil.copytree(native, out)
    convert_in_place(out, fmt)


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--bag", type=Path, action="append", default=[], help="a ROS bag dataset")
    ap.add_argument("--length", type=float, default=100.0, help="synthetic run length, m")
    args = ap.parse_args()
    with work_dir(args.work) as work:
        bags = list(args.bag)
        if not bags:
            length = 1.0 if args.quick else args.length
            for fmt in ("rosbag1", "rosbag2-mcap"):
                d = work / f"random-{length:g}-{fmt}"
                if not (d / "dataset.toml").is_file():
                    if args.quick:
                        quick_bag(work / f"random-{length:g}", d, fmt)
                    else:
                        synth(d, scenario="random", seed=1, length_m=length, format=fmt)
                bags.append(d)
        repeats = 1 if args.quick else 3
        figures = []
        for bag in bags:
            rates: dict[str, list[float]] = {"chunks": [], "rosbags": []}
            points = 0
            for _ in range(repeats):
                for reading in rates:
                    r = ingest(bag, work / f"run-{bag.name}-{reading}", reading)
                    rates[reading].append(r["rate"] / 1e6)
                    points = r["points"]
            med = {k: statistics.median(v) for k, v in rates.items()}
            print(
                f"{bag.name} ({points} points): end to end in the stage, M points/s "
                f"(median of {repeats}; all): chunks {med['chunks']:.2f} "
                f"{[round(v, 2) for v in rates['chunks']]}, rosbags' messages "
                f"{med['rosbags']:.2f} {[round(v, 2) for v in rates['rosbags']]}; "
                f"ratio {med['chunks'] / med['rosbags']:.2f}x"
            )
            what = f"{bag.name} ({points} points): ingest end to end"
            base = f"rosbags' message by message, {med['rosbags']:.2f}"
            ratio = med["chunks"] / med["rosbags"]
            note = f"median of {repeats}"
            figures.append(fig(what[:100], med["chunks"], "M points/s", base, ratio, note))
    if args.bag:  # datasets of one's own: a file of their own
        record("bench_rosbag-bag", figures, args.quick, "bench/bench_rosbag.py --bag DATASET")
    else:
        record(
            "bench_rosbag", figures, args.quick, f"bench/bench_rosbag.py --length {args.length:g}"
        )


if __name__ == "__main__":
    main()
