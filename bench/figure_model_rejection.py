"""Figure: terrain roll and pitch error of theta(l) with and without the grass/trunk
rejection, on the bundled sample against its truth (docs/figures/model-rejection.png).

--quick: the bundled sample cut down to the scans of a 2.5 m window (benchkit.quick_sample),
the figure over that window written under the work folder (a temporary one by default),
not over docs/figures/.

Usage: python bench/figure_model_rejection.py [OUT_PNG] [--quick] [--work DIR]
"""

from __future__ import annotations

import shutil
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from benchkit import BUNDLED as DATA  # noqa: E402
from benchkit import QUICK_WINDOW, ROOT, fig, parser, quick_sample, record, work_dir  # noqa: E402

from aamr_pipeline.config import load_named  # noqa: E402
from aamr_pipeline.ingest.run import run_ingest  # noqa: E402
from aamr_pipeline.model.run import run_model  # noqa: E402
from aamr_pipeline.rundir import RunDir  # noqa: E402


def errors(run: Path, window: tuple[float, float] = (0.0, 13.4)) -> pd.DataFrame:
    est = RunDir(run).read_table("model/planes.parquet")
    truth = pd.read_parquet(DATA / "truth" / "planes.parquet")
    m = est.merge(truth, on="l", suffixes=("", "_true"))
    return m[(m.l >= window[0]) & (m.l <= window[1])]


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("out", nargs="?", type=Path, help="the figure (PNG) to write")
    args = ap.parse_args()
    cfg = load_named("aamr")
    with work_dir(args.work) as tmp:
        a, b = tmp / "reject", tmp / "raw"
        data = quick_sample(tmp / "quick-sample") if args.quick else DATA
        window = QUICK_WINDOW if args.quick else (0.0, 13.4)
        run_ingest(data, a, cfg)
        shutil.copytree(RunDir(a).folder("ingest"), RunDir(b).folder("ingest"), dirs_exist_ok=True)
        run_model(a, cfg)
        run_model(b, cfg, reject=False)
        ea, eb = errors(a, window), errors(b, window)
        out = args.out or (
            tmp / "model-rejection.png"
            if args.quick
            else ROOT / "docs" / "figures" / "model-rejection.png"
        )
        figure(ea, eb, out)
    rms = {}
    for e, name in ((ea, "with rejection"), (eb, "without rejection")):
        v = e.valid
        rms[name] = [
            float(np.sqrt(np.mean(np.degrees(e[c] - e[f"{c}_true"])[v] ** 2)))
            for c in ("roll", "pitch")
        ]
        print(
            f"{name}: valid {v.mean():.1%}; roll RMS {rms[name][0]:.3f} deg, pitch RMS "
            f"{rms[name][1]:.3f} deg"
        )
    (ro, po), (rr, pr) = rms["with rejection"], rms["without rejection"]
    figures = [
        fig("ϑ(l) roll error with the grass/trunk rejection, RMS", ro, "°", f"without, {rr:.3f}°"),
        fig("ϑ(l) pitch error with the grass/trunk rejection, RMS", po, "°", f"without, {pr:.3f}°"),
    ]
    record("figure_model_rejection", figures, quick=args.quick)


def figure(ea: pd.DataFrame, eb: pd.DataFrame, out: Path) -> None:
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    axes[0].plot(ea.l, np.degrees(ea.roll_true), "k-", lw=1.5, label="truth")
    axes[0].plot(ea.l, np.degrees(ea.roll), "-", lw=1, label="with rejection")
    axes[0].plot(eb.l, np.degrees(eb.roll), "-", lw=1, alpha=0.8, label="without rejection")
    axes[0].set_ylabel("terrain roll [deg]")
    for ax, col in ((axes[1], "roll"), (axes[2], "pitch")):
        for e, name in ((ea, "with rejection"), (eb, "without rejection")):
            d = np.degrees(e[col] - e[f"{col}_true"])
            rms = np.sqrt(np.nanmean(d**2))
            ax.plot(
                e.l, d, lw=1, label=f"{name} (RMS {rms:.2f} deg, max {np.nanmax(np.abs(d)):.2f})"
            )
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(f"{col} error [deg]")
        ax.legend(loc="upper left", fontsize=8)
    axes[0].legend(loc="upper left", fontsize=8)
    axes[-1].set_xlabel("travelled distance l [m]")
    fig.suptitle(
        "theta(l) on data/soergel-sim: ground extraction with and without the grass/trunk rejection"
    )
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
