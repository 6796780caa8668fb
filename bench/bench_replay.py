"""`aamr replay`: the loop's latencies, its real-time factor and its memory.

On the bundled sample: one replay as fast as it goes (--rate max), one in real time
(--rate 1.0) and one in real time with the loop and the ground model's process on one
core, each step's median / p99 / max, the controller cycle (theta update +
controller step) and the cycles past the 20 ms deadline; beside them, the offline
pipeline on the same dataset in the same process (ingest + model + simulate of the one
controller: what the replay does online). With --long DATASET (e.g. a 1 km
`aamr synth --scenario random --length 1000`) also a replay of that one at --rate max,
its real-time factor and peak memory beside the sample's: memory must not grow with
the run. Each replay runs in its own process (peak memory is per process).

--quick: the sample at --rate max only.

Usage: python bench/bench_replay.py [--controller NAME] [--long DATASET] [--quick] [--work DIR]
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

from benchkit import BUNDLED, parser, work_dir

ONE = """
import json, os, sys
if sys.argv[5] == "one":  # the loop and the ground model's process on one core
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
from aamr_pipeline.config import load_named
from aamr_pipeline.replay.run import run_replay
rate = None if sys.argv[3] == "max" else float(sys.argv[3])
s = run_replay(sys.argv[1], sys.argv[2], load_named("aamr"), load_named("controllers"),
               sys.argv[4], rate=rate, record=False)
print(json.dumps(s))
"""


def replay(dataset, run, rate: str, controller: str, cores: str = "all") -> dict:
    out = subprocess.run(
        [sys.executable, "-c", ONE, str(dataset), str(run), rate, controller, cores],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def show(title: str, s: dict) -> None:
    from aamr_pipeline.replay.run import REPORTED

    lat = s["latency"]
    print(
        f"\n{title}: {s['log_s']:.1f} s of log in {s['wall_s']:.1f} s, "
        f"real-time factor {s['real_time_factor']:.2f}, peak {s['peak_rss_mb']:.0f} MB "
        f"(loop {s['peak_rss_mb_loop']:.0f}, ground model {s['peak_rss_mb_ground']:.0f}), "
        f"cycles past {lat['deadline_ms']:.0f} ms: {lat['cycles_past_deadline']} of "
        f"{lat['cycles']}, ground updates waited for: {s['counts']['updates_waited_for']} of "
        f"{s['counts']['ground_updates']}"
    )
    print(f"  {'step':<17} {'n':>6} {'median':>8} {'p99':>8} {'max':>8}  (ms)")
    for step in REPORTED:
        v = lat[step]
        if v["n"]:
            ms = f"{v['median_ms']:>8.2f} {v['p99_ms']:>8.2f} {v['max_ms']:>8.2f}"
            print(f"  {step:<17} {v['n']:>6} {ms}")
    c = s["controllers"][s["controller"]]
    print(
        f"  Table 1 ({s['controller']}): roll max {c['roll_max_deg']:.2f} deg, dgamma max "
        f"{c['dgamma_max_deg']:.2f} deg, beta min {c['beta_min_deg']:.2f} deg"
    )


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--controller", default="pfc-stability")
    ap.add_argument("--long", default=None, help="a long dataset to replay at --rate max")
    args = ap.parse_args()
    from aamr_pipeline.config import load_named
    from aamr_pipeline.pipeline import run_pipeline

    with work_dir(args.work) as tmp:
        if args.quick:
            show("bundled sample, --rate max", replay(BUNDLED, tmp / "max", "max", args.controller))
            return
        t0 = time.perf_counter()
        run_pipeline(BUNDLED, tmp / "offline", load_named("aamr"), load_named("controllers"), True)
        offline = time.perf_counter() - t0
        fast = replay(BUNDLED, tmp / "max", "max", args.controller)
        show("bundled sample, --rate max", fast)
        print(
            f"  offline baseline (aamr run, all five controllers and the report): {offline:.1f} s"
        )
        real = replay(BUNDLED, tmp / "real", "1.0", args.controller)
        show("bundled sample, --rate 1.0", real)
        one = replay(BUNDLED, tmp / "one", "1.0", args.controller, "one")
        show("bundled sample, --rate 1.0, the loop and the ground model on one core", one)
        same = all(
            {k: v for k, v in r["controllers"][args.controller].items() if "solve" not in k}
            == {k: v for k, v in fast["controllers"][args.controller].items() if "solve" not in k}
            for r in (real, one)
        )
        print(f"\nTable 1 the same at --rate max, 1.0 and 1.0 on one core: {same}")
        if args.long:
            long = replay(args.long, tmp / "long", "max", args.controller)
            show(f"{args.long}, --rate max", long)
            print(
                f"\npeak memory, long / sample: {long['peak_rss_mb'] / fast['peak_rss_mb']:.2f} "
                f"for {long['log_s'] / fast['log_s']:.0f} times the log"
            )


if __name__ == "__main__":
    main()
