"""The PFC's coincident-point policies on the bundled sample: peak robot roll of
pfc-orientation, minimum stability angle of pfc-stability, the clearance error and the
solve time per step, beside the P controllers (the baseline run in the same call); then
the same for the clearance term's scale (height_scale_m) and the stability prediction
(the terrain's wrench or gravity alone) with the default policy.

--doc PATH: the two tables (policies; scale and prediction) also written between the
markers ``<!-- bench_pfc_policies: begin -->`` and ``<!-- bench_pfc_policies: end -->``
of PATH, docs/control.md; the defaults of configs/controllers.toml in bold.

--quick: a 2.5 m window, the first two policies and scales; nothing written to --doc.

Usage: python bench/bench_pfc_policies.py [--quick] [--work DIR] [--doc PATH]
"""

from __future__ import annotations

from benchkit import (
    QUICK_WINDOW,
    add_doc_option,
    fig,
    parser,
    prepared,
    record,
    work_dir,
    write_block,
)

from aamr_pipeline.config import load_named
from aamr_pipeline.simulate.run import run_simulate

POLICIES = [
    ("extrema", 0, 16, 0.1),
    ("extrema+uniform", 6, 16, 0.1),
    ("extrema+uniform", 10, 16, 0.2),
    ("uniform", 6, 16, 0.1),
    ("uniform", 10, 16, 0.1),
    ("uniform", 15, 16, 0.1),
    ("uniform", 20, 24, 0.1),
]
SCALES = [
    (1.0, "dynamic"),
    (0.3, "dynamic"),
    (0.1, "dynamic"),
    (0.05, "dynamic"),
    (0.02, "dynamic"),
    (0.01, "dynamic"),
    (1.0, "static"),
    (0.1, "static"),
]


def _row(o: dict, ref: dict) -> str:
    po, ps = o["pfc-orientation"], o["pfc-stability"]
    r_o = po["roll_max_deg"] / ref["p-orientation"]["roll_max_deg"]
    r_s = ps["beta_min_deg"] / ref["p-stability"]["beta_min_deg"]
    return (
        f"{po['roll_max_deg']:8.2f} {r_o:5.2f} "
        f"{po['dh_max_m'] * 100:6.2f} {po['solve_s_mean'] * 1e3:7.2f} | "
        f"{ps['beta_min_deg']:8.2f} {r_s:5.2f} "
        f"{ps['dh_max_m'] * 100:6.2f} {ps['solve_s_mean'] * 1e3:7.2f}"
    )


def _figures(label: str, o: dict, ref: dict) -> list[dict]:
    """PFC h&o's roll max against P orientation's, PFC h&s's beta min against P
    stability's."""
    ro, bs = o["pfc-orientation"]["roll_max_deg"], o["pfc-stability"]["beta_min_deg"]
    po, ps = ref["p-orientation"]["roll_max_deg"], ref["p-stability"]["beta_min_deg"]
    return [
        fig(f"PFC h&o roll max, {label}", ro, "°", f"P orientation, {po:.2f}°", ro / po),
        fig(f"PFC h&s beta min, {label}", bs, "°", f"P stability, {ps:.2f}°", bs / ps),
    ]


def _cells(o: dict, ref: dict) -> list[str]:
    """A doc table's PFC columns: h&o roll max (/P), its |dh|, h&s beta min (/P), its |dh|."""
    po, ps = o["pfc-orientation"], o["pfc-stability"]
    r_o = po["roll_max_deg"] / ref["p-orientation"]["roll_max_deg"]
    r_s = ps["beta_min_deg"] / ref["p-stability"]["beta_min_deg"]
    return [
        f"{po['roll_max_deg']:.2f} ({r_o:.2f})",
        f"{100 * po['dh_max_m']:.2f}",
        f"{ps['beta_min_deg']:.2f} ({r_s:.2f})",
        f"{100 * ps['dh_max_m']:.2f}",
    ]


def _bold(cells: list[str], default: bool) -> list[str]:
    return [f"**{c}**" for c in cells] if default else cells


PFC_HEAD = "PFC h&o φ_R max [°] (/P) | Δh [cm] | PFC h&s β min [°] (/P) | Δh [cm]"


def _with(base, **update):
    return base.model_copy(update={"pfc": base.pfc.model_copy(update=update)})


def main() -> None:
    ap = parser(__doc__)
    add_doc_option(ap, "docs/control.md")
    args = ap.parse_args()
    cfg, base = load_named("aamr"), load_named("controllers")
    window = QUICK_WINDOW if args.quick else None
    policies, scales = (POLICIES[:2], SCALES[:2]) if args.quick else (POLICIES, SCALES)
    pfcs = ["pfc-orientation", "pfc-stability"]
    with work_dir(args.work) as tmp:
        run = prepared(tmp / "run", cfg, quick=args.quick)
        ref = run_simulate(run, cfg, base, ["std", "p-orientation", "p-stability"], window=window)
        ref = ref.controllers
        print(
            f"std: roll max {ref['std']['roll_max_deg']:.2f} deg, beta min "
            f"{ref['std']['beta_min_deg']:.2f} deg; p-orientation roll max "
            f"{ref['p-orientation']['roll_max_deg']:.2f} deg; p-stability beta min "
            f"{ref['p-stability']['beta_min_deg']:.2f} deg"
        )
        print(
            f"{'policy':<16} {'unif':>4} {'cap':>4} {'space s':>7} | {'roll max':>8} "
            f"{'/P':>5} {'dh cm':>6} {'ms/step':>7} | {'beta min':>8} {'/P':>5} {'dh cm':>6} "
            f"{'ms/step':>7}"
        )
        figures = []
        p = base.pfc
        doc = [
            f"| policy | uniform | cap | spacing [s] | {PFC_HEAD} |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for pol, nu, cap, sp in policies:
            c = _with(
                base, coincident_policy=pol, uniform_points=nu, max_points=cap, min_spacing_s=sp
            )
            o = run_simulate(run, cfg, c, pfcs, window=window).controllers
            print(f"{pol:<16} {nu:>4} {cap:>4} {sp:>7.2f} | {_row(o, ref)}")
            figures += _figures(f"{pol} {nu}/{cap}, {sp:g} s", o, ref)
            default = (pol, nu, cap, sp) == (
                p.coincident_policy,
                p.uniform_points,
                p.max_points,
                p.min_spacing_s,
            )
            cells = [pol, str(nu), str(cap), f"{sp:g}", *_cells(o, ref)]
            doc.append("| " + " | ".join(_bold(cells, default)) + " |")
        doc += [
            "",
            f"| height_scale_m | stability prediction | {PFC_HEAD} |",
            "|---|---|---|---|---|---|",
        ]
        print(f"\n{'height scale m':>14} {'prediction':>18} | (columns as above)")
        for hs, pred in scales:
            c = _with(base, height_scale_m=hs, stability_prediction=pred)
            o = run_simulate(run, cfg, c, pfcs, window=window).controllers
            print(f"{hs:>14.2f} {pred:>18} | {_row(o, ref)}")
            figures += _figures(f"height scale {hs:g} m, {pred}", o, ref)
            default = (hs, pred) == (p.height_scale_m, p.stability_prediction)
            what = {"dynamic": "the terrain's wrench", "static": "gravity alone"}[pred]
            cells = [f"{hs:g}", what, *_cells(o, ref)]
            doc.append("| " + " | ".join(_bold(cells, default)) + " |")
    record("bench_pfc_policies", figures, quick=args.quick)
    write_block(args.doc, "bench_pfc_policies", "\n".join(doc), args.quick)


if __name__ == "__main__":
    main()
