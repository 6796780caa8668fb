"""How Table 1 on physical tyres moves with what the tyre map does not vary: the plant's
integration step and the tyres' unloaded radius.

The unilateral plant (robot/unilateral.py) is integrated with RK4 at a substep that turns
its stiffest mode by at most 0.1 rad; the contact patch follows from the radius R and the
static deflection, 2 sqrt(2 R delta) (robot/tyres.py). This bench reruns two cells of the
tyre map (bench/bench_tyre_map.py) with 2x and 4x as many substeps, and with other radii,
and prints, per cell, seed and plant, the std column (roll max, dgamma max, beta min; deg)
and the PFC's two ratios (h&s / std beta, h&o / P-o roll), and the largest change of each
against the default (the config's radius, 0.15 m, at the default substep). A figure that
moves by less than the map's tolerances (1 / 6 / 2 deg on the std column) is not driven
by the choice.

Usage: python bench/bench_tyre_numerics.py [--quick] [--work DIR] [--seeds 7,13]
       [--factors 1,2,4] [--radii 0.1,0.3] [--out docs/figures/tyre-numerics.json]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_tyre_map import judge, prepared, tyres_config  # noqa: E402
from benchkit import fig, parser, record, work_dir  # noqa: E402

from aamr_pipeline.config import load_named  # noqa: E402
from aamr_pipeline.robot import unilateral  # noqa: E402
from aamr_pipeline.simulate import core  # noqa: E402
from aamr_pipeline.simulate.run import run_simulate  # noqa: E402

# (CM height m, fore-aft spacing m, stiffness kN/m, heave damping ratio): the default
# tyres on the default body, and the map's cell nearest the paper's std column.
CELLS = ((0.6, 1.0, 50.0, 0.1), (0.5, 0.6, 50.0, 0.4))
PLANTS = ("estimate", "truth")


def with_substeps(factor: int):
    """Make the plant integrate at ``factor`` times its substeps (both call sites)."""
    base = unilateral.substeps

    def more(tm, mass_kg: float, T: float) -> int:
        return factor * base(tm, mass_kg, T)

    return base, more


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--seeds", default="7,13")
    ap.add_argument("--factors", default="1,2,4")
    ap.add_argument("--radii", default="0.1,0.3", help="tyres' unloaded radii, m")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--from-json", type=Path, default=None, help="record a run's JSON (no runs)")
    args = ap.parse_args()
    if args.from_json is not None:
        rec = json.loads(args.from_json.read_text())
        record_changes(rec["runs"], args.quick)
        return
    seeds = [int(v) for v in args.seeds.split(",")]
    factors = [int(v) for v in args.factors.split(",")]
    radii = [float(v) for v in args.radii.split(",")]
    cells, plants, window = CELLS, PLANTS, None
    if args.quick:
        seeds, factors, cells, plants, window = [7], [1, 2], CELLS[:1], PLANTS[:1], (9.0, 11.5)
        radii = radii[:1]
    # (substep factor, radius m; None: the config's): the default first, then each change.
    variants = [(1, None)] + [(f, None) for f in factors if f != 1] + [(1, r) for r in radii]
    base, ccfg = load_named("aamr"), load_named("controllers")
    rows = []
    original = unilateral.substeps
    with work_dir(args.work) as tmp:
        for h, b, k, z in cells:
            for seed in seeds:
                run = prepared(tmp, seed, base, b, "truth" in plants)
                for plant in plants:
                    for f, radius in variants:
                        cfg = tyres_config(base, 1000.0 * k, z, b, h, radius_m=radius)
                        _, more = with_substeps(f)
                        unilateral.substeps = core.substeps = more
                        try:
                            s = run_simulate(run, cfg, ccfg, plant=plant, window=window)
                        finally:
                            unilateral.substeps = core.substeps = original
                        j = judge(s.controllers, cfg.robot.u_max_m_s)
                        r = {"h_star_m": h, "wheelbase_m": b, "k_kn_m": k, "zeta": z,
                             "seed": seed, "plant": plant, "factor": f, "radius_m": radius,
                             "std": j["std"],
                             "hs_std_beta": j["hs_std_beta"], "ho_po_roll": j["ho_po_roll"],
                             "pfc_hs_beta_deg": j["pfc_hs_beta_deg"]}  # fmt: skip
                        rows.append(r)
                        print(json.dumps(r), flush=True)
    moves = {kind: summary(rows, kind) for kind in ("substeps", "radius")}
    print(json.dumps(moves, indent=1))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"runs": rows, "largest_change": moves}, indent=1))
    record_changes(rows, args.quick)


def record_changes(rows, quick: bool) -> None:
    """The largest changes with the substeps and with the radius, in bench/results."""
    n = len({_key(r) for r in rows})
    names = {
        "std_roll_deg": ("std roll max", "deg"),
        "std_dgamma_deg": ("std dgamma max", "deg"),
        "std_beta_deg": ("std beta min", "deg"),
        "pfc_hs_beta_deg": ("PFC h&s beta min", "deg"),
        "hs_std_beta": ("PFC h&s / std beta", "ratio"),
        "ho_po_roll": ("PFC h&o / P-o roll", "ratio"),
    }
    factors = " and ".join(f"{f}x" for f in sorted({r["factor"] for r in rows}) if f != 1)
    radii = ", ".join(f"{v:g}" for v in sorted({r.get("radius_m") for r in rows} - {None}))
    changes = (
        (f"at {factors} the plant's substeps", summary(rows, "substeps")),
        (f"with the tyres' radius {radii} m against 0.15 m", summary(rows, "radius")),
    )
    figures = [
        fig(
            f"physical tyres, {what}: largest change {how}",
            round(moves[key], 4),
            unit,
            note=f"over {n} runs (cell, seed, plant)",
        )  # fmt: skip
        for how, moves in changes
        for key, (what, unit) in names.items()
        if key in moves
    ]
    command = "bench/bench_tyre_numerics.py --out docs/figures/tyre-numerics.json"
    record("bench_tyre_numerics", figures, quick=quick, command=command)


def summary(rows, kind: str | None = None) -> dict:
    """The largest change of each figure against the default (factor 1, the config's
    radius); ``kind``: only the changes of the substeps or of the radius."""
    ref = {_key(r): r for r in rows if r["factor"] == 1 and r.get("radius_m") is None}
    out: dict[str, float] = {}
    for r in rows:
        r0 = ref.get(_key(r))
        if r0 is None or r is r0:
            continue
        if kind is not None and kind != ("radius" if r.get("radius_m") is not None else "substeps"):
            continue
        for i, name in enumerate(("std_roll_deg", "std_dgamma_deg", "std_beta_deg")):
            out[name] = max(out.get(name, 0.0), abs(r["std"][i] - r0["std"][i]))
        for name in ("pfc_hs_beta_deg", "hs_std_beta", "ho_po_roll"):
            if r[name] is not None and r0[name] is not None:
                out[name] = max(out.get(name, 0.0), abs(r[name] - r0[name]))
    return out


def _key(r: dict) -> tuple:
    return (r["h_star_m"], r["wheelbase_m"], r["k_kn_m"], r["zeta"], r["seed"], r["plant"])


if __name__ == "__main__":
    main()
