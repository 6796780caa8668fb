"""Robot model against the analytic cases of the paper and ARCHITECTURE.md."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from aamr_pipeline.config import ContactConfig, load_named
from aamr_pipeline.control.controllers import (
    balanced_configuration,
    level_configuration,
    stable_configuration,
)
from aamr_pipeline.frames import euler_to_matrix, matrix_to_euler, rot_x
from aamr_pipeline.robot.model import (
    clearance,
    configuration_for,
    contact_points,
    motion_wrench,
    pose,
    relative_roll,
    robot_motion,
    static_wrench,
    terrain_motion,
    terrain_terms,
    terrain_tipover,
    tipover_angles,
    tipover_angles_planar,
    wrench,
)
from aamr_pipeline.simulate.core import evaluate, evaluate_chunks

ROBOT = load_named("aamr").robot
CONTACT = load_named("aamr").contact
# A stiff, well-damped contact: the body follows a smooth motion as the rigid kinematics.
STIFF = ContactConfig(
    heave_hz=20.0,
    heave_damping_ratio=0.7,
    roll_hz=20.0,
    roll_damping_ratio=0.7,
    pitch_hz=20.0,
    pitch_damping_ratio=0.7,
)
L = 1.0


def test_static_tipover_angles_on_a_rolled_plane():
    """d1 = d2 = 0.6 on a plane rolled 10 deg: gamma = 49.81, 29.81 deg."""
    _, R = pose(0.0, 0.0, 0.4, 0.0, np.radians(10.0), 0.0, 0.6, 0.6, L)
    f, eta = static_wrench(R, 100.0)
    g1, g2, dg, beta = (np.degrees(v[0]) for v in tipover_angles(f, eta, 0.6, 0.6, L))
    assert np.isclose(g1, 49.81, atol=0.01) and np.isclose(g2, 29.81, atol=0.01)
    assert np.isclose(dg, 20.0, atol=1e-9) and np.isclose(beta, 29.81, atol=0.01)
    # General form: atan(L / 2d) +- phi.
    base = np.degrees(np.arctan(L / 1.2))
    assert np.isclose(g1, base + 10) and np.isclose(g2, base - 10)


def test_levelling_a_16_degree_cross_slope():
    d = level_configuration(0.6, np.radians(16.0), L)
    assert np.allclose(d, [0.481, 0.768], atol=1e-3)  # leg 1 (left, uphill) shorter
    assert np.isclose(clearance(*d, L), 0.6)
    _, R = pose(0, 0, 0.0, 0.0, np.radians(16.0), 0.0, d[0], d[1], L)
    assert abs(matrix_to_euler(R)[0]) < 1e-12


def test_clearance_and_roll_formulas():
    d1, d2 = 0.5, 0.8
    dd = d2 - d1
    assert np.isclose(clearance(d1, d2, L), 0.5 * (d1 + d2) / np.sqrt(dd**2 + 1))  # eq 7
    assert np.isclose(relative_roll(d1, d2, L), -np.arctan(dd))
    # The contacts lie on the terrain plane: h_R is the CM's distance to the line through
    # both contacts (eq 3), and the longer right leg lifts the right side (rho < 0).
    p1, p2 = (c[0] for c in contact_points(d1, d2, L))
    u = (p2 - p1) / np.linalg.norm(p2 - p1)
    dist = np.linalg.norm(np.cross(-p1, u))
    assert np.isclose(dist, clearance(d1, d2, L))
    assert np.allclose(
        configuration_for(clearance(d1, d2, L), relative_roll(d1, d2, L), L), (d1, d2)
    )


def test_pose_composition_eq8():
    roll_t, pitch_t, yaw = 0.1, -0.05, 0.7
    p, R = pose(1.0, 2.0, yaw, 0.3, roll_t, pitch_t, 0.5, 0.7, L)
    rho = relative_roll(0.5, 0.7, L)
    assert np.allclose(R, euler_to_matrix(roll_t + rho, pitch_t, yaw))
    R_t = euler_to_matrix(roll_t, pitch_t, yaw)
    assert np.allclose(p, np.array([1.0, 2.0, 0.3]) + R_t[:, 2] * clearance(0.5, 0.7, L))


def test_standing_still_feels_only_gravity():
    n = 200
    p, R = pose(
        np.zeros(n),
        np.zeros(n),
        np.full(n, 0.3),
        np.zeros(n),
        np.full(n, 0.2),
        np.zeros(n),
        np.full(n, 0.6),
        np.full(n, 0.6),
        L,
    )
    f, eta = wrench(p, R, 0.02, 100.0, ROBOT.inertia_kg_m2)
    f_g, _ = static_wrench(R, 100.0)
    assert np.allclose(f, f_g, atol=1e-9) and np.allclose(eta, 0.0, atol=1e-9)


def test_constant_speed_turn_gives_the_centripetal_force():
    """A turn of radius R at speed v: lateral force M v^2 / R in E^R (towards the outside
    in the sense of f_r = M (g - a))."""
    v, radius, T = 1.0, 5.0, 0.02
    t = np.arange(0, 10, T)
    ang = v / radius * t
    x, y = radius * np.sin(ang), radius * (1 - np.cos(ang))  # turning left
    n = t.size
    p, R = pose(
        x, y, ang, np.zeros(n), np.zeros(n), np.zeros(n), np.full(n, 0.6), np.full(n, 0.6), L
    )
    f, eta = wrench(p, R, T, 100.0, ROBOT.inertia_kg_m2)
    mid = slice(10, -10)
    assert np.allclose(f[mid, 1], -100.0 * v**2 / radius, rtol=1e-3)
    assert np.allclose(f[mid, 0], 0.0, atol=1e-3) and np.allclose(f[mid, 2], -981.0)
    # The same through the simulator's body on its tyres.
    flat = {"x": x, "y": y, "yaw": ang, "h": np.zeros(n), "roll": np.zeros(n)}
    ev = evaluate(
        flat | {"pitch": np.zeros(n)}, np.full(n, 0.6), np.full(n, 0.6), ROBOT, CONTACT, T
    )
    assert ev.orthonormal_error < 1e-12
    # Leaning outwards in a left turn: the right (outer) tip-over angle shrinks.
    assert np.all(ev["gamma2"][mid] < ev["gamma1"][mid])


@given(st.sampled_from([1, 2, 37, 250, 1000]), st.integers(0, 2**31 - 1))
@settings(max_examples=12, deadline=None)
def test_an_evaluation_chunk_by_chunk_is_the_whole_runs(chunk, seed):
    """simulate.evaluate_chunks (a long replay's Table 1 in bounded memory): the contact
    modes carried from chunk to chunk, every step's figures equal the whole run's
    evaluation to rounding, on a curving path over rough ground with moving legs; a
    chunk of any size, down to one step."""
    from aamr_pipeline.robot.contact import path_derivatives

    rng = np.random.default_rng(seed)
    n, T = 600, 0.02
    s = np.arange(n) * T * 1.5
    yaw = 0.3 * np.sin(s / 4.0)
    x, y = np.cumsum(np.cos(yaw)) * T * 1.5, np.cumsum(np.sin(yaw)) * T * 1.5
    rough = lambda a: a * np.convolve(rng.standard_normal(n + 20), np.ones(21) / 21, "valid")  # noqa: E731
    tr = {"x": x, "y": y, "yaw": yaw, "h": rough(0.05), "roll": rough(0.2), "pitch": rough(0.1)}
    d1, d2 = 0.6 + rough(0.05), 0.6 + rough(0.05)
    whole = evaluate(tr, d1, d2, ROBOT, CONTACT, T)
    path = path_derivatives(x, y, yaw, T, CONTACT.path_window_s)
    got = list(evaluate_chunks(tr, d1, d2, ROBOT, CONTACT, T, path=path, chunk=chunk))
    ends = [(a, b) for a, b, _ in got]
    assert ends[0][0] == 0 and ends[-1][1] == n
    assert all(b0 == a1 for (_, b0), (a1, _) in zip(ends, ends[1:], strict=False))
    assert all(b - a <= chunk + 1 for a, b in ends) and len(ends) >= n // chunk - 1
    for key, want in whole.series.items():
        joined = np.concatenate([ev[key] for _, _, ev in got])
        if key == "cost_stability":  # (dgamma / beta)^2: beta's rounding near 0 blows up
            ok = np.abs(whole["beta"]) > 1e-3
            joined, want = joined[ok], want[ok]
        np.testing.assert_allclose(joined, want, rtol=1e-9, atol=1e-9, err_msg=key)


def test_balanced_configuration_at_rest_is_the_static_one():
    """P stability on the measured wrench: a body at rest on a rolled plane feels gravity
    alone, so the configuration is the static one."""
    n = 60
    roll = np.full(n, np.radians(12.0))
    z = np.zeros(n)
    m = terrain_motion(np.arange(n) * 1e-9, z, z, z, roll, z, 0.02, ROBOT.inertia_kg_m2, CONTACT)
    d = balanced_configuration(0.6, terrain_terms(m, 30), L, 100.0, 0.0, 10.0)
    ref = stable_configuration(0.6, roll[0], 0.0, L, 100.0, 0.0, 10.0)
    assert np.allclose(d, ref, atol=1e-7)


@given(st.floats(-0.4, 0.4), st.floats(-0.2, 0.2))
@settings(max_examples=40, deadline=None)
def test_stable_configuration_balances_the_tipover_angles(roll_t, pitch_t):
    d = stable_configuration(0.6, roll_t, pitch_t, L, 100.0, 0.0, 10.0)
    _, R = pose(0, 0, 0, 0, roll_t, pitch_t, d[0], d[1], L)
    f, eta = static_wrench(R, 100.0)
    _, _, dg, _ = tipover_angles(f, eta, d[0], d[1], L)
    assert abs(dg[0]) < 1e-6
    assert np.isclose(clearance(*d, L), 0.6)


def test_planar_tipover_angles_equal_the_force_angle_measure():
    """Eq 9-12 with axes along x from (f_y, f_z, eta_x) alone, and the fused form under a
    terrain wrench, against the general implementation (random wrenches)."""
    rng = np.random.default_rng(5)
    n = 400
    f = rng.normal(size=(n, 3)) * 60 + np.array([0.0, 0.0, -981.0])
    eta = rng.normal(size=(n, 3)) * 40
    d1, d2 = rng.uniform(0.2, 1.1, (2, n))
    ref = tipover_angles(f, eta, d1, d2, L)
    got = tipover_angles_planar(f[:, 1], f[:, 2], eta[:, 0], d1, d2, L)
    for a, b in zip(ref, got, strict=True):
        assert np.abs(a - b).max() < 1e-12
    # The fused form: specific force g - n'' h_R in the terrain frame, rolled by rho.
    g0 = rng.normal(size=(n, 3)) * 2 + np.array([0.0, 0.0, -9.81])
    nn = rng.normal(size=(n, 3))
    # The moment about x of a body rolled by rho relative to the terrain frame, for
    # terrain rates w, w_dot (terrain frame): -(I w_dot_b + w_b x I w_b)_x, w_b = Rx(rho)^T w.
    w, wd = rng.normal(size=(2, n, 3))
    inertia = np.array(ROBOT.inertia_kg_m2)
    dI = inertia[2] - inertia[1]
    terms = {
        "gy": g0[:, 1],
        "gz": g0[:, 2],
        "ny": nn[:, 1],
        "nz": nn[:, 2],
        "eta0": -inertia[0] * wd[:, 0],
        "spin": dI * w[:, 1] * w[:, 2],
        "spin2": 0.5 * dI * (w[:, 1] ** 2 - w[:, 2] ** 2),
    }
    h, dg, beta = terrain_tipover(d1, d2, terms, L, 100.0)
    hr, rho = clearance(d1, d2, L), relative_roll(d1, d2, L)
    Rr = rot_x(rho)
    w_b = np.einsum("nji,nj->ni", Rr, w)
    wd_b = np.einsum("nji,nj->ni", Rr, wd)
    eta = -(wd_b * inertia + np.cross(w_b, w_b * inertia))
    fy, fz = g0[:, 1] - nn[:, 1] * hr, g0[:, 2] - nn[:, 2] * hr
    c, s = np.cos(rho), np.sin(rho)
    _, _, dg_ref, beta_ref = tipover_angles(
        100.0 * np.stack([g0[:, 0], c * fy + s * fz, c * fz - s * fy], axis=-1), eta, d1, d2, L
    )
    assert np.abs(h - hr).max() < 1e-15
    assert np.abs(dg - dg_ref).max() < 1e-12 and np.abs(beta - beta_ref).max() < 1e-12


def test_terrain_motion_of_a_rolling_plane_and_a_turn():
    """Analytic: a plane rolling at constant acceleration a (phi = a t^2 / 2) gives
    n'' = (0, -a, -phi_dot^2) in the terrain frame and eta_x = -I_xx a; a constant-speed
    turn on flat ground gives the centripetal v^2 / R to the left and nothing else. On a
    stiff contact the body follows the terrain (once the start's transient has decayed)."""
    T = 0.02
    t = np.arange(0.0, 2.0, T)
    acc = 0.2
    phi = 0.5 * acc * t**2
    z = np.zeros_like(t)
    m = terrain_motion(t, z, z, z, phi, z, T, ROBOT.inertia_kg_m2, STIFF)
    inner = slice(15, -15)
    assert np.allclose(m["g0"][inner, 1], -9.81 * np.sin(phi[inner]), atol=1e-3)
    assert np.allclose(m["g0"][inner, 2], -9.81 * np.cos(phi[inner]), atol=1e-3)
    assert np.allclose(m["nn"][inner, 1], -acc, atol=1e-3)
    assert np.allclose(m["nn"][inner, 2], -((acc * t[inner]) ** 2), atol=1e-3)
    assert np.allclose(m["eta0"][inner], -ROBOT.inertia_kg_m2[0] * acc, rtol=1e-3)
    assert np.abs(m["spin"]).max() < 1e-12 and np.abs(m["spin2"]).max() < 1e-12
    v, R = 1.5, 6.0
    yaw = v * t / R
    m = terrain_motion(
        R * np.sin(yaw), R - R * np.cos(yaw), yaw, z, z, z, T, ROBOT.inertia_kg_m2, STIFF
    )
    # The path's Savitzky-Golay window (0.5 s, cubic) bends a circle's v^2 / R by 3e-4.
    assert np.allclose(m["g0"][inner], [0.0, -(v**2) / R, -9.81], atol=3e-4)
    assert np.abs(m["nn"][inner]).max() < 1e-12 and np.abs(m["eta0"][inner]).max() < 1e-9
    # Yawing at v / R: no moment about x for a level body, a gyroscopic one once rolled.
    dI = ROBOT.inertia_kg_m2[2] - ROBOT.inertia_kg_m2[1]
    assert np.abs(m["spin"]).max() < 1e-12
    assert np.allclose(m["spin2"][inner], -0.5 * dI * (v / R) ** 2, rtol=1e-3)


def test_terrain_wrench_predicts_the_simulated_stability_for_fixed_legs():
    """With the legs fixed the only motion is the terrain's: the prediction the PFC and the
    stability ceiling use equals the simulator's beta (unequal legs: the body's roll
    relative to the terrain enters the gyroscopic moment)."""
    T = 0.02
    t = np.arange(0.0, 6.0, T)
    l = 1.2 * t
    x, y, yaw = 5 * np.sin(l / 5), 5 - 5 * np.cos(l / 5), l / 5
    roll, pitch, h = 0.2 * np.sin(2 * l), 0.1 * np.cos(1.3 * l), 0.1 * np.sin(l)
    d1, d2 = np.full_like(t, 0.5), np.full_like(t, 0.7)
    m = terrain_motion(x, y, yaw, h, roll, pitch, T, ROBOT.inertia_kg_m2, CONTACT)
    p, Rm, a, om, omd = robot_motion(m["body"], d1, d2, L)
    f, eta = motion_wrench(Rm, a, om, omd, ROBOT.mass_kg, ROBOT.inertia_kg_m2)
    _, _, dg_sim, beta_sim = tipover_angles(f, eta, d1, d2, L)
    _, dg, beta = terrain_tipover(d1, d2, terrain_terms(m), L, ROBOT.mass_kg)
    # The same motion, the legs fixed: equal at every sample, ends included.
    assert np.abs(beta - beta_sim).max() < 1e-10
    assert np.abs(dg - dg_sim).max() < 1e-10
    # The body rides the effective plane: the pose is the paper's kinematics on it.
    pe, Re = pose(x, y, yaw, m["body"]["h"], m["body"]["roll"], m["body"]["pitch"], d1, d2, L)
    assert np.abs(p - pe).max() < 1e-12 and np.abs(Rm - Re).max() < 1e-12
    inner = slice(10, -10)
    # ... and the terrain's motion matters: gravity alone would be off by degrees.
    g1s = np.arctan(0.5 / d1) + roll + relative_roll(d1, d2, L)
    g2s = np.arctan(0.5 / d2) - roll - relative_roll(d1, d2, L)
    assert np.degrees(np.abs(np.minimum(g1s, g2s) - beta_sim)[inner]).max() > 1.0
