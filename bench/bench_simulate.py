"""Benchmark of `aamr simulate` on the bundled sample: the whole simulation of every
controller over the analysed window, and the per-step cost (controller + model
+ metrics) against the 20 ms real-time budget of one step; the PFCs' solve time per
step (median, 99th percentile) over three repeats, and against p-stability's controller
time in the same process (this machine's timings drift by up to 2x between runs).
Each repeat runs the PFCs twice, with the compiled kernels (control.pfc_kernels, the
default) and with the NumPy reference path (`[compute] kernels = "numpy"`, the implementation before
them), and prints the two side by side with their ratio; the target (issue 16): median
<= 0.25 ms, p99 <= 1 ms per step on a quiet machine.

--quick: a 2.5 m window, one repeat.

Usage: python bench/bench_simulate.py [--quick] [--work DIR]
"""

from __future__ import annotations

import time

from benchkit import QUICK_WINDOW, fig, parser, prepared, record, work_dir

from aamr_pipeline.config import load_named
from aamr_pipeline.robot.model import pose, static_wrench, tipover_angles
from aamr_pipeline.simulate.run import run_simulate


def main() -> None:
    args = parser(__doc__).parse_args()
    cfg, ccfg = load_named("aamr"), load_named("controllers")
    window = QUICK_WINDOW if args.quick else None
    with work_dir(args.work) as tmp:
        run = prepared(tmp / "run", cfg, quick=args.quick)
        t0 = time.perf_counter()
        out = run_simulate(run, cfg, ccfg, window=window)
        wall = time.perf_counter() - t0
        steps = out.steps
        print(
            f"simulate all controllers over l in {out.window_l_m} m: "
            f"{steps} steps of {out.step_s * 1e3:.0f} ms, {wall:.2f} s in all"
        )
        for name, s in out.controllers.items():
            per = out.timings[f"{name}_s"] / steps
            print(
                f"  {name:<14} {per * 1e3:7.3f} ms per step ({per / 0.02:.4f} x the 20 ms "
                f"budget); controller alone mean {s['solve_s_mean'] * 1e3:.3f} ms, median "
                f"{s['solve_s_median'] * 1e3:.3f} ms, p99 {s['solve_s_p99'] * 1e3:.3f} ms, max "
                f"{s['solve_s_max'] * 1e3:.3f} ms"
            )
        pfcs = ("pfc-orientation", "pfc-stability")
        numpy = cfg.model_copy(
            update={"compute": cfg.compute.model_copy(update={"kernels": "numpy"})}
        )
        figures = [fig("`aamr simulate` of every controller, bundled sample", wall, "s")]
        medians: dict[str, list[float]] = {n: [] for n in pfcs}
        p99s: dict[str, list[float]] = {n: [] for n in pfcs}
        refs: dict[str, list[float]] = {n: [] for n in pfcs}
        for rep in range(1 if args.quick else 3):
            c = run_simulate(run, cfg, ccfg, ["p-stability", *pfcs], window=window)
            c = c.controllers
            ref = run_simulate(run, numpy, ccfg, list(pfcs), window=window).controllers
            base = c["p-stability"]["solve_s_median"]
            for n in pfcs:
                medians[n].append(c[n]["solve_s_median"] * 1e3)
                p99s[n].append(c[n]["solve_s_p99"] * 1e3)
                refs[n].append(ref[n]["solve_s_median"] * 1e3)
            print(
                f"  repeat {rep + 1}: "
                + "; ".join(
                    f"{n} median {c[n]['solve_s_median'] * 1e3:.3f} ms "
                    f"({c[n]['solve_s_median'] / base:.2f} x p-stability), p99 "
                    f"{c[n]['solve_s_p99'] * 1e3:.3f} ms"
                    for n in pfcs
                )
            )
            print(
                "    NumPy reference path: "
                + "; ".join(
                    f"{n} median {ref[n]['solve_s_median'] * 1e3:.3f} ms (compiled / reference "
                    f"{c[n]['solve_s_median'] / ref[n]['solve_s_median']:.2f}), p99 "
                    f"{ref[n]['solve_s_p99'] * 1e3:.3f} ms "
                    f"({c[n]['solve_s_p99'] / ref[n]['solve_s_p99']:.2f})"
                    for n in pfcs
                )
            )
    # One step of the model + metrics on its own (pose, static wrench, tip-over angles).
    n = 200 if args.quick else 2000
    t0 = time.perf_counter()
    for _ in range(n):
        _, R = pose(0.0, 0.0, 0.1, 0.0, 0.2, 0.05, 0.55, 0.65, 1.0)
        f, eta = static_wrench(R, 100.0)
        tipover_angles(f, eta, 0.55, 0.65, 1.0)
    per = (time.perf_counter() - t0) / n
    print(f"one step of model + metrics: {per * 1e6:.1f} us ({per / 0.02:.5f} x the 20 ms budget)")
    for n in pfcs:
        med, r = min(medians[n]), min(refs[n])
        span = f"{len(medians[n])} repeat(s): {min(medians[n]):.3f}–{max(medians[n]):.3f} ms"
        figures.append(
            fig(
                f"{n} step, bundled sample, median",
                med,
                "ms",
                f"the NumPy reference path, {r:.3f} ms",
                r / med,
                span,
            )
        )
        figures.append(
            fig(
                f"{n} step, bundled sample, p99",
                min(p99s[n]),
                "ms",
                note=f"largest {max(p99s[n]):.3f} ms",
            )
        )
    figures.append(
        fig("one step of model + metrics", per * 1e6, "µs", "the 20 ms budget", per / 0.02)
    )
    record("bench_simulate", figures, quick=args.quick)


if __name__ == "__main__":
    main()
