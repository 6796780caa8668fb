"""What two processes gain over one on this machine, by kind of work: the ceiling
under `aamr batch`'s speed-up with two workers.

Each kernel runs for a fixed amount of work in a fresh interpreter, alone and then as
two copies at once; the ratio is 2 x (the time alone) / (the time of the pair), 2.00x
when two cores share nothing. The kernels: pure Python (the interpreter's loop, in the
core's own caches), NumPy on arrays that fit in the caches (200 k float64), and NumPy
streaming arrays through memory (20 M float64, 160 MB each: bound by the memory's
bandwidth, which two cores share). Repeats alternate, alone and paired; the figures are
medians (and the range).

--quick: one repeat of a twentieth of the work.

Usage: python bench/bench_cores.py [--repeat 5] [--quick]
"""

from __future__ import annotations

import statistics
import subprocess
import sys

from benchkit import fig, parser, record

KERNELS = {
    "pure Python loop": "s = 0\nfor i in range({n}):\n    s += i * i",
    "NumPy in cache (200 k float64)": (
        "import numpy as np\na = np.random.default_rng(0).random(200_000)\n"
        "for _ in range({n}):\n    b = np.sqrt(a) * 1.5 + a"
    ),
    "NumPy through memory (20 M float64)": (
        "import numpy as np\na = np.random.default_rng(0).random(20_000_000)\n"
        "for _ in range({n}):\n    b = np.sqrt(a) * 1.5 + a"
    ),
}
WORK = {"pure Python loop": 20_000_000, "NumPy in cache (200 k float64)": 2000}
WORK["NumPy through memory (20 M float64)"] = 20
TIMED = "import time\nt0 = time.perf_counter()\n{body}\nprint(time.perf_counter() - t0)"


def timed(code: str, copies: int) -> float:
    """The wall time of ``copies`` interpreters running ``code`` at once, from the first
    start to the last end of their timed parts (their imports excluded)."""
    procs = [
        subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        for _ in range(copies)
    ]
    return max(float(p.communicate()[0]) for p in procs)


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    repeat, scale = (1, 0.05) if args.quick else (args.repeat, 1.0)
    print(f"two processes against one, median of {repeat} (range):")
    figures = []
    for name, body in KERNELS.items():
        code = TIMED.format(body=body.format(n=max(1, int(WORK[name] * scale))))
        ratios, alone = [], []
        for _ in range(repeat):
            t1 = timed(code, 1)
            t2 = timed(code, 2)
            alone.append(t1)
            ratios.append(2 * t1 / t2)
        print(
            f"  {name:38s} {statistics.median(ratios):.2f}x ({min(ratios):.2f}-"
            f"{max(ratios):.2f}); alone {statistics.median(alone):.2f} s"
        )
        span = f"median of {repeat} ({min(ratios):.2f}–{max(ratios):.2f})"
        what = f"two processes against one: {name}"
        figures.append(
            fig(what, statistics.median(ratios), "x", "2.00x sharing nothing", note=span)
        )
    record("bench_cores", figures, quick=args.quick)


if __name__ == "__main__":
    main()
