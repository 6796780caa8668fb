"""The Predictive Functional Control: anticipation, constraints, determinism, and the
shape of Table 1 on the bundled sample."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from aamr_pipeline.along import terrain_along
from aamr_pipeline.config import load_named
from aamr_pipeline.control.controllers import Context
from aamr_pipeline.control.pfc import coincident_points
from aamr_pipeline.simulate.run import run_simulate, simulate_one

CFG = load_named("aamr")
CCFG = load_named("controllers")


def step_terrain(step_at_l: float = 4.0, roll_deg: float = 10.0, speed: float = 1.0):
    T = 0.02
    t = np.arange(0, 8, T)
    l = speed * t
    pl = np.arange(0, l[-1] + 4, 0.02)
    roll = np.where(pl >= step_at_l, np.radians(roll_deg), 0.0)
    ctx = Context(
        T=T,
        robot=CFG.robot,
        t=t,
        l=l,
        yaw=np.zeros_like(t),
        preview_l=pl,
        preview_h=np.zeros_like(pl),
        preview_roll=roll,
        preview_pitch=np.zeros_like(pl),
        preview_observed_at=pl / speed - 5.0,
    )
    r = np.interp(l, pl, roll)
    plant = {
        "x": l,
        "y": np.zeros_like(l),
        "yaw": np.zeros_like(l),
        "h": np.zeros_like(l),
        "roll": r,
        "pitch": np.zeros_like(l),
    }
    return ctx, plant


def test_pfc_moves_before_a_roll_step_and_p_does_not():
    ctx, plant = step_terrain()
    before = ctx.l < 4.0 - 0.05
    p = simulate_one("p-orientation", ctx, plant, CFG.robot, CCFG)
    f = simulate_one("pfc-orientation", ctx, plant, CFG.robot, CCFG)
    assert np.abs(p["u1"][before]).max() < 1e-9  # P: nothing to do until the step arrives
    assert np.abs(f["u1"][before]).max() > 0.05  # PFC: already moving at speed
    assert np.degrees(np.abs(f["roll"])).max() < np.degrees(np.abs(p["roll"])).max()


def test_sensor_preview_sees_no_further_than_the_laser():
    ctx, plant = step_terrain()
    # The step at l = 4 m is first seen at t = 4 - 5 = -1 s: visible from the start.
    f = simulate_one("pfc-orientation", ctx, plant, CFG.robot, CCFG, preview="sensor")
    assert np.abs(f["u1"][ctx.l < 3.9]).max() > 0.05
    # Seen only once the robot is on it: the sensor preview cannot anticipate.
    ctx.preview_observed_at = ctx.preview_l / 1.0
    late = simulate_one("pfc-orientation", ctx, plant, CFG.robot, CCFG, preview="sensor")
    assert np.abs(late["u1"][ctx.l < 3.9]).max() < 1e-6
    # The stability PFC predicts the terrain's wrench from the held plane too: nothing
    # moves before the step is seen, and it moves ahead of it once seen early.
    late_s = simulate_one("pfc-stability", ctx, plant, CFG.robot, CCFG, preview="sensor")
    assert np.abs(late_s["u1"][ctx.l < 3.9]).max() < 1e-6
    ctx.preview_observed_at = ctx.preview_l - 5.0
    early_s = simulate_one("pfc-stability", ctx, plant, CFG.robot, CCFG, preview="sensor")
    assert np.abs(early_s["u1"][ctx.l < 3.9]).max() > 0.05
    ctx.preview_observed_at = ctx.preview_l / 1.0
    # A hole in what was seen stops the preview there, even if farther ground was seen.
    ctx.preview_observed_at = np.where(
        (ctx.preview_l > 3.0) & (ctx.preview_l < 3.5), 1e9, ctx.preview_l - 5.0
    )
    hole = simulate_one("pfc-orientation", ctx, plant, CFG.robot, CCFG, preview="sensor")
    assert np.abs(hole["u1"][ctx.l < 2.9]).max() < 1e-6


def test_same_inputs_same_result():
    ctx, plant = step_terrain(roll_deg=-8.0)
    a = simulate_one("pfc-stability", ctx, plant, CFG.robot, CCFG)
    b = simulate_one("pfc-stability", ctx, plant, CFG.robot, CCFG)
    assert np.array_equal(a["d1"], b["d1"]) and np.array_equal(a["u2"], b["u2"])


def test_coincident_points_policies():
    free = np.concatenate([np.linspace(0, 1, 50), np.linspace(1, 0.2, 52)[1:]])  # N = 100
    ext = coincident_points(free, "extrema", 0, 16, 1)
    assert ext.tolist() == [49, 100]  # the peak and the end of the horizon
    uni = coincident_points(free, "uniform", 4, 16, 1)
    assert uni.tolist() == [25, 50, 75, 100]
    both = coincident_points(free, "extrema+uniform", 4, 3, 10)
    assert both[-1] == 100 and len(both) == 3
    assert np.all(np.diff(both) >= 10)


@pytest.fixture(scope="module")
def bundled(tmp_path_factory):
    """The bundled sample simulated on both plants (the estimate last, so that its time
    series stay on disk), each with the stability ceiling for |dh| <= 2 cm."""
    from aamr_pipeline.ingest.run import run_ingest
    from aamr_pipeline.model.run import run_model
    from tests.conftest import BUNDLED

    run = tmp_path_factory.mktemp("pfc")
    run_ingest(BUNDLED, run, CFG)
    run_model(run, CFG)
    out = {}
    for plant in ("truth", "estimate"):
        out[plant] = run_simulate(run, CFG, CCFG, plant=plant, ceiling_dh_m=0.02)
    return run, out


@pytest.fixture(scope="module")
def table(bundled):
    return bundled[1]["estimate"].controllers


def test_soergel_std_column_is_the_papers(table):
    """Item 2 of Table 1's reproduction: the standard configuration's column (paper: 16.0,
    63.8, 6.1 deg) and the P controller's peak roll (paper 10.1 deg). Measured: 17.0, 67.7,
    4.8 and 10.8 deg."""
    std = table["std"]
    assert abs(std["roll_max_deg"] - 16.0) <= 1.0
    assert abs(std["dgamma_max_deg"] - 63.8) <= 6.0
    assert abs(std["beta_min_deg"] - 6.1) <= 2.0
    assert std["dh_max_m"] < 1e-12
    assert abs(table["p-orientation"]["roll_max_deg"] - 10.1) <= 2.0


@pytest.mark.parametrize("plant", ["estimate", "truth"])
def test_soergel_has_the_shape_of_table_1(bundled, plant):
    """The PFCs ahead of P and std as in the paper, on either plant. Measured (estimate,
    truth): PFC h&o roll 0.52 / 0.53 x P's and 0.33 / 0.35 x std's; PFC h&s beta 3.32 /
    3.11 x std's and 2.77 / 2.44 x P stability's; |dh| 0.06 and 1.98 cm."""
    t = bundled[1][plant].controllers
    std, po, ps = t["std"], t["p-orientation"], t["p-stability"]
    fo, fs = t["pfc-orientation"], t["pfc-stability"]
    assert fo["roll_max_deg"] <= 0.70 * po["roll_max_deg"]
    assert fo["roll_max_deg"] <= 0.45 * std["roll_max_deg"]
    assert std["beta_min_deg"] > 0.0
    assert fs["beta_min_deg"] >= 3.0 * std["beta_min_deg"]
    assert fs["beta_min_deg"] >= 2.0 * ps["beta_min_deg"]
    for f in (fo, fs):
        # The clearance band (2 cm) is a constraint of the QP: held to its tolerance.
        assert f["dh_max_m"] <= 0.02 + 1e-9
        assert f["u_max_abs_m_s"] <= 0.10 + 1e-12
    # P is slow: it levels the robot only partly, and keeps less stability than the PFC.
    assert po["roll_max_deg"] < std["roll_max_deg"]
    assert std["beta_min_deg"] < ps["beta_min_deg"] < fs["beta_min_deg"]
    assert fs["dgamma_max_deg"] < ps["dgamma_max_deg"] < std["dgamma_max_deg"]


def _ceiling_holds(run_out, terrain, T):
    """Every controller's beta_min against the ceiling for its own clearance band (at
    least 2 cm): the ceiling is the best any controller with these legs could do, on the
    simulator's own model, so none may pass it (up to the lattice's resolution)."""
    from aamr_pipeline.simulate.ceiling import stability_ceiling

    cache = {}
    worst = -np.inf
    for s in run_out.controllers.values():
        band = max(0.02, round(s["dh_max_m"] + 5e-4, 3))
        if band not in cache:
            cache[band] = np.degrees(
                stability_ceiling(terrain, T, CFG.robot, CFG.contact, band)["beta_min_rad"]
            )
        worst = max(worst, s["beta_min_deg"] - cache[band])
    return worst


@pytest.mark.parametrize("plant", ["estimate", "truth"])
def test_soergel_stability_ceiling_bounds_every_controller(bundled, plant):
    """The ceiling is never passed, and the PFC comes close to it (measured: 98.8 % and
    95.7 % of it on the estimate and the truth)."""
    run, out = bundled
    T = CFG.simulation.step_s
    terrain = _plant(run, plant)
    assert _ceiling_holds(out[plant], terrain, T) <= 0.01
    ceil = out[plant].ceiling.beta_min_deg
    assert out[plant].controllers["pfc-stability"]["beta_min_deg"] >= 0.9 * ceil


def _plant(run, plant="estimate"):
    """The plant's terrain at the simulated steps, as the simulator read it."""
    from aamr_pipeline.rundir import RunDir
    from aamr_pipeline.simulate.run import Options, load_terrain

    terrain = load_terrain(RunDir(run), CFG, Options.checked(plant=plant))
    ts = pd.read_parquet(run / "simulate" / "timeseries.parquet")
    first = ts.controller.iloc[0]
    return terrain_along(ts[ts.controller == first].t.to_numpy(), terrain.traj, terrain.plant)


def test_stability_ceiling_equals_brute_force_over_lattice_paths():
    """The bottleneck programme against every path from d0 over six steps, each leg
    moving -1, 0 or +1 lattice cell (T u_max) per step; the rate limit binds (the best
    configuration of each step alone would do better)."""
    import itertools

    from aamr_pipeline.robot.model import terrain_motion, terrain_terms, terrain_tipover
    from aamr_pipeline.simulate.ceiling import stability_ceiling

    T = CFG.simulation.step_s
    robot = CFG.robot.model_copy(update={"stroke_min_m": 0.5, "stroke_max_m": 0.7})
    rng = np.random.default_rng(11)
    K = 6
    z = np.zeros(K)
    terrain = {
        "x": np.arange(K) * 0.02,
        "y": z,
        "yaw": z,
        "h": z,
        "roll": rng.uniform(0.15, 0.2, K),
        "pitch": z,
    }
    dh = 0.02
    got = stability_ceiling(terrain, T, robot, CFG.contact, dh)["beta_min_rad"]
    axis = 0.6 + 0.002 * np.arange(-50, 51)
    D1, D2 = np.meshgrid(axis, axis, indexing="ij")
    m = terrain_motion(
        *(terrain[k] for k in ("x", "y", "yaw", "h", "roll", "pitch")),
        T,
        robot.inertia_kg_m2,
        CFG.contact,
    )
    beta = np.empty((K,) + D1.shape)
    for k in range(K):
        h, _, b = terrain_tipover(D1, D2, terrain_terms(m, k), robot.width_m, robot.mass_kg)
        beta[k] = np.where(np.abs(h - robot.h_star_m) <= dh, b, -np.inf)
    moves = np.array(list(itertools.product((-1, 0, 1), repeat=2)))
    seqs = np.array(list(itertools.product(range(9), repeat=K - 1)))  # (9^5, K - 1)
    pos = 50 + np.concatenate(
        [np.zeros((len(seqs), 1, 2), int), np.cumsum(moves[seqs], axis=1)], axis=1
    )
    per_path = beta[np.arange(K)[None, :], pos[..., 0], pos[..., 1]].min(axis=1)
    assert np.isclose(got, per_path.max(), atol=1e-12)
    unlimited = min(beta[k].max() for k in range(K))
    assert unlimited > got + np.radians(1.0)


@pytest.fixture(scope="module")
def gentle_lane(tmp_path_factory):
    """The second orchard lane (soergel-gentle): the bank rises over 1.7 s at 1 m/s."""
    from aamr_pipeline.ingest.run import run_ingest
    from aamr_pipeline.model.run import run_model
    from tests.conftest import synth_lib

    base = tmp_path_factory.mktemp("gentle")
    synth_lib(base / "ds", scenario="soergel-gentle", seed=7)
    run = base / "run"
    run_ingest(base / "ds", run, CFG)
    run_model(run, CFG)
    return run, run_simulate(run, CFG, CCFG, ceiling_dh_m=0.02)


def test_gentle_lane_is_within_reach_of_p(gentle_lane):
    """On a gentle event the P controllers keep up better and the PFCs gain less
    (measured: roll 16.1 -> P 7.9 -> PFC 4.4 deg; beta 16.1 -> P 18.7 -> PFC 22.4, ceiling
    25.0); the ceiling holds there too."""
    run, out = gentle_lane
    t = out.controllers
    std, po, fo = t["std"], t["p-orientation"], t["pfc-orientation"]
    assert fo["roll_max_deg"] <= 0.70 * po["roll_max_deg"] < 0.70 * std["roll_max_deg"]
    assert t["pfc-stability"]["beta_min_deg"] > t["p-stability"]["beta_min_deg"]
    assert t["p-stability"]["beta_min_deg"] > std["beta_min_deg"]
    for name in ("pfc-orientation", "pfc-stability"):
        assert t[name]["dh_max_m"] <= 0.02
    assert _ceiling_holds(out, _plant(run), CFG.simulation.step_s) <= 0.01


def test_dynamic_prediction_beats_gravity_alone(bundled):
    run, out = bundled
    static = CCFG.model_copy(
        update={"pfc": CCFG.pfc.model_copy(update={"stability_prediction": "static"})}
    )
    got = run_simulate(run, CFG, static, ["pfc-stability"]).controllers["pfc-stability"]
    dyn = out["estimate"].controllers["pfc-stability"]["beta_min_deg"]
    # Measured: 14.7 deg with gravity alone against 16.0 with the terrain's wrench.
    assert dyn > got["beta_min_deg"] + 1.0


def test_clearance_band_holds_without_the_height_term(bundled):
    """With the clearance almost free in the cost (height_scale_m 1.0: eq 26 in metres),
    the band alone keeps |dh| within 2 cm (without it: 8.5 cm)."""
    run, _ = bundled
    weak = CCFG.model_copy(update={"pfc": CCFG.pfc.model_copy(update={"height_scale_m": 1.0})})
    got = run_simulate(run, CFG, weak, ["pfc-stability"]).controllers["pfc-stability"]
    assert got["dh_max_m"] <= CCFG.pfc.clearance_band_m + 1e-4


def test_closed_form_static_stability_matches_the_force_angle_measure():
    from aamr_pipeline.control.pfc import PFC
    from aamr_pipeline.robot.model import pose, static_wrench, tipover_angles

    ctx, _ = step_terrain()
    static = CCFG.model_copy(
        update={"pfc": CCFG.pfc.model_copy(update={"stability_prediction": "static"})}
    )
    pfc = PFC("stability", static)
    pfc.reset(ctx, np.array([0.6, 0.6]))
    rng = np.random.default_rng(3)
    d1, d2 = rng.uniform(0.3, 0.9, (2, 50))
    roll, pitch = rng.uniform(-0.4, 0.4, (2, 50))
    _, dg, beta = pfc._outputs(d1, d2, {"roll": roll, "pitch": pitch})
    _, R = pose(np.zeros(50), np.zeros(50), np.zeros(50), np.zeros(50), roll, pitch, d1, d2, 1.0)
    f, eta = static_wrench(R, 100.0)
    _, _, dg_ref, beta_ref = tipover_angles(f, eta, d1, d2, 1.0)
    assert np.allclose(dg, dg_ref, atol=1e-12) and np.allclose(beta, beta_ref, atol=1e-12)


@pytest.mark.parametrize("solver", ["constrained_step", "lsq_step"])
def test_constrained_gauss_newton_step_meets_the_kkt_conditions(solver):
    """The PFC's step (constrained_step: daqp, the reference where daqp fails) and the
    reference's on random problems with the PFC's own constraints (leg_constraints: speed
    bounds, the stroke at every segment end), from feasible points, degenerate ones
    included (a leg at its stroke end and its speed bound at once): feasible to 1e-10, and
    stationary with non-negative multipliers on the active constraints (NNLS, to 1e-6 of
    the gradient at the start)."""
    from scipy.optimize import nnls

    from aamr_pipeline.control.pfc import constrained_step, leg_constraints, segment_map
    from aamr_pipeline.control.qp import lsq_step

    step = constrained_step if solver == "constrained_step" else (lambda *a: lsq_step(*a).step)

    rng = np.random.default_rng(5)
    T, umax, lo, hi = 0.02, 0.1, 0.3, 0.9
    worst_viol, worst_kkt = 0.0, 0.0
    for trial in range(600):
        m = int(rng.integers(1, 13))
        n = 2 * m
        lengths = rng.integers(1, 20, m)
        A = segment_map(lengths, T)
        if trial % 2:  # degenerate: leg 1 reaches its top, leg 2 its bottom, at full speed
            d = np.array([hi - T * lengths[0] * umax, lo + T * lengths[0] * umax])
            x = np.zeros(n)
            x[0], x[m] = umax, -umax
        else:
            d = rng.uniform(lo + 0.05, hi - 0.05, 2)
            x = rng.uniform(-umax, umax, n) * 0.2
        cons = leg_constraints(A, d, umax, lo, hi)
        assert (cons.violation(x) <= 1e-12).all()
        J = rng.normal(size=(int(rng.integers(n, 3 * n)), n)) * rng.choice([1.0, 100.0])
        r = rng.normal(size=J.shape[0]) + J @ (rng.normal(size=n) * 0.5)
        s = step(J, r, x, cons)
        worst_viol = max(worst_viol, float(cons.violation(x + s).max()))
        grad = 2 * J.T @ (J @ s + r)
        G = cons.stacked[0]
        active = np.flatnonzero(cons.violation(x + s) >= -1e-9)
        res = nnls(G[active].T, -grad)[1] if active.size else np.linalg.norm(grad)
        worst_kkt = max(worst_kkt, res / np.linalg.norm(2 * J.T @ r))
    assert worst_viol <= 1e-10
    assert worst_kkt <= 1e-6


@pytest.mark.parametrize(
    ("name", "prediction"),
    [("pfc-orientation", "dynamic"), ("pfc-stability", "dynamic"), ("pfc-stability", "static")],
)
def test_compiled_solve_equals_the_numpy_reference(name, prediction):
    """The compiled kernels (control.pfc_kernels) against the NumPy path (kernels = "numpy")
    in the closed loop over a 25 degree roll step (the speed bound binding, the stroke
    nearly): the same coincident points, and the legs to rounding."""
    from aamr_pipeline.control.pfc import PFC

    ccfg = CCFG.model_copy(
        update={"pfc": CCFG.pfc.model_copy(update={"stability_prediction": prediction})}
    )
    ctx, plant = step_terrain(roll_deg=25.0)
    # The step problems themselves are the NumPy ones, bit for bit, but for the
    # reference's alpha^i: a power that numba's and NumPy's libraries may round a unit in
    # the last place apart (seen on some machines).
    pfc = PFC(name.removeprefix("pfc-"), ccfg)
    pfc.reset(ctx, np.array([0.6, 0.6]))
    for k, d in ((0, (0.6, 0.6)), (150, (0.5, 0.7)), (199, (0.75, 0.4)), (399, (0.6, 0.6))):
        got = pfc.problem(k, np.array(d))
        pfc.kernels = "numpy"
        want = pfc.problem(k, np.array(d))
        pfc.kernels = "compiled"
        for key in ("points", "starts", "lengths", "A"):
            assert np.array_equal(getattr(got, key), getattr(want, key)), key
        np.testing.assert_allclose(got.w_ref, want.w_ref, rtol=4e-16, atol=0)
        assert got.terrain.keys() == want.terrain.keys()
        assert all(np.array_equal(got.terrain[t], want.terrain[t]) for t in got.terrain)
    fast = simulate_one(name, ctx, plant, CFG.robot, ccfg)
    ref = simulate_one(name, replace(ctx, kernels="numpy"), plant, CFG.robot, ccfg)
    assert fast["coincident"] == ref["coincident"]
    for key in ("d1", "d2", "u1", "u2"):
        assert np.abs(fast[key] - ref[key]).max() <= 1e-9
    # The speed bound binds, and a leg comes within 1 cm of its stroke's end.
    assert max(np.abs(ref["u1"]).max(), np.abs(ref["u2"]).max()) >= CFG.robot.u_max_m_s - 1e-12
    assert max(ref["d1"].max(), ref["d2"].max()) >= CFG.robot.stroke_max_m - 0.01


def test_compiled_kernels_equal_the_numpy_functions():
    """Each kernel against the NumPy code it replaces on random problems of the PFC's
    sizes: residuals and their finite-difference Jacobian (every output), the band rows,
    the projection (with the stroke binding) and the free response."""
    from aamr_pipeline.control import pfc_kernels as K
    from aamr_pipeline.control.pfc import PFC, segment_map

    ctx, _ = step_terrain()
    rng = np.random.default_rng(11)
    r = CFG.robot
    L = r.width_m
    for objective, prediction in (
        ("orientation", "dynamic"),
        ("stability", "dynamic"),
        ("stability", "static"),
    ):
        ccfg = CCFG.model_copy(
            update={"pfc": CCFG.pfc.model_copy(update={"stability_prediction": prediction})}
        )
        pfc = PFC(objective, ccfg)
        pfc.reset(ctx, np.array([0.6, 0.6]))
        for trial in range(40):
            m = int(rng.integers(1, 17))
            lengths = rng.integers(1, 20, m)
            A = segment_map(lengths, ctx.T)
            d = rng.uniform(r.stroke_min_m + 0.05, r.stroke_max_m - 0.05, 2)
            u = rng.uniform(-r.u_max_m_s, r.u_max_m_s, (m, 2))
            terr = {"roll": rng.uniform(-0.3, 0.3, m)}
            if pfc.dynamic:
                terr |= {
                    "gy": rng.normal(0.0, 2.0, m),
                    "gz": rng.normal(-9.81, 1.0, m),
                    "ny": rng.normal(0.0, 1.0, m),
                    "nz": rng.normal(0.0, 1.0, m),
                    "eta0": rng.normal(0.0, 5.0, m),
                    "spin": rng.normal(0.0, 1.0, m),
                    "spin2": rng.normal(0.0, 1.0, m),
                }
            mode, keys = pfc._kernel_mode(terr)
            rows = np.array([terr[k] for k in keys])
            w = rng.uniform(-0.2, 0.2, m)
            lam = [0.0, 0.3][trial % 2]
            # The stacked evaluation of the reference, as PFC.solve_reference calls it.
            terr3 = ({k: np.tile(v, 3) for k, v in terr.items()}, np.tile(w, 3))
            res_ref, J_ref = pfc._residuals(u, d, A, terr, w, lam, 1e-6, terr3)
            res, J = np.empty(4 * m), np.empty((4 * m, 2 * m))
            model = (mode, L, pfc._mass, r.h_star_m, ccfg.pfc.height_scale_m)
            K.residuals(u, d, A, rows, w, lam, *model, 1e-6, res, J)
            assert np.allclose(res, res_ref, rtol=1e-12, atol=1e-12)
            assert np.allclose(J, J_ref, rtol=1e-6, atol=1e-6 * np.abs(J_ref).max())
            K.residuals(u, d, A, rows, w, lam, *model, 0.0, res, J)
            assert np.allclose(res, res_ref, rtol=1e-12, atol=1e-12)
            for band_only in (False, True):
                G_ref, b_ref = pfc._band_rows(u, d, A, band_only=band_only)
                G, b = np.empty_like(G_ref), np.empty_like(b_ref)
                K.band_rows(
                    u, d, A, ctx.T, L, r.h_star_m, ccfg.pfc.clearance_band_m, band_only, G, b
                )
                assert np.allclose(G, G_ref, rtol=1e-13, atol=1e-15)
                assert np.allclose(b, b_ref, rtol=1e-12, atol=1e-14)
            wild = u * rng.uniform(0.5, 3.0, (m, 2))  # beyond the bounds and the stroke
            for v in (u, wild, -wild):
                out = np.empty((m, 2))
                span = ctx.T * lengths.astype(float)
                K.project(v, d, span, r.u_max_m_s, r.stroke_min_m, r.stroke_max_m, out)
                assert np.allclose(out, pfc._project(v, d, lengths), rtol=1e-13, atol=1e-15)
            n = int(rng.integers(2, 60))
            full = {k: rng.choice(v, n) for k, v in terr.items()}
            _, y_ref, _ = pfc._outputs(np.full(n, d[0]), np.full(n, d[1]), full)
            y = np.empty(n)
            rows = np.array([full[k] for k in keys])
            K.free_response(mode, d[0], d[1], rows, L, pfc._mass, y)
            assert np.allclose(y, y_ref, rtol=1e-13, atol=1e-15)


def test_compiled_coincident_points_and_warm_start_equal_the_numpy_ones():
    """coincident_points_compiled against coincident_points on random free responses
    (plateaus, equal extrema and every policy included), and the compiled warm start
    against PFC.warm_start's NumPy code."""
    from aamr_pipeline.control.pfc import PFC, StepProblem, coincident_points_compiled

    rng = np.random.default_rng(7)
    for trial in range(400):
        n = int(rng.integers(2, 160))
        free = np.cumsum(rng.normal(size=n + 1))
        if trial % 3 == 1:  # plateaus
            free = np.round(free * 2.0) / 2.0
        if trial % 3 == 2:  # equal extrema: a periodic response
            free = np.sin(np.arange(n + 1) * rng.uniform(0.1, 1.0)).round(3)
        for policy in ("extrema", "uniform", "extrema+uniform"):
            args = (policy, int(rng.integers(0, 12)), int(rng.integers(1, 17)))
            spacing = int(rng.integers(1, 15))
            want = coincident_points(free, *args, spacing)
            got = coincident_points_compiled(free, *args, spacing)
            assert got.tolist() == want.tolist()

    ctx, _ = step_terrain()
    pfc = PFC("orientation", CCFG)
    pfc.reset(ctx, np.array([0.6, 0.6]))
    for _ in range(50):
        pts = np.unique(rng.integers(1, pfc.N + 1, int(rng.integers(1, 16))))
        pts[-1] = pfc.N
        starts = np.concatenate([[0], pts[:-1]])
        prob = StepProblem(
            d=np.zeros(2),
            points=pts,
            starts=starts,
            lengths=pts - starts,
            A=np.zeros((pts.size, pts.size)),
            terrain={},
            w_ref=np.zeros(pts.size),
            sqrt_lambda_u=0.0,
        )
        pfc.prev_u = rng.uniform(-0.1, 0.1, (pfc.N, 2))
        got = pfc.warm_start(prob)
        pfc.kernels = "numpy"
        want = pfc.warm_start(prob)
        pfc.kernels = "compiled"
        assert np.allclose(got, want, rtol=1e-13, atol=1e-16)
