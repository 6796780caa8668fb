"""`aamr replay`: the loop's latencies, its real-time factor and its memory.

On the bundled sample: one replay as fast as it goes (--rate max), then --repeat runs
(3) in real time (--rate 1.0), as many in real time with the loop and the ground model's
process on one core, as many on one core with the loop at normal priority (--no-
realtime: the baseline of the real-time priority) and as many on one core with the
recording written as it plays (the command's default; the others write none): each
step's median / p99 / max, the controller cycle (theta update + controller step) and the
cycles past the 20 ms deadline, per run (a host's noise moves the p99 from run to run);
beside them, the offline pipeline on the same dataset in the same process. With --long
DATASET (e.g. a 1 km `aamr synth --scenario random --length 1000`) also a replay of that
one at --rate max, its real-time factor, peak memory and each process's resident set as
the run goes on (it must not grow with the run). Each replay runs in its own process
(peak memory is per process).

The sample at --rate max also runs with the ground model in one process, the baseline of
the two processes a replay runs on two processors (their real-time factors' ratio).
--quick: the sample cut down to the scans of a 2.5 m window (benchkit.quick_sample) at
--rate max only.

Usage: python bench/bench_replay.py [--controller NAME] [--long DATASET] [--repeat N]
       [--quick] [--work DIR]
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

from benchkit import BUNDLED, fig, parser, quick_sample, work_dir
from benchkit import record as record_figures

ONE = """
import json, os, sys
if sys.argv[5] == "one":  # the loop and the ground model's process on one core
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
from aamr_pipeline.config import load_named
from aamr_pipeline.replay.run import run_replay
rate = None if sys.argv[3] == "max" else float(sys.argv[3])
n = None if sys.argv[8] == "auto" else int(sys.argv[8])
s = run_replay(sys.argv[1], sys.argv[2], load_named("aamr"), load_named("controllers"),
               sys.argv[4], rate=rate, record=sys.argv[7] == "record",
               realtime=sys.argv[6] == "fifo", ground_processes=n)
print(json.dumps(s.to_dict()))
"""


def replay(
    dataset,
    run,
    rate: str,
    controller: str,
    cores: str = "all",
    policy: str = "fifo",
    record: str = "no",
    processes: str = "auto",
) -> dict:
    args = [str(dataset), str(run), rate, controller, cores, policy, record, processes]
    out = subprocess.run(
        [sys.executable, "-c", ONE, *args],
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
        f"real-time factor {s['real_time_factor']:.2f}"
        + (
            f" (the loop alone {s['loop_real_time_factor']:.1f})"
            if s.get("loop_real_time_factor")
            else ""
        )
        + f", peak {s['peak_rss_mb']:.0f} MB "
        f"(loop {s['peak_rss_mb_loop']:.0f}, ground model {s['peak_rss_mb_ground']:.0f} in "
        f"{s['ground_processes']} process{'es' if s['ground_processes'] > 1 else ''}), "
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
    ap.add_argument("--repeat", type=int, default=3, help="runs at --rate 1.0 on each setting")
    args = ap.parse_args()
    from aamr_pipeline.config import load_named
    from aamr_pipeline.pipeline import run_pipeline

    with work_dir(args.work) as tmp:
        if args.quick:
            sample = quick_sample(tmp / "quick-sample")
            fast = replay(sample, tmp / "max", "max", args.controller)
            show("quick sample, --rate max", fast)
            record_figures("bench_replay", fast_figures("quick sample", fast), quick=True)
            return
        t0 = time.perf_counter()
        run_pipeline(BUNDLED, tmp / "offline", load_named("aamr"), load_named("controllers"), True)
        offline = time.perf_counter() - t0
        fast = replay(BUNDLED, tmp / "max", "max", args.controller)
        show("bundled sample, --rate max", fast)
        print(
            f"  offline baseline (aamr run, all five controllers and the report): {offline:.1f} s"
        )
        one = replay(BUNDLED, tmp / "max-1", "max", args.controller, processes="1")
        show("bundled sample, --rate max, the ground model in one process (the baseline)", one)
        print(
            f"  real-time factor with {fast['ground_processes']} ground processes against one: "
            f"{fast['real_time_factor'] / one['real_time_factor']:.2f}x"
        )
        runs = [fast, one]
        figures = fast_figures("bundled sample", fast, one)
        base = f"the offline `aamr run` of five controllers, {offline:.1f} s"
        figures.append(
            fig("`aamr replay`, bundled sample, `--rate max`: wall", fast["wall_s"], "s", base)
        )
        settings = (
            ("all", "fifo", "no", ""),
            ("one", "fifo", "no", ", the loop and the ground model on one core"),
            ("one", "normal", "no", ", on one core, the loop at normal priority (the baseline)"),
            ("one", "fifo", "record", ", on one core, with the recording (the command's default)"),
        )
        for cores, policy, record, title in settings:
            real = [
                replay(
                    BUNDLED,
                    tmp / f"{cores}-{policy}-{record}-{i}",
                    "1.0",
                    args.controller,
                    cores,
                    policy,
                    record,
                )  # fmt: skip
                for i in range(args.repeat)
            ]
            show(f"bundled sample, --rate 1.0{title}", real[0])
            for i, r in enumerate(real):
                lat, cc = r["latency"], r["latency"]["controller_cycle"]
                print(
                    f"  run {i + 1}: controller cycle median / p99 / max {cc['median_ms']:.2f} / "
                    f"{cc['p99_ms']:.2f} / {cc['max_ms']:.2f} ms, past {lat['deadline_ms']:.0f} "
                    f"ms: {lat['cycles_past_deadline']} of {lat['cycles']}, updates waited for: "
                    f"{r['counts']['updates_waited_for']}, loop {r['loop_scheduling']}"
                )
            met = sum(
                r["latency"]["controller_cycle"]["p99_ms"] <= 5.0
                and r["latency"]["cycles_past_deadline"] <= r["latency"]["cycles"] // 1000
                for r in real
            )
            print(f"  p99 <= 5 ms and at most 1 in 1000 past the deadline: {met} of {len(real)}")
            p99 = [r["latency"]["controller_cycle"]["p99_ms"] for r in real]
            past = sum(r["latency"]["cycles_past_deadline"] > 0 for r in real)
            what = f"`aamr replay`, `--rate 1.0`{title.split(' (')[0]}: controller cycle p99"
            note = f"{len(real)} runs, {past} with a cycle past 20 ms"
            figures.append(fig(what[:100], f"{min(p99):.2f}–{max(p99):.2f}", "ms", note=note))
            runs += real
        same = all(table1(r, args.controller) == table1(fast, args.controller) for r in runs)
        print(f"\nTable 1 the same at --rate max and in every run at 1.0: {same}")
        record_figures(
            "bench_replay", figures, command=f"bench/bench_replay.py --repeat {args.repeat}"
        )
        if args.long:
            long = replay(args.long, tmp / "long", "max", args.controller)
            show(f"{args.long}, --rate max", long)
            memory_over_the_run(tmp / "long" / "replay" / "latency.parquet")
            figures = fast_figures("the long dataset", long)
            figures += [fig("`aamr replay`, the long dataset: log", long["log_s"], "s")]
            record_figures(
                "bench_replay-long", figures, command="bench/bench_replay.py --long DATASET"
            )


def fast_figures(what: str, fast: dict, one: dict | None = None) -> list[dict]:
    """A replay at --rate max: its real-time factor (beside one ground process's), the
    loop's alone, the ground update and the controller cycle, the peak memory."""
    lat = fast["latency"]
    base = ratio = None
    if one is not None:
        base = f"one ground process, {one['real_time_factor']:.2f}"
        ratio = fast["real_time_factor"] / one["real_time_factor"]
    n = fast["ground_processes"]
    out = [
        fig(
            f"`aamr replay`, {what}, `--rate max`: real-time factor",
            fast["real_time_factor"],
            "",
            base,
            ratio,
            f"{n} ground process(es)",
        ),
        fig(
            f"`aamr replay`, {what}: peak memory",
            fast["peak_rss_mb"],
            "MB",
            note=f"loop {fast['peak_rss_mb_loop']:.0f} MB",
        ),
    ]
    if fast.get("loop_real_time_factor"):
        rtf = fast["loop_real_time_factor"]
        out.append(fig(f"`aamr replay`, {what}: the loop alone, real-time factor", rtf, ""))
    names = {"controller_cycle": "controller cycle", "update": "ground update"}
    names |= {"registration": "registration"}
    for step, name in names.items():
        v = lat.get(step)
        if v and v["n"]:
            text = f"{v['median_ms']:.2f} / {v['p99_ms']:.2f} / {v['max_ms']:.2f}"
            out.append(fig(f"`aamr replay`, {what}: {name}, median / p99 / max", text, "ms"))
    return out


def table1(s: dict, controller: str) -> dict:
    return {k: v for k, v in s["controllers"][controller].items() if "solve" not in k}


def memory_over_the_run(path) -> None:
    """Each process's resident set as the run goes on (latency.parquet): flat when the
    state the loop holds is a window around the robot."""
    import pandas as pd

    lat = pd.read_parquet(path)
    print("  resident set by the end of each part of the run (MB): loop, ground model")
    for f in (0.1, 0.25, 0.5, 0.75, 1.0):
        part = lat.iloc[: max(1, int(f * len(lat)))]
        print(
            f"    {f:>5.0%} of the log: {part.rss_mb.max():6.0f}, {part.ground_rss_mb.max():6.0f}"
            f"   returns held {part.returns_held.max()}"
        )


if __name__ == "__main__":
    main()
