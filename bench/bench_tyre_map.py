"""Where Table 1's shape holds on physical tyres: wheelbase x CM height x stiffness x
damping ratio x seeds x plants.

Each cell is the soergel scenario (`aamr synth --scenario soergel --seed N`; seed 7 is
the bundled sample) simulated with ``[contact] model = "tyres"`` (the unilateral plant,
robot/unilateral.py) at per-wheel stiffness k and heave damping ratio zeta, the damper
c = zeta sqrt(4 k M) / 2 per wheel (roll's and pitch's ratios follow from it), on the
estimated and on the true terrain.

The footprint's fore-aft wheel spacing b (wheels at x = +-b/2, y = +-L/2) is a dimension:
the paper gives the legs' spacing L only, so b is an assumption. The terrain is one world
per seed (its bank calibrated on the default footprint, as `aamr synth` makes it); the
model stage is rerun per footprint (its contacts and planes are the footprint's) and a
synthetic dataset's truth planes are made for it. The body is the paper's uniform box
(L x 0.1 x 0.1 m gives I = diag(8.42, 0.17, 8.42) kg m^2 at 100 kg) lengthened fore-aft
to b (never shorter than 0.1 m): I_y = M (b^2 + c^2) / 12, I_z = M (L^2 + b^2) / 12,
I_x unchanged, c = 0.1 m. The pitch inertia about the contact line is I_y + M h*^2, so
the rule moves it by at most 1 % + 25 % (b = 1 m: 8.4 of 44.4 kg m^2).
The CM height h* (the clearance set point, the legs' standard length d0 = h* with it) is
the other: the paper's 0.60 m by default.

The shape (issue 33's "done when"): the std column within 1 deg / 6 deg / 2 deg of the
paper's 16.0 / 63.8 / 6.1 (roll max, dgamma max, beta min); no controller tipped over;
PFC h&o roll <= 0.70 x P orientation's; PFC h&s beta >= 2.5 x std's and >= 1.6 x P
stability's; PFC h&s |dh| <= 2 cm. The orientation half alone: the roll ratio with
neither orientation controller tipped. Where the shape breaks, each run says why: the
controllers that tipped over (edge: front or rear is a tip in pitch, left or right in
roll; time, l), the first lift-off, the ratios, each controller's largest leg rate.

``--out STEM`` writes a JSON (every run), a CSV (one row per run), the figure of the
share of runs with the shape per cell (a panel per wheelbase) and a Markdown page of the
whole map (STEM.md: the paragraph and the table of every cell); ``--readme FILE`` its
summary (the headline and a table per wheel spacing and CM height, linking STEM.md)
between the tyre-map markers of FILE (docs/control.md); ``--summary FILE`` one paragraph
between the tyre-map-summary markers (README.md). ``--from-json`` renders recorded runs
(no run is made); a single recorded map re-rendered records no figures (they were
recorded when it ran).

Usage: python bench/bench_tyre_map.py [--quick] [--work DIR] [--wheelbase 0.3,0.6,1.0]
       [--cm-height 0.6] [--stiffness 15,35,100] [--zeta 0.1,0.4] [--seeds 7,8,...]
       [--plants estimate,truth] [--truth-seeds 7,8] [--out docs/figures/tyre-map]
       [--speed scenario,1.0] [--a-max unset,2] [--crest scenario,0.6,1.2]
       [--readme docs/control.md] [--summary README.md] [--from-json A.json B.json ...]
       python bench/bench_tyre_map.py --rerun docs/figures/tyre-map.json [--out ...] ...
       (every run of a recorded map run again: what `make bench` does)
"""

from __future__ import annotations

import csv
import json
import math
import re
import sys
import textwrap
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from benchkit import BUNDLED, parser, work_dir  # noqa: E402

from aamr_pipeline.config import AamrConfig, load_named  # noqa: E402
from aamr_pipeline.errors import DataError  # noqa: E402
from aamr_pipeline.ingest.run import run_ingest  # noqa: E402
from aamr_pipeline.model.run import run_model  # noqa: E402
from aamr_pipeline.rundir import RunDir  # noqa: E402
from aamr_pipeline.simulate.run import run_simulate  # noqa: E402
from aamr_pipeline.synth.generate import run_synth  # noqa: E402
from aamr_pipeline.synth.scenarios import SynthOptions  # noqa: E402
from aamr_pipeline.table1 import PAPER  # noqa: E402

WHEELBASE_M = (0.3, 0.6, 1.0)
CM_HEIGHT_M = (0.6,)
STIFFNESS_KN_M = (15, 35, 100)
ZETA = (0.1, 0.4)
SEEDS = (7, 8, 9, 10, 13, 21)
PLANTS = ("estimate", "truth")
MARK = ("<!-- tyre-map -->", "<!-- /tyre-map -->")
# The one-paragraph summary's block (the README's Table 1 section).
MARK_SUMMARY = ("<!-- tyre-map-summary -->", "<!-- /tyre-map-summary -->")
# The std column's tolerance about the paper's (roll max, dgamma max, beta min), deg.
STD_TOL_DEG = (1.0, 6.0, 2.0)
STD_KEYS = ("roll_max_deg", "dgamma_max_deg", "beta_min_deg")
# The paper's bar: its fore-aft length and height (m) give I = diag(8.42, 0.17, 8.42).
BAR_M = 0.1


def body(base, wheelbase_m: float, h_star_m: float) -> dict:
    """The config's robot and footprint for a fore-aft wheel spacing and CM height (a
    dict to validate): wheels at x = +-b/2 on the default footprint's y, the inertia by
    the uniform box rule (the module's docstring), d0 = h*."""
    d = base.model_dump()
    M, L = base.robot.mass_kg, base.robot.width_m
    b = max(float(wheelbase_m), BAR_M)
    ys = sorted({y for _, y in base.footprint.wheels_xy_m}, reverse=True)
    d["footprint"]["wheels_xy_m"] = [[x, y] for x in (b / 2, -b / 2) for y in ys]
    ix = base.robot.inertia_kg_m2[0]
    d["robot"]["inertia_kg_m2"] = [ix, M * (b * b + BAR_M**2) / 12.0, M * (L * L + b * b) / 12.0]
    d["robot"]["h_star_m"] = float(h_star_m)
    d["robot"]["d0_m"] = [float(h_star_m)] * 2
    return d


def tyres_config(
    base, k_n_m: float, zeta: float, wheelbase_m=None, h_star_m=None, a_max=None, radius_m=None
) -> AamrConfig:
    d = base.model_dump() if wheelbase_m is None else body(base, wheelbase_m, h_star_m)
    d["robot"]["a_max_m_s2"] = a_max
    d["contact"] = {"model": "tyres", "path_window_s": base.contact.path_window_s}
    c = zeta * math.sqrt(4.0 * k_n_m * base.robot.mass_kg) / 2.0
    d["tyres"] = {**d["tyres"], "stiffness_n_m": k_n_m, "damping_n_s_m": c}
    if radius_m is not None:  # the tyres' unloaded radius (the patch follows from it)
        d["tyres"]["unloaded_radius_m"] = float(radius_m)
    return AamrConfig.model_validate(d)


def _has_model(run: Path) -> bool:
    """Whether ``run`` holds a complete, checked model stage (made by an earlier call)."""
    try:
        RunDir(run).verified("model")
    except (DataError, OSError):
        return False
    return True


def _default_spacing(base) -> float:
    xs = [x for x, _ in base.footprint.wheels_xy_m]
    return max(xs) - min(xs)


def prepared(
    tmp: Path,
    seed: int,
    base,
    wheelbase_m: float,
    truth: bool,
    speed: float | None = None,
    crest: float | None = None,
) -> Path:
    """The run directory (ingest and model done) of one seed's world measured with the
    footprint of fore-aft spacing ``wheelbase_m``; ``truth``: with a dataset whose truth
    planes are that footprint's (else the default footprint's dataset: its sensors'
    records are the same, its truth is not this footprint's and must not be simulated).
    ``speed``: the lane driven at this mean speed (m/s; None: the scenario's); ``crest``:
    the bank's crest rounded over this length (m; None: the scenario's 0.3 m)."""
    cfg = AamrConfig.model_validate(body(base, wheelbase_m, base.robot.h_star_m))
    default = abs(wheelbase_m - _default_spacing(base)) < 1e-9
    v = ("" if speed is None else f"-v{speed:g}") + ("" if crest is None else f"-c{crest:g}")
    run = tmp / f"seed{seed}-b{wheelbase_m:g}{v}" / "run"
    if _has_model(run):
        return run
    dataset = BUNDLED
    if seed != 7 or (truth and not default) or speed is not None or crest is not None:
        own = truth and not default
        name = f"seed{seed}-b{wheelbase_m:g}" if own else f"seed{seed}-b-default"
        dataset = tmp / f"{name}{v}" / "ds"
        if not (dataset / "dataset.toml").is_file():
            opts = SynthOptions(scenario="soergel", seed=seed, speed_m_s=speed, bank_crest_m=crest)
            run_synth(dataset, opts, load_named("laurel"), cfg if own else base, force=True,
                      world_footprint=base.footprint)  # fmt: skip
    run_ingest(dataset, run, cfg)
    run_model(run, cfg)
    return run


def judge(s: dict, u_max: float) -> dict:
    """The shape's tests on a summary's controllers, and why it breaks."""
    tipped = {n: c["tip_over"] for n, c in s.items() if c.get("tipped_over")}
    ho = s["pfc-orientation"]["roll_max_deg"] / s["p-orientation"]["roll_max_deg"]
    orient = ho <= 0.70 and not ({"pfc-orientation", "p-orientation"} & set(tipped))
    b = {n: s[n]["beta_min_deg"] for n in ("std", "p-stability", "pfc-stability")}
    hs_std = b["pfc-stability"] / b["std"] if b["std"] > 0 else None
    hs_ps = b["pfc-stability"] / b["p-stability"] if b["p-stability"] > 0 else None
    dh = s["pfc-stability"]["dh_max_m"]
    std = [s["std"][k] for k in STD_KEYS]
    std_off = [v - PAPER["std"][k] for v, k in zip(std, STD_KEYS, strict=True)]
    std_ok = "std" not in tipped and all(
        abs(o) <= t for o, t in zip(std_off, STD_TOL_DEG, strict=True)
    )
    parts = {
        "std": std_ok,
        "no_tip": not tipped,
        "ho": orient,
        "hs_std": hs_std is not None and hs_std >= 2.5,
        "hs_ps": hs_ps is not None and hs_ps >= 1.6,
        "dh": dh <= 0.02 + 1e-9,
    }
    full = all(parts.values())
    why = []
    if tipped:
        axes = {"pitch" if e["edge"] in ("front", "rear") else "roll" for e in tipped.values()}
        why.append(f"tipped in {'/'.join(sorted(axes))}: "
                   + ", ".join(f"{n} ({e['edge']})" for n, e in tipped.items()))  # fmt: skip
    why += [k for k, ok in parts.items() if not ok and k != "no_tip"]
    lift = [c["lift_off"] for c in s.values() if c.get("lift_off")]
    rate = {n: c["u_max_abs_m_s"] for n, c in s.items()}
    return {
        "shape": bool(full),
        "orientation_half": bool(orient),
        "parts": parts,
        "ho_po_roll": ho,
        "hs_std_beta": hs_std,
        "hs_ps_beta": hs_ps,
        "std": std,
        "std_off_deg": std_off,
        "pfc_hs_beta_deg": b["pfc-stability"],
        "pfc_hs_dh_m": dh,
        "tipped": {n: e for n, e in tipped.items()},
        "first_lift_off": min(lift, key=lambda e: e["t_s"]) if lift else None,
        "lifted_s": {n: c.get("lifted_s", 0.0) for n, c in s.items()},
        "u_max_abs_m_s": rate,
        "rate_saturated": sorted(n for n, v in rate.items() if v >= u_max * (1 - 1e-6)),
        "why": "; ".join(why) or None,
    }


def figure(rows, bs, ks, zs, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(2, len(bs), figsize=(3.2 * len(bs) + 1.2, 5.6), squeeze=False,
                             sharex=True, sharey=True)  # fmt: skip
    for col, wb in enumerate(bs):
        for row, (key, title) in enumerate((("shape", "whole shape"),
                                            ("orientation_half", "orientation half"))):  # fmt: skip
            ax = axes[row, col]
            share = np.full((len(zs), len(ks)), np.nan)
            for i, z in enumerate(zs):
                for j, k in enumerate(ks):
                    cell = [r[key] for r in rows if (r["wheelbase_m"], r["k_kn_m"], r["zeta"])
                            == (wb, k, z)]  # fmt: skip
                    if cell:
                        share[i, j] = np.mean(cell)
            im = ax.imshow(share, vmin=0, vmax=1, cmap="viridis", origin="lower", aspect="auto")
            for i in range(len(zs)):
                for j in range(len(ks)):
                    if np.isfinite(share[i, j]):
                        ax.text(j, i, f"{share[i, j]:.2f}", ha="center", va="center",
                                color="w" if share[i, j] < 0.5 else "k", fontsize=8)  # fmt: skip
            ax.set_xticks(range(len(ks)), [f"{k:g}" for k in ks])
            ax.set_yticks(range(len(zs)), [f"{z:g}" for z in zs])
            ax.set_title(f"wheelbase {wb:g} m: {title}", fontsize=9)
            if row == 1:
                ax.set_xlabel("tyre stiffness per wheel [kN/m]")
            if col == 0:
                ax.set_ylabel("heave damping ratio")
    fig.colorbar(im, ax=axes, label="share of runs (seeds × plants × CM heights)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _median(v):
    v = sorted(x for x in v if x is not None)
    return v[len(v) // 2] if v else float("nan")


def paragraph(rows, grid: dict) -> str:
    """The tyre-map paragraph (the map's page, STEM.md), from the runs (``grid``: the
    dimensions run)."""
    n = len(rows)
    shape = [r for r in rows if r["shape"]]
    orient = sum(r["orientation_half"] for r in rows)
    where = sorted({(r["wheelbase_m"], r["h_star_m"], r["k_kn_m"], r["zeta"]) for r in shape})
    cells = ", ".join(f"b {b:g} m h* {h:g} m {k:g} kN/m ζ {z:g}" for b, h, k, z in where)
    g = grid
    out = [
        f'On physical tyres (`[contact] model = "tyres"`, the body on wheels that lift; '
        f"`python bench/bench_tyre_map.py`, fore-aft wheel spacing b "
        f"{', '.join(f'{v:g}' for v in g['wheelbase_m'])} m × CM height "
        f"{', '.join(f'{v:g}' for v in g['h_star_m'])} m × "
        f"{', '.join(f'{v:g}' for v in g['stiffness_kn_m'])} kN/m × heave damping ratio "
        f"{', '.join(f'{v:g}' for v in g['zeta'])} × "
        + _dims(g)
        + f"seeds {', '.join(map(str, g['seeds']))} "
        + (
            f"(truth plant on seeds {', '.join(map(str, g['truth_seeds']))})"
            if "truth" in g["plants"]
            else "(estimated terrain only)"
        )  # fmt: skip
        + f", {n} runs) the whole shape holds in {len(shape)} of {n} runs"
        f"{f' ({cells})' if cells else ''} and the orientation half in {orient} of {n}."
    ]
    for wb in g["wheelbase_m"]:
        for hs in g["h_star_m"]:
            rs = [r for r in rows if r["wheelbase_m"] == wb and r["h_star_m"] == hs]
            if not rs:
                continue
            edges: dict[str, int] = {}
            for r in rs:
                for e in r["tipped"].values():
                    edges[e["edge"]] = edges.get(e["edge"], 0) + 1
            tipped = sum(bool(r["tipped"]) for r in rs)

            def med(key, rs=rs):
                return _median([r[key] for r in rs])

            pitch_tip = math.degrees(math.atan(wb / 2 / hs))
            fails = {k: sum(not r["parts"][k] for r in rs) for k in rs[0]["parts"]}
            std_off = [_median([r["std_off_deg"][i] for r in rs if "std" not in r["tipped"]])
                       for i in range(3)]  # fmt: skip
            edge_text = ", ".join(
                f"{v} {k}" for k, v in sorted(edges.items(), key=lambda kv: -kv[1])
            )
            out.append(
                f"b = {wb:g} m, h* = {hs:g} m (static pitch tip angle atan(b/2 / h*) = "
                f"{pitch_tip:.0f}°): shape in {sum(r['shape'] for r in rs)} of {len(rs)}; a "
                f"controller tips over in {tipped} (by edge: {edge_text or 'none'}); each part "
                f"fails in: std column {fails['std']} (median off the paper by "
                f"{std_off[0]:+.1f}° / {std_off[1]:+.1f}° / {std_off[2]:+.1f}°; medians of the "
                f"defined values), h&o "
                f"{fails['ho']} (median ratio {_median([r['ho_po_roll'] for r in rs]):.2f}), "
                f"h&s/std {fails['hs_std']} (median {med('hs_std_beta'):.2f}), "
                f"h&s/P-s {fails['hs_ps']} (median {med('hs_ps_beta'):.2f}), "
                f"|Δh| {fails['dh']}."
            )
    return " ".join(out)


def summary_paragraph(rows) -> str:
    """Where the shape holds, in one paragraph: the runs, the cells with the whole shape,
    the paper's footprint's tip-overs, and what fails on the longer ones."""
    n = len(rows)
    shape = [r for r in rows if r["shape"]]
    where = sorted({(r["wheelbase_m"], r["h_star_m"], r["k_kn_m"], r["zeta"]) for r in shape})
    cells = "; ".join(f"b {b:g} m, h* {h:g} m, {k:g} kN/m, ζ {z:g}" for b, h, k, z in where)
    short = [r for r in rows if r["wheelbase_m"] == min(x["wheelbase_m"] for x in rows)]
    rest = [r for r in rows if r not in short]
    out = (
        f'On physical tyres (`[contact] model = "tyres"`) Table 1\'s whole shape holds in '
        f"{len(shape)} of {n} runs of `bench/bench_tyre_map.py`"
        f"{f' ({cells})' if cells else ''}, its orientation half (PFC h&o ≤ 0.70 × P-o roll) "
        f"in {sum(r['orientation_half'] for r in rows)}. On the paper's footprint "
        f"(b = {short[0]['wheelbase_m']:g} m) a controller tips over in "
        f"{sum(bool(r['tipped']) for r in short)} of {len(short)} runs."
    )
    if rest:
        ok = [r for r in rest if "std" not in r["tipped"]]
        off = [_median([r["std_off_deg"][i] for r in ok]) for i in range(3)]
        beta = sorted(r["std"][2] for r in ok)
        p10, p90 = beta[len(beta) // 10], beta[(9 * len(beta)) // 10]
        out += (
            f" On the longer footprints the std column misses the paper's in "
            f"{sum(not r['parts']['std'] for r in rest)} of {len(rest)} (roll, dγ and β off "
            f"by {off[0]:+.1f}°, {off[1]:+.1f}° and {off[2]:+.1f}° at the median, β from "
            f"{p10:.1f}° to {p90:.1f}° between the 10th and 90th percentiles against 6.1°), and "
            f"PFC h&s's β is 2.5 × std's in {sum(r['parts']['hs_std'] for r in rest)}."
        )
    return out + " The map, its dimensions and why each cell fails: docs/control.md."


def cell_table(rows) -> str:
    """A Markdown table per CM height x wheel spacing x damping ratio (over stiffnesses,
    seeds and plants): runs, with the shape, with the std column, with a tip-over; the
    std column's medians; the PFC's two ratios' medians."""
    out = [
        "| h* (m) | b (m) | heave ζ | speed (m/s) | legs' a_max (m/s²) | crest (m) | runs "
        "| shape | std column | tipped | std roll / dγ / β (median, °) | h&s / std β "
        "| h&o / P-o roll |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    cells = sorted({_key(r) for r in rows}, key=lambda c: tuple(-1 if v is None else v for v in c))
    for h, b, z, v, a, c in cells:
        rs = [r for r in rows if _key(r) == (h, b, z, v, a, c)]
        std = [_median([r["std"][i] if r["std"] else None for r in rs]) for i in range(3)]
        out.append(
            f"| {h:g} | {b:g} | {z:g} | {'scenario' if v is None else f'{v:g}'} "
            f"| {'unset' if a is None else f'{a:g}'} | {'scenario' if c is None else f'{c:g}'} "
            f"| {len(rs)} | {sum(r['shape'] for r in rs)} "
            f"| {sum(r['parts']['std'] for r in rs)} | {sum(not r['parts']['no_tip'] for r in rs)} "
            f"| {std[0]:.1f} / {std[1]:.1f} / {std[2]:.1f} "
            f"| {_cell(_median([_finite(r['hs_std_beta']) for r in rs]))} "
            f"| {_cell(_median([_finite(r['ho_po_roll']) for r in rs]))} |"
        )
    return "\n".join(out)


def _dims(g: dict) -> str:
    """The speed's and the legs' limit's values where the map varies them."""
    speed = [v for v in g.get("speed_m_s", [None]) if v is not None]
    a_max = [v for v in g.get("a_max_m_s2", [None]) if v is not None]
    out = ""
    if speed:
        out += f"mean speed the scenario's, {', '.join(f'{v:g}' for v in speed)} m/s × "
    if a_max:
        out += f"legs' acceleration limit unset, {', '.join(f'{v:g}' for v in a_max)} m/s² × "
    crest = [v for v in g.get("crest_m", [None]) if v is not None]
    if crest:
        out += f"the bank's crest the scenario's 0.3, {', '.join(f'{v:g}' for v in crest)} m × "
    return out


def _key(r: dict) -> tuple:
    """A run's cell of the table: CM height, spacing, damping ratio, speed, legs' limit,
    the bank's crest."""
    return (
        r["h_star_m"],
        r["wheelbase_m"],
        r["zeta"],
        r.get("speed_m_s"),
        r.get("a_max_m_s2"),
        r.get("crest_m"),
    )


def _cell(v: float) -> str:
    return f"{v:.2f}" if math.isfinite(v) else "–"  # no run had the ratio defined


def _finite(v):
    return v if v is not None and math.isfinite(v) else None


def write_csv(rows, path: Path) -> None:
    keys = ("seed", "plant", "wheelbase_m", "h_star_m", "k_kn_m", "zeta", "shape",
            "orientation_half", "ho_po_roll", "hs_std_beta", "hs_ps_beta", "pfc_hs_beta_deg",
            "pfc_hs_dh_m", "why")  # fmt: skip
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(keys)
        for r in rows:
            w.writerow([r[x] for x in keys])


def footprint_table(rows, grid: dict) -> str:
    """A Markdown table per wheel spacing x CM height (over every other dimension): runs,
    with the whole shape, with its orientation half, with a tip-over, with the std column
    within its tolerance; the std column's medians; PFC h&s / std's median."""
    out = [
        "| b (m) | h* (m) | pitch tip angle | runs | shape | orientation half | tipped "
        "| std column | std roll / dγ / β (median, °) | h&s / std β (median) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for wb in grid["wheelbase_m"]:
        for hs in grid["h_star_m"]:
            rs = [r for r in rows if r["wheelbase_m"] == wb and r["h_star_m"] == hs]
            if not rs:
                continue
            std = [_median([r["std"][i] if r["std"] else None for r in rs]) for i in range(3)]
            out.append(
                f"| {wb:g} | {hs:g} | {math.degrees(math.atan(wb / 2 / hs)):.0f}° | {len(rs)} "
                f"| {sum(r['shape'] for r in rs)} | {sum(r['orientation_half'] for r in rs)} "
                f"| {sum(not r['parts']['no_tip'] for r in rs)} "
                f"| {sum(r['parts']['std'] for r in rs)} "
                f"| {std[0]:.1f} / {std[1]:.1f} / {std[2]:.1f} "
                f"| {_cell(_median([_finite(r['hs_std_beta']) for r in rs]))} |"
            )
    return "\n".join(out)


def write_readme(path: Path, rows, grid: dict, page: Path | None) -> None:
    """The map's summary between the tyre-map markers of ``path``: where the whole shape
    and its orientation half hold, the table per wheel spacing and CM height, and a link
    to the map's page ``page`` (STEM.md) when one is written."""
    import os

    n = len(rows)
    where = sorted({(r["wheelbase_m"], r["h_star_m"], r["k_kn_m"], r["zeta"]) for r in rows
                    if r["shape"]})  # fmt: skip
    cells = "; ".join(f"b {b:g} m, h* {h:g} m, {k:g} kN/m, ζ {z:g}" for b, h, k, z in where)
    head = (
        f"Of {n} runs the whole shape holds in {sum(r['shape'] for r in rows)}"
        f"{f' ({cells})' if cells else ''}, its orientation half in "
        f"{sum(r['orientation_half'] for r in rows)}; per wheel spacing and CM height:"
    )
    body = textwrap.fill(head, width=116, break_on_hyphens=False)
    body += "\n\n" + footprint_table(rows, grid)
    if page is not None:
        link = Path(os.path.relpath(page.resolve(), path.resolve().parent)).as_posix()
        body += f"\n\nEvery cell of the map and why each part of the shape fails: [{link}]({link})."
    fill_block(path, MARK, body)


def write_page(path: Path, text: str, rows) -> None:
    """The whole map as a Markdown page: the paragraph (wrapped) and the table of cells."""
    path.write_text(
        "# Where Table 1's shape holds on physical tyres: every cell\n\n"
        "<!-- Written by bench/bench_tyre_map.py (--out) from its runs: do not edit by hand. "
        "-->\n\n" + textwrap.fill(text, width=88, break_on_hyphens=False) + "\n\n"
        "Per CM height, wheel spacing b, heave damping ratio, speed, legs' acceleration limit "
        "and crest (over the stiffnesses, seeds and plants): the runs, those with the whole "
        "shape, with the std column within its tolerance and with a tip-over, the std "
        "column's medians and the PFC's two ratios' medians.\n\n" + cell_table(rows) + "\n"
    )


def fill_block(path: Path, mark: tuple[str, str], body: str) -> None:
    """``body`` between ``mark``'s two markers in ``path``."""
    src = path.read_text()
    pat = re.compile(re.escape(mark[0]) + ".*?" + re.escape(mark[1]), re.S)
    if not pat.search(src):
        raise SystemExit(f"{path}: no {mark[0]} ... {mark[1]} block to fill")
    path.write_text(pat.sub(lambda _: f"{mark[0]}\n{body}\n{mark[1]}", src))


def write_summary(path: Path, rows) -> None:
    """The one-paragraph summary (wrapped at 120) between the summary markers of ``path``."""
    fill_block(path, MARK_SUMMARY, textwrap.fill(summary_paragraph(rows), width=120))


def rerun_map(recorded: dict, work: Path | None, quick: bool) -> list[dict]:
    """The runs of a recorded map (its JSON) run again, each on its recorded lane (seed,
    spacing, speed, crest) and configuration (CM height, stiffness, damping ratio, legs'
    limit, plant). ``quick``: two of its runs on the bundled sample's lane, on the quick
    window."""
    base, ccfg = load_named("aamr"), load_named("controllers")
    runs, window = recorded["runs"], None
    if quick:
        b0 = _default_spacing(base)
        runs = [r for r in runs if r["seed"] == 7 and r["plant"] == "estimate"
                and abs(r["wheelbase_m"] - b0) < 1e-9 and r.get("speed_m_s") is None
                and r.get("crest_m") is None][:2]  # fmt: skip
        window = (9.0, 11.5)

    def lane(r: dict) -> tuple:
        return (r["wheelbase_m"], r["seed"], r.get("speed_m_s"), r.get("crest_m"))

    truth = {lane(r) for r in runs if r["plant"] == "truth"}
    rows = []
    with work_dir(work) as tmp:
        for key in sorted(
            {lane(r) for r in runs}, key=lambda k: [-1 if v is None else v for v in k]
        ):
            wb, seed, v, c = key
            run = prepared(tmp, seed, base, wb, key in truth, v, c)
            for r0 in (r for r in runs if lane(r) == key):
                h, k, z, a = r0["h_star_m"], r0["k_kn_m"], r0["zeta"], r0.get("a_max_m_s2")
                cfg = tyres_config(base, 1000.0 * k, z, wb, h, a)
                t0 = time.perf_counter()
                s = run_simulate(run, cfg, ccfg, plant=r0["plant"], window=window)
                r = {"seed": seed, "plant": r0["plant"], "wheelbase_m": wb, "h_star_m": h,
                     "k_kn_m": k, "zeta": z, "speed_m_s": v, "a_max_m_s2": a,
                     "crest_m": c}  # fmt: skip
                r.update(judge(s.controllers, cfg.robot.u_max_m_s))
                r["seconds"] = time.perf_counter() - t0
                rows.append(r)
                print(json.dumps({x: r[x] for x in ("seed", "plant", "wheelbase_m", "shape")}))
    return rows


def write_map(rows: list[dict], grid: dict, args, recorded: bool = True) -> None:
    """The map's files (``--out``), its blocks (``--readme``, ``--summary``) and, when
    ``recorded``, its figures in bench/results."""
    text = paragraph(rows, grid)
    print(text)
    page = None
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        rec = {"grid": grid, "runs": rows, "paragraph": text}
        args.out.with_suffix(".json").write_text(json.dumps(rec, indent=1))
        write_csv(rows, args.out.with_suffix(".csv"))
        figure(rows, grid["wheelbase_m"], grid["stiffness_kn_m"], grid["zeta"],
               args.out.with_suffix(".png"))  # fmt: skip
        page = args.out.with_suffix(".md")
        write_page(page, text, rows)
    if args.readme is not None:
        write_readme(args.readme, rows, grid, page)
    if args.summary is not None:
        write_summary(args.summary, rows)
    if recorded:
        record_map(rows, args.quick)


def merged(recs: list[dict]) -> dict:
    """Recorded maps as one: their runs, each dimension's values the union of theirs (in
    first-seen order; a map that did not vary a dimension ran it at None, its default)."""
    grid: dict[str, list] = {}
    for rec in recs:
        for key, values in rec["grid"].items():
            seen = grid.setdefault(key, [])
            seen += [v for v in values if v not in seen]
    for key in ("speed_m_s", "a_max_m_s2", "crest_m"):
        if any(key not in rec["grid"] for rec in recs) and None not in grid.setdefault(key, []):
            grid[key].insert(0, None)
    return {"grid": grid, "runs": [r for rec in recs for r in rec["runs"]]}


def record_map(rows, quick: bool) -> None:
    """The map's two headline figures in bench/results (docs/performance.md)."""
    from benchkit import record

    unit = f"of {len(rows)} runs"
    shape = sum(bool(r["shape"]) for r in rows)
    half = sum(bool(r["orientation_half"]) for r in rows)
    figures = [
        {"what": "tyre map: runs where Table 1's whole shape holds", "value": shape, "unit": unit},
        {"what": "tyre map: runs where its orientation half holds", "value": half, "unit": unit},
    ]
    command = (
        "bench/bench_tyre_map.py --out docs/figures/tyre-map --readme docs/control.md "
        "--summary README.md"
    )
    record("bench_tyre_map", figures, quick=quick, command=command)


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",")]


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--wheelbase", default=",".join(map(str, WHEELBASE_M)))
    ap.add_argument("--cm-height", default=",".join(map(str, CM_HEIGHT_M)))
    ap.add_argument("--stiffness", default=",".join(map(str, STIFFNESS_KN_M)))
    ap.add_argument("--zeta", default=",".join(map(str, ZETA)))
    ap.add_argument("--seeds", default=",".join(map(str, SEEDS)))
    ap.add_argument("--plants", default=",".join(PLANTS))
    ap.add_argument("--speed", default="scenario", help="mean speeds, m/s ('scenario': its own)")
    ap.add_argument("--a-max", default="unset", help="legs' acceleration limits, m/s^2 or unset")
    ap.add_argument("--crest", default="scenario", help="the bank's crest, m ('scenario': 0.3)")
    ap.add_argument("--truth-seeds", default=None, help="seeds of the truth plant (default all)")
    ap.add_argument("--out", type=Path, default=None, help="stem of the .json/.csv/.png")
    ap.add_argument("--readme", type=Path, default=None, help="fill its tyre-map block")
    ap.add_argument("--summary", type=Path, default=None,
                    help="fill its tyre-map-summary block (one paragraph)")  # fmt: skip
    ap.add_argument("--from-json", type=Path, nargs="+", default=None,
                    help="the figure and paragraphs of recorded JSONs, merged")  # fmt: skip
    ap.add_argument("--rerun", type=Path, default=None,
                    help="run again every run of a recorded map (its JSON)")  # fmt: skip
    args = ap.parse_args()
    if args.from_json is not None:
        rec = merged([json.loads(p.read_text()) for p in args.from_json])
        write_map(rec["runs"], rec["grid"], args, recorded=len(args.from_json) > 1)
        return
    if args.rerun is not None:
        rec = json.loads(args.rerun.read_text())
        rows = rerun_map(rec, args.work, args.quick)
        if args.quick:  # a check of the code path: the recorded map stays as it is
            print(paragraph(rows, rec["grid"]))
            return
        write_map(rows, rec["grid"], args)
        return
    bs, hs = _floats(args.wheelbase), _floats(args.cm_height)
    ks, zs = _floats(args.stiffness), _floats(args.zeta)
    seeds = [int(v) for v in args.seeds.split(",")]
    speeds = [None if v == "scenario" else float(v) for v in args.speed.split(",")]
    a_maxes = [None if v == "unset" else float(v) for v in args.a_max.split(",")]
    crests = [None if v == "scenario" else float(v) for v in args.crest.split(",")]
    plants = args.plants.split(",")
    truth_seeds = (
        seeds if args.truth_seeds is None else [int(v) for v in args.truth_seeds.split(",")]
    )
    window = None
    base, ccfg = load_named("aamr"), load_named("controllers")
    if args.quick:
        bs, hs, ks, zs, seeds, window = (
            [_default_spacing(base)],
            hs[:1],
            ks[:1],
            zs[-1:],
            [7],
            (9.0, 11.5),
        )
        truth_seeds = [7]
    rows = []
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.with_suffix(".jsonl").unlink(missing_ok=True)
    configs = [(h, k, z, a) for h in hs for k in ks for z in zs for a in a_maxes]
    with work_dir(args.work) as tmp:
        lanes = ((wb, seed, v, c) for wb in bs for seed in seeds for v in speeds for c in crests)
        for wb, seed, v, c in lanes:
            truth = "truth" in plants and seed in truth_seeds
            run = prepared(tmp, seed, base, wb, truth, v, c)
            for h, k, z, a in configs:
                cfg = tyres_config(base, 1000.0 * k, z, wb, h, a)
                for plant in plants:
                    if plant == "truth" and seed not in truth_seeds:
                        continue
                    t0 = time.perf_counter()
                    s = run_simulate(run, cfg, ccfg, plant=plant, window=window)
                    r = {"seed": seed, "plant": plant, "wheelbase_m": wb, "h_star_m": h,
                         "k_kn_m": k, "zeta": z, "speed_m_s": v, "a_max_m_s2": a,
                         "crest_m": c}  # fmt: skip
                    r.update(judge(s.controllers, cfg.robot.u_max_m_s))
                    r["seconds"] = time.perf_counter() - t0
                    rows.append(r)
                    show = ("seed", "plant", "wheelbase_m", "h_star_m", "k_kn_m", "zeta",
                            "speed_m_s", "a_max_m_s2", "crest_m", "shape", "why")  # fmt: skip
                    print(json.dumps({x: r[x] for x in show}), flush=True)
                    if args.out is not None:  # every run as it ends
                        with args.out.with_suffix(".jsonl").open("a") as f:
                            f.write(json.dumps(r) + "\n")
    grid = {"wheelbase_m": bs, "h_star_m": hs, "stiffness_kn_m": ks, "zeta": zs,
            "speed_m_s": speeds, "a_max_m_s2": a_maxes, "crest_m": crests,
            "seeds": seeds, "plants": plants, "truth_seeds": truth_seeds}  # fmt: skip
    write_map(rows, grid, args)


if __name__ == "__main__":
    main()
