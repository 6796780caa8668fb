"""How close the controllers come to the best stability any controller could reach on the
bundled sample (aamr_pipeline.simulate.ceiling): the ceiling on beta_min for clearance
bands of 1, 2 and 5 cm, with the assumed leg stroke and a longer one, for the model's
estimate and for the true terrain; each controller's beta_min beside it (the simulator
and the ceiling share one model, robot.contact with quasi-static legs), and what that
model leaves out: the legs' own speed terms (2 n' h_R' in the CM's acceleration, rho' in
the body's rotation), measured on the simulated runs.

--doc PATH: the two tables (the ceilings; each controller beside them) also written
between the markers ``<!-- bench_stability_ceiling: begin -->`` and ``<!--
bench_stability_ceiling: end -->`` of PATH, docs/control.md (not under --quick, nor with
a speed).

--quick: a 2.5 m window, the assumed stroke and |dh| <= 2 cm only.

Usage: python bench/bench_stability_ceiling.py [SPEED_M_S] [--quick] [--work DIR] [--doc PATH]
(with a speed, the bundled lane is generated again at that speed, same seed)
"""

from __future__ import annotations

import time

import numpy as np
import pandas as pd
from benchkit import (
    QUICK_WINDOW,
    add_doc_option,
    fig,
    parser,
    prepared,
    record,
    synth,
    work_dir,
    write_block,
)

from aamr_pipeline.along import terrain_along
from aamr_pipeline.config import load_named
from aamr_pipeline.rundir import RunDir
from aamr_pipeline.simulate.ceiling import predicted_beta, stability_ceiling
from aamr_pipeline.simulate.run import Options, load_terrain, run_simulate


def legs_speed_effect(terrain: dict, T: float, cfg, g: pd.DataFrame) -> np.ndarray:
    """beta with the legs' speed terms minus beta without them, per step: the CM's
    acceleration gains 2 n' h_R' (n' = omega x n), the body's rate gains rho' about its x
    axis (and omega_dot the rate of that axis turning with omega); u is constant within a
    step, so d'' = 0 there."""
    from aamr_pipeline.robot.model import (
        clearance,
        motion_wrench,
        relative_roll,
        robot_motion,
        terrain_motion,
        tipover_angles,
    )

    L, r = cfg.robot.width_m, cfg.robot
    keys = ("x", "y", "yaw", "h", "roll", "pitch")
    body = terrain_motion(*(terrain[k] for k in keys), T, r.inertia_kg_m2, cfg.contact)["body"]
    d1, d2 = g.d1.to_numpy(), g.d2.to_numpy()
    u1, u2 = g.u1.to_numpy(), g.u2.to_numpy()
    p, R, a, om, omd = robot_motion(body, d1, d2, L)
    base = tipover_angles(*motion_wrench(R, a, om, omd, r.mass_kg, r.inertia_kg_m2), d1, d2, L)[3]
    eps = 1e-6
    hd = (clearance(d1 + eps * u1, d2 + eps * u2, L) - clearance(d1, d2, L)) / eps
    rhod = (relative_roll(d1 + eps * u1, d2 + eps * u2, L) - relative_roll(d1, d2, L)) / eps
    n = body["n"]
    a2 = a + 2.0 * np.cross(om, n) * hd[:, None]
    ex = R[:, :, 0]
    om2 = om + ex * rhod[:, None]
    omd2 = omd + np.cross(om, ex) * rhod[:, None]
    full = tipover_angles(*motion_wrench(R, a2, om2, omd2, r.mass_kg, r.inertia_kg_m2), d1, d2, L)
    return full[3] - base


def tables(ceilings: dict, controllers: dict, bounds, plants) -> str:
    """The doc's two tables: the ceiling per plant and stroke for each clearance bound
    (the half lattice's in brackets), with 3 x std's and PFC h&s's beta; each
    controller's beta min and |dh| per plant and the legs' speed terms' effect on its
    beta (median and largest over the steps)."""
    head = " | ".join(f"ceiling, \\|Δh\\| ≤ {100 * dh:g} cm" for dh in bounds)
    out = [
        f"| plant | stroke [m] | {head} | bottleneck l [m] | 3 × std β | PFC h&s β (Δh) |",
        "|---|---|" + "---|" * len(bounds) + "---|---|---|",
    ]
    for (plant, stroke), c in ceilings.items():
        o = controllers[plant]
        hs = o["pfc-stability"]
        cells = " | ".join(f"{c[dh][0]:.2f}° ({c[dh][1]:.2f}°)" for dh in bounds)
        dh = 0.02 if 0.02 in c else bounds[0]
        out.append(
            f"| {plant} | [{stroke[0]:.2f}, {stroke[1]:.2f}] | {cells} | {c[dh][2]:.2f} "
            f"| {3 * o['std']['beta_min_deg']:.2f}° "
            f"| {hs['beta_min_deg']:.2f}° ({100 * hs['dh_max_m']:.2f} cm) |"
        )
    out += [
        "",
        "| controller | "
        + " | ".join(f"{p}: β min (\\|Δh\\| [cm]) | {p}: legs' speed terms on β" for p in plants)
        + " |",
        "|---|" + "---|---|" * len(plants),
    ]
    for name in controllers[plants[0]]:
        cells = []
        for p in plants:
            s = controllers[p][name]
            med, top = s["legs_speed_deg"]
            cells.append(
                f"{s['beta_min_deg']:.2f}° ({100 * s['dh_max_m']:.2f}) "
                f"| median {med:.3f}°, max {top:.2f}°"
            )
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("speed", nargs="?", type=float, help="generate the lane again at this speed")
    add_doc_option(ap, "docs/control.md")
    args = ap.parse_args()
    cfg, ccfg = load_named("aamr"), load_named("controllers")
    T = cfg.simulation.step_s
    window = QUICK_WINDOW if args.quick else None
    strokes = [(cfg.robot.stroke_min_m, cfg.robot.stroke_max_m)] + (
        [] if args.quick else [(0.2, 1.1)]
    )
    bounds = (0.02,) if args.quick else (0.01, 0.02, 0.05)
    with work_dir(args.work) as tmp:
        dataset = None
        if args.speed is not None:
            dataset = synth(tmp / "ds", scenario="soergel", seed=7, speed_m_s=args.speed)
        run = prepared(tmp / "run", cfg, dataset, quick=args.quick)
        rd = RunDir(run)
        figures = []
        plants = ("estimate", "truth")
        ceilings: dict = {}
        controllers: dict = {}
        for plant in plants:
            out = run_simulate(run, cfg, ccfg, plant=plant, window=window).controllers
            controllers[plant] = {n: dict(s) for n, s in out.items()}
            # The plant's terrain as the simulator rode it (enveloped by the tyres).
            chosen = load_terrain(rd, cfg, Options.checked(plant=plant, window=window))
            ts = rd.read_table("simulate/timeseries.parquet")
            t = ts[ts.controller == "std"].t.to_numpy()
            terrain = terrain_along(t, chosen.traj, chosen.plant)
            print(f"plant: {plant}")
            for name, s in out.items():
                g = ts[ts.controller == name]
                d1, d2 = g.d1.to_numpy(), g.d2.to_numpy()
                pred = predicted_beta(terrain, T, cfg.robot, cfg.contact, d1, d2)
                legs = np.degrees(np.abs(legs_speed_effect(terrain, T, cfg, g)))
                controllers[plant][name]["legs_speed_deg"] = (
                    float(np.median(legs)),
                    float(legs.max()),
                )
                print(
                    f"  {name:<16} beta min {s['beta_min_deg']:6.2f} deg, dh "
                    f"{s['dh_max_m'] * 100:5.2f} cm; the ceiling's model "
                    f"{np.degrees(pred.min()):6.2f}; the legs' speed terms move beta by "
                    f"median {np.median(legs):.3f}, max {legs.max():.3f} deg"
                )
            print(f"  3 x std = {3 * out['std']['beta_min_deg']:.2f} deg")
            hs = out["pfc-stability"]["beta_min_deg"]
            for stroke in strokes:
                robot = cfg.robot.model_copy(
                    update={"stroke_min_m": stroke[0], "stroke_max_m": stroke[1]}
                )
                for dh in bounds:
                    t0 = time.perf_counter()
                    c = stability_ceiling(terrain, T, robot, cfg.contact, dh)
                    el = time.perf_counter() - t0
                    fine = stability_ceiling(terrain, T, robot, cfg.contact, dh, cells_per_step=2)
                    print(
                        f"  stroke [{stroke[0]:.2f}, {stroke[1]:.2f}] m, |dh| <= {dh * 100:.0f} cm:"
                        f" ceiling {np.degrees(c['beta_min_rad']):6.2f} deg at l = "
                        f"{terrain['l'][c['k']]:.2f} m ({el:.2f} s; half lattice "
                        f"{np.degrees(fine['beta_min_rad']):6.2f})"
                    )
                    ceiling = float(np.degrees(c["beta_min_rad"]))
                    ceilings.setdefault((plant, stroke), {})[dh] = (
                        ceiling,
                        float(np.degrees(fine["beta_min_rad"])),
                        float(terrain["l"][c["k"]]),
                    )
                    what = (
                        f"stability ceiling, {plant}, stroke [{stroke[0]:.2f}, {stroke[1]:.2f}] m,"
                        f" dh within ±{dh * 100:.0f} cm"
                    )
                    base = f"PFC h&s's beta min, {hs:.2f}°"
                    ratio = hs / ceiling if ceiling > 0 else None
                    figures.append(fig(what, ceiling, "°", base, ratio, f"{el:.2f} s"))
    record("bench_stability_ceiling", figures, quick=args.quick)
    if args.speed is None:
        body = tables(ceilings, controllers, bounds, plants)
        write_block(args.doc, "bench_stability_ceiling", body, args.quick)


if __name__ == "__main__":
    main()
