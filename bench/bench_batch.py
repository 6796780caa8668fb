"""`aamr batch` on Dask: the same batch of small synthetic datasets with 1 and with 2
worker processes (LocalCluster on 127.0.0.1), every stage redone; the speed-up is the
ratio of the two wall times, measured in this one call.

--quick: one copy of the bundled sample, analysed over a 2.5 m window.

Usage: python bench/bench_batch.py [--datasets 4] [--length 3] [--quick] [--work DIR]
"""

from __future__ import annotations

import re
import shutil
import sys
import time
from pathlib import Path

from benchkit import BUNDLED, QUICK_WINDOW, parser, synth, work_dir

from aamr_pipeline.config import load_named
from aamr_pipeline.pipeline import run_batch


def quick_copy(dest: Path) -> None:
    """The bundled sample, its analysed window shortened to QUICK_WINDOW."""
    shutil.copytree(BUNDLED, dest, dirs_exist_ok=True)
    toml = dest / "dataset.toml"
    win = f"window_l_m = [{QUICK_WINDOW[0]}, {QUICK_WINDOW[1]}]"
    text, n = re.subn(r"window_l_m = \[[^\]]*\]", win, toml.read_text(encoding="utf-8"))
    if n != 1:
        sys.exit(f"{toml}: no analysis window to shorten")
    toml.write_text(text, encoding="utf-8")


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--datasets", type=int, default=4)
    ap.add_argument("--length", type=float, default=3.0, help="each dataset's length (m)")
    args = ap.parse_args()
    cfg, ccfg = load_named("aamr"), load_named("controllers")
    with work_dir(args.work) as tmp:
        root = tmp / "datasets"
        for k in range(1 if args.quick else args.datasets):
            if args.quick:
                quick_copy(root / f"lane-{k}")
            else:
                synth(root / f"lane-{k}", scenario="random", seed=k, length_m=args.length)
        walls = {}
        for workers in (1, 2):
            t0 = time.perf_counter()
            rows = run_batch(root, tmp / f"runs-{workers}", cfg, ccfg, workers=workers, force=True)
            walls[workers] = time.perf_counter() - t0
            ok = sum(r["status"] == "ok" for r in rows)
            print(f"{workers} worker(s): {ok}/{len(rows)} datasets in {walls[workers]:.1f} s")
            if ok < len(rows):
                failed = [f"{r['dataset']}: {r['error']}" for r in rows if r["status"] != "ok"]
                sys.exit("datasets failed:\n" + "\n".join(failed))
    print(f"speed-up with 2 workers: {walls[1] / walls[2]:.2f}x (ideal 2.00x on 2 cores)")


if __name__ == "__main__":
    main()
