"""Table 1 of the bundled sample and how it moves with every choice that drives it.

For each variant: the standard configuration's column, P's and the PFCs' figures, the
stability ceiling for |dh| <= 2 cm, and the four shape ratios the project checks (PFC h&o
roll / P's and / std's; PFC h&s beta / std's and / P stability's), as a markdown table.

- ``seeds``: the soergel scenario at seeds 7-10, on the estimate and on the true terrain;
- ``sensitivity``: one choice changed at a time from the defaults: the contact model
  (natural frequencies, damping ratios, the tyres' patch, the path window), the PFC's
  clearance band and horizon, eq 20's reference, P stability's wrench, the leg stroke,
  and the event (speed, crest, the footprint's wheelbase), regenerated where the data
  depend on it.

--doc PATH: the table also written between the markers ``<!-- bench_table1 seeds: begin
-->`` and ``<!-- bench_table1 seeds: end -->`` (``sensitivity`` for the other) of PATH,
docs/control.md.

--quick: the bundled sample only (seed 7), cut down to the scans of a 2.5 m window
(benchkit.quick_sample) and simulated over it; for ``sensitivity``, the first value of
each choice and none of those that regenerate the data. Nothing is written to --doc.

Usage: python bench/bench_table1.py [seeds|sensitivity] [--quick] [--work DIR] [--doc PATH]
"""

from __future__ import annotations

import copy
import time
from pathlib import Path

from benchkit import (
    BUNDLED,
    QUICK_WINDOW,
    add_doc_option,
    fig,
    parser,
    quick_sample,
    record,
    work_dir,
    write_block,
)

from aamr_pipeline.config import load_named
from aamr_pipeline.ingest.run import run_ingest
from aamr_pipeline.model.run import run_model
from aamr_pipeline.simulate.run import run_simulate
from aamr_pipeline.synth import scenarios
from aamr_pipeline.synth.generate import run_synth
from aamr_pipeline.synth.scenarios import SynthOptions
from aamr_pipeline.table1 import shape_ratios

HEADER = (
    "| {what} | std roll | std Δγ | std β | P o. roll | P s. β | PFC h&o roll "
    "| PFC h&s β | PFC Δh [cm] | ceiling | h&o/P | h&o/std | h&s/std | h&s/P |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def row(label: str, out) -> str:
    c = out.controllers
    ratios = [r.ours for r in shape_ratios(c)]
    dh = 100 * max(c["pfc-orientation"]["dh_max_m"], c["pfc-stability"]["dh_max_m"])
    cells = [
        c["std"]["roll_max_deg"],
        c["std"]["dgamma_max_deg"],
        c["std"]["beta_min_deg"],
        c["p-orientation"]["roll_max_deg"],
        c["p-stability"]["beta_min_deg"],
        c["pfc-orientation"]["roll_max_deg"],
        c["pfc-stability"]["beta_min_deg"],
        dh,
        out.ceiling.beta_min_deg,
    ]
    text = [f"{v:.1f}" for v in cells] + ["–" if r is None else f"{r:.2f}" for r in ratios]
    return f"| {label} | " + " | ".join(text) + " |"


def prepared(
    tmp: Path, name: str, cfg, opts: SynthOptions | None = None, quick: bool = False
) -> Path:
    """A run directory with ingest and model done: the bundled sample (cut down to the
    quick window's scans when ``quick``), or a dataset made with ``opts``."""
    run = tmp / name / "run"
    dataset = quick_sample(tmp / name / "ds") if quick else BUNDLED
    if opts is not None:
        dataset = tmp / name / "ds"
        run_synth(dataset, opts, load_named("laurel"), cfg)
    run_ingest(dataset, run, cfg)
    run_model(run, cfg)
    return run


def with_bank(**bank):
    """Change the soergel event's bank; returns the event as it was, to restore."""
    saved = copy.deepcopy(scenarios.ORCHARD["soergel"])
    scenarios.ORCHARD["soergel"]["bank"].update(bank)
    return saved


def ratio_figures(outs: dict[str, dict]) -> list[dict]:
    """Each of Table 1's four shape ratios: its lowest and highest over the runs
    ``outs`` (a label each), the lowest's run named."""
    per_run = {k: shape_ratios(o.controllers) for k, o in outs.items()}
    labels = [r.label for r in next(iter(per_run.values()))]
    figures = []
    for i, label in enumerate(labels):
        got = {k: rs[i].ours for k, rs in per_run.items() if rs[i].ours is not None}
        if not got:
            continue
        lo, hi = min(got, key=got.get), max(got, key=got.get)
        note = f"at {lo}; highest {got[hi]:.2f} at {hi}" if len(got) > 1 else f"at {lo}"
        what = f"Table 1 {label}, lowest of {len(got)} runs"
        figures.append(fig(what, got[lo], "", note=note[:80]))
    return figures


def seeds(tmp: Path, cfg, ccfg, quick: bool = False, doc: Path | None = None) -> None:
    head = HEADER.format(what="seed, plant")
    print(head)
    outs, rows = {}, []
    window = QUICK_WINDOW if quick else None
    for seed in (7,) if quick else (7, 8, 9, 10):
        opts = None if seed == 7 else SynthOptions(scenario="soergel", seed=seed)
        run = prepared(tmp, f"seed{seed}", cfg, opts, quick)
        for plant in ("estimate", "truth"):
            out = run_simulate(run, cfg, ccfg, plant=plant, window=window, ceiling_dh_m=0.02)
            rows.append(row(f"{seed}, {plant}", out))
            print(rows[-1], flush=True)
            outs[f"seed {seed}, {plant}"] = out
    c = outs["seed 7, estimate"].controllers
    figures = ratio_figures(outs) + [
        fig("Table 1, bundled sample: std roll max", c["std"]["roll_max_deg"], "°"),
        fig("Table 1, bundled sample: std beta min", c["std"]["beta_min_deg"], "°"),
        fig("Table 1, bundled sample: PFC h&s beta min", c["pfc-stability"]["beta_min_deg"], "°"),
    ]
    record("bench_table1-seeds", figures, quick, "bench/bench_table1.py seeds")
    write_block(doc, "bench_table1 seeds", "\n".join([head, *rows]), quick)


def sensitivity(tmp: Path, cfg, ccfg, quick: bool = False, doc: Path | None = None) -> None:
    head = HEADER.format(what="variant")
    print(head)
    run = prepared(tmp, "base", cfg, quick=quick)
    window = QUICK_WINDOW if quick else None

    def each(values):
        """The values of one choice (the first only in a quick run)."""
        return values[:1] if quick else values

    outs, rows = {}, []

    def sim(label, c=cfg, cc=ccfg, r=run):
        t0 = time.perf_counter()
        out = run_simulate(r, c, cc, window=window, ceiling_dh_m=0.02)
        rows.append(row(label, out))
        print(rows[-1] + f" <!-- {time.perf_counter() - t0:.1f} s -->", flush=True)
        outs[label] = out

    sim("defaults")

    def contact(**kw):
        return cfg.model_copy(update={"contact": cfg.contact.model_copy(update=kw)})

    def pfc(**kw):
        return ccfg.model_copy(update={"pfc": ccfg.pfc.model_copy(update=kw)})

    for f in each((2.0, 4.0)):
        sim(f"heave {f:g} Hz", contact(heave_hz=f))
    for f in each((1.8, 3.0)):
        sim(f"roll {f:g} Hz", contact(roll_hz=f))
    for z in each((0.25, 0.6)):
        sim(
            f"damping ratios {z:g}",
            contact(heave_damping_ratio=z, roll_damping_ratio=z, pitch_damping_ratio=z),
        )
    sim("pitch 1.5 Hz", contact(pitch_hz=1.5))
    for p in each((0.0, 0.3)):
        sim(f"tyre patch {p:g} m", contact(tyre_patch_m=p))
    for w in each((0.25, 1.0)):
        sim(f"path window {w:g} s", contact(path_window_s=w))
    for band in each((0.01, 0.03, None)):
        label = "without the band" if band is None else f"band {100 * band:g} cm"
        sim(f"PFC clearance {label}", cc=pfc(clearance_band_m=band))
    for scale in each((0.01, 0.05)):
        sim(f"PFC height scale {scale:g} m", cc=pfc(height_scale_m=scale))
    for th in each((1.0, 3.0)):
        sim(f"PFC h&s horizon {th:g} s", cc=pfc(horizon_stability_s=th))
    for tau in each((0.1, 0.53)):
        sim(f"eq 20 τ = {tau:g} s", cc=pfc(reference_tau_s=tau))
    sim("PFC h&s predicted under gravity alone", cc=pfc(stability_prediction="static"))
    static_p = ccfg.model_copy(
        update={"proportional": ccfg.proportional.model_copy(update={"stability_wrench": "static"})}
    )
    sim("P stability under gravity alone", cc=static_p)
    for lo, hi in each(((0.4, 0.8), (0.2, 1.1))):
        robot = cfg.robot.model_copy(update={"stroke_min_m": lo, "stroke_max_m": hi})
        sim(f"stroke [{lo:g}, {hi:g}] m", c=cfg.model_copy(update={"robot": robot}))
    if quick:
        record_sensitivity(outs, quick)
        write_block(doc, "bench_table1 sensitivity", "\n".join([head, *rows]), quick)
        return
    # The event and the robot's footprint: the data change, so they are made again.
    for v in (1.25, 1.75):
        r = prepared(tmp, f"v{v}", cfg, SynthOptions(scenario="soergel", seed=7, speed_m_s=v))
        sim(f"speed {v:g} m/s *", r=r)
    for crest in (0.25, 0.4):
        saved = with_bank(crest_m=crest)
        try:
            r = prepared(tmp, f"crest{crest}", cfg, SynthOptions(scenario="soergel", seed=7))
        finally:
            scenarios.ORCHARD["soergel"] = saved
        sim(f"crest {crest:g} m *", r=r)
    for b in (0.25, 0.5):
        fp = cfg.footprint.model_copy(
            update={"wheels_xy_m": [[b, 0.5], [b, -0.5], [-b, 0.5], [-b, -0.5]]}
        )
        c = cfg.model_copy(update={"footprint": fp})
        r = prepared(tmp, f"b{b}", c, SynthOptions(scenario="soergel", seed=7))
        sim(f"wheelbase {2 * b:g} m *", c=c, r=r)
    record_sensitivity(outs, quick)
    write_block(doc, "bench_table1 sensitivity", "\n".join([head, *rows]), quick)


def record_sensitivity(outs: dict[str, dict], quick: bool) -> None:
    """The defaults' four shape ratios, and each ratio's lowest over the variants."""
    ratios = shape_ratios(outs["defaults"].controllers)
    figures = [
        fig(f"Table 1 {r.label}, defaults", r.ours, "") for r in ratios if r.ours is not None
    ]
    figures += ratio_figures(outs)
    record("bench_table1-sensitivity", figures, quick, "bench/bench_table1.py sensitivity")


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("what", nargs="?", default="seeds", choices=("seeds", "sensitivity"))
    add_doc_option(ap, "docs/control.md")
    args = ap.parse_args()
    cfg, ccfg = load_named("aamr"), load_named("controllers")
    with work_dir(args.work) as tmp:
        run = {"seeds": seeds, "sensitivity": sensitivity}[args.what]
        run(tmp, cfg, ccfg, args.quick, args.doc)


if __name__ == "__main__":
    main()
