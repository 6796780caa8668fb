"""The PFC's solver against a general NMPC solver on the same problems: CasADi + IPOPT
(an optional `bench` extra) minimising the same cost (eq 25 / eq 26 at the same
coincident points, same segments) under the same bounds (|u| <= u_max, the leg stroke and
the clearance band at every segment end, as hard constraints). Problems are taken every
10th step of the PFC's own closed loop on the bundled sample; cost reached and time per
solve are printed as ratios (PFC / IPOPT). Every step is also solved by the PFC's NumPy
reference path (kernels = "numpy") on the same state: the whole step's time (problem, warm
start, solve; median, 99th percentile) of both, their ratio, and how far apart the
solutions are.

--quick: a 2.5 m window.

Usage: python bench/bench_pfc_nmpc.py ['{"height_scale_m": 1.0}'] [--quick] [--work DIR]
(the optional argument: PFC settings to try, as JSON)
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
from benchkit import QUICK_WINDOW, fig, parser, prepared, record, work_dir

from aamr_pipeline.config import load_named
from aamr_pipeline.control.pfc import PFC, StepProblem
from aamr_pipeline.rundir import RunDir
from aamr_pipeline.simulate.run import Options, load_terrain, make_context, time_grid


def ipopt_solve(pfc: PFC, prob: StepProblem, u0: np.ndarray):
    import casadi as ca

    r = pfc.ctx.robot
    L, m = r.width_m, prob.lengths.size
    U = ca.MX.sym("u", m, 2)
    A = ca.DM(prob.A)
    d1 = prob.d[0] + ca.mtimes(A, U[:, 0])
    d2 = prob.d[1] + ca.mtimes(A, U[:, 1])
    dd = d2 - d1
    r_ = ca.sqrt(dd**2 + L**2)
    h = 0.5 * L * (d1 + d2) / r_
    terr = prob.terrain
    if pfc.objective == "orientation":
        e = ca.DM(terr["roll"]) - ca.atan(dd / L) - ca.DM(prob.w_ref)
    else:
        if "gy" in terr:  # the terrain's wrench (robot.model.terrain_tipover)
            keys = ("gy", "gz", "ny", "nz", "eta0", "spin", "spin2")
            gy, gz, ny, nz, eta0, spin, spin2 = (ca.DM(terr[k]) for k in keys)
            eta = eta0 - (spin * (L**2 - dd**2) + spin2 * 2 * L * dd) / r_**2
            fy_t, fz_t = gy - ny * h, gz - nz * h
            c, s = r.mass_kg * L / r_, -r.mass_kg * dd / r_
            fy, fz = c * fy_t + s * fz_t, c * fz_t - s * fy_t
            a = 0.5 * L
            k1, k2 = eta / (a**2 + d1**2), eta / (a**2 + d2**2)
            fy1, fz1 = fy - k1 * d1, fz - k1 * a
            fy2, fz2 = fy - k2 * d2, fz + k2 * a
            g1 = ca.atan2(-fy1 * d1 - fz1 * a, fy1 * a - fz1 * d1)
            g2 = ca.atan2(fy2 * d2 - fz2 * a, -fy2 * a - fz2 * d2)
        else:
            alpha = ca.DM(terr["roll"]) - ca.atan(dd / L)
            g1 = ca.atan(0.5 * L / d1) + alpha
            g2 = ca.atan(0.5 * L / d2) - alpha
        beta = ca.fmin(g1, g2)
        e = (g1 - g2 - ca.DM(prob.w_ref)) / beta
    lam = prob.sqrt_lambda_u
    hs = pfc.cfg.height_scale_m
    J = ca.sumsqr((h - r.h_star_m) / hs) + ca.sumsqr(e) + lam**2 * ca.sumsqr(U)
    # Leg lengths at every segment end inside the stroke, the clearance inside its band.
    band = pfc.cfg.clearance_band_m
    g = ca.vertcat(d1, d2, h) if band is not None else ca.vertcat(d1, d2)
    lbg = [r.stroke_min_m] * (2 * m) + ([r.h_star_m - band] * m if band is not None else [])
    ubg = [r.stroke_max_m] * (2 * m) + ([r.h_star_m + band] * m if band is not None else [])
    nlp = {"x": ca.vec(U), "f": J, "g": g}
    solver = ca.nlpsol(
        "s", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes"}
    )
    t0 = time.perf_counter()
    sol = solver(
        x0=ca.vec(ca.DM(u0)),
        lbx=-r.u_max_m_s,
        ubx=r.u_max_m_s,
        lbg=lbg,
        ubg=ubg,
    )
    dt = time.perf_counter() - t0
    u = np.array(sol["x"]).reshape(2, m).T
    return u, float(sol["f"]), dt


def main() -> None:
    try:
        import casadi  # noqa: F401
    except ImportError:
        sys.exit("casadi is not installed: pip install -e '.[bench]'")
    ap = parser(__doc__)
    ap.add_argument("settings", nargs="?", help="PFC settings to try, as JSON")
    args = ap.parse_args()
    cfg, ccfg = load_named("aamr"), load_named("controllers")
    if args.settings:
        pfc_cfg = ccfg.pfc.model_copy(update=json.loads(args.settings))
        ccfg = ccfg.model_copy(update={"pfc": pfc_cfg})
    with work_dir(args.work) as tmp:
        run = prepared(tmp / "run", cfg, quick=args.quick)
        # The simulator's own steps and controller context, over the model's window.
        opts = Options.checked(window=QUICK_WINDOW if args.quick else None)
        terrain = load_terrain(RunDir(run), cfg, opts)
        T = cfg.simulation.step_s
        t_grid = time_grid(terrain.traj, terrain.window, T)
        ctx = make_context(t_grid, terrain, cfg)
        r = cfg.robot
        figures = []
        for objective in ("orientation", "stability"):
            for warm in (True, False):
                pfc = PFC(objective, ccfg)
                pfc.reset(ctx, np.asarray(r.d0_m))
                d = np.asarray(r.d0_m, dtype=float)
                ratios, t_pfc, t_ip, costs = [], [], [], []
                t_step, t_ref, du = [], [], 0.0
                for k in range(t_grid.size):
                    # The whole step (problem, warm start, solve) by the NumPy reference
                    # path, then by the compiled kernels, on the same state.
                    for reference in (True, False):
                        pfc.kernels = "numpy" if reference else "compiled"
                        t0 = time.perf_counter()
                        prob = pfc.problem(k, d)
                        u0 = pfc.warm_start(prob)
                        if not warm or u0 is None:
                            u0 = np.zeros((prob.lengths.size, 2))
                        ts = time.perf_counter()
                        u = pfc.solve(prob, u0)
                        te = time.perf_counter()
                        (t_ref if reference else t_step).append(te - t0)
                        if reference:
                            u_ref = u
                    t_pfc.append(te - ts)
                    du = max(du, float(np.abs(u - u_ref).max()))
                    if k % 10 == 0:
                        _, c_ip, dt = ipopt_solve(pfc, prob, u0)
                        t_ip.append(dt)
                        c_pfc = pfc.cost(prob, u)
                        ratios.append((c_pfc + 1e-12) / (c_ip + 1e-12))
                        costs.append((c_pfc, c_ip))
                    pfc.prev_u = np.repeat(u, prob.lengths, axis=0)
                    cmd = np.clip(u[0], -r.u_max_m_s, r.u_max_m_s)
                    d = np.clip(d + T * cmd, r.stroke_min_m, r.stroke_max_m)
                rc = np.array(ratios)
                cc = np.array(costs)
                # Ratios of near-zero costs say nothing: the excess over IPOPT is also
                # given against the mean cost of the problems.
                excess = (cc[:, 0] - cc[:, 1]) / cc[:, 1].mean()
                print(
                    f"pfc-{objective} ({'warm start, as in closed loop' if warm else 'cold start'})"
                    f": {rc.size} problems; summed cost PFC / IPOPT "
                    f"{cc[:, 0].sum() / cc[:, 1].sum():.4f}; per problem, cost ratio median "
                    f"{np.median(rc):.3f}, 90th pct {np.quantile(rc, 0.9):.3f}; excess over "
                    f"IPOPT / mean cost: median {np.median(excess):+.2e}, max {excess.max():+.2e}"
                    f"; time per solve PFC {np.median(t_pfc) * 1e3:.2f} ms, IPOPT "
                    f"{np.median(t_ip) * 1e3:.2f} ms (PFC / IPOPT "
                    f"{np.median(t_pfc) / np.median(t_ip):.3f})"
                )
                ts, tr = np.array(t_step) * 1e3, np.array(t_ref) * 1e3
                print(
                    f"  whole step (problem, warm start, solve): median {np.median(ts):.3f} ms, "
                    f"p99 {np.quantile(ts, 0.99):.3f} ms; NumPy reference path median "
                    f"{np.median(tr):.3f} ms, p99 {np.quantile(tr, 0.99):.3f} ms (compiled / "
                    f"reference {np.median(ts) / np.median(tr):.2f}, p99 "
                    f"{np.quantile(ts, 0.99) / np.quantile(tr, 0.99):.2f}); largest |u - u_ref| "
                    f"{du:.1e} m/s"
                )
                start = "warm" if warm else "cold"
                t_p, t_i = np.median(t_pfc) * 1e3, np.median(t_ip) * 1e3
                figures += [
                    fig(
                        f"pfc-{objective}, {start} start: summed cost",
                        cc[:, 0].sum() / cc[:, 1].sum(),
                        "",
                        "IPOPT's on the same problems",
                        note=f"{rc.size} problems",
                    ),
                    fig(
                        f"pfc-{objective}, {start} start: time per solve",
                        t_p,
                        "ms",
                        f"IPOPT, {t_i:.2f} ms",
                        t_i / t_p,
                    ),
                ]
                if warm:
                    m_s, m_r = np.median(ts), np.median(tr)
                    figures.append(
                        fig(
                            f"pfc-{objective}: whole step, median",
                            m_s,
                            "ms",
                            f"the NumPy reference path, {m_r:.3f} ms",
                            m_r / m_s,
                        )
                    )
    record("bench_pfc_nmpc", figures, quick=args.quick)


if __name__ == "__main__":
    main()
