"""The legs' actuators with an acceleration limit (robot.actuator): the trapezoidal ramp
against its closed form, the paper's plant as its limit, a leg accelerating on flat
ground shifting beta by the amount written out here, and the tyres' plant keeping
Newton's law with the legs accelerating."""

from __future__ import annotations

import math

import numpy as np

from aamr_pipeline.config import AamrConfig, load_named
from aamr_pipeline.robot import actuator
from aamr_pipeline.simulate.core import evaluate

BASE = load_named("aamr")
T = 0.02
G = 9.81


def config(model="per-mode", a_max=1.0) -> AamrConfig:
    d = BASE.model_dump()
    d["robot"]["a_max_m_s2"] = a_max
    if model == "tyres":
        d["contact"] = {"model": "tyres", "path_window_s": 0.5}
    return AamrConfig.model_validate(d)


def flat(K: int, speed=1.5) -> dict:
    t = np.arange(K) * T
    z = np.zeros(K)
    return {"x": speed * t, "y": z, "yaw": z, "h": z, "roll": z, "pitch": z, "l": speed * t}


def test_the_ramp_is_its_closed_form_and_the_paper_plant_is_its_limit():
    """From rest under u = 0.1 m/s at 1 m/s^2 the rate reaches the command after 0.1 s
    (5 steps) and the position is a t^2 / 2 until then; without a limit (a huge one)
    a step is d + T u; the half-substep profile meets the steps and its rate is the
    derivative of its position."""
    K = 10
    u = np.zeros((K, 2))
    u[:, 0] = 0.1
    d, v = actuator.run([0.6, 0.6], u, 1.0, T, 0.3, 0.9)
    t = np.arange(K) * T
    ramp = t <= 0.1 + 1e-12
    np.testing.assert_allclose(d[ramp, 0], 0.6 + 0.5 * t[ramp] ** 2, atol=1e-12)
    np.testing.assert_allclose(d[~ramp, 0], 0.6 + 0.005 + 0.1 * (t[~ramp] - 0.1), atol=1e-12)
    np.testing.assert_allclose(v[:, 0], np.minimum(t, 0.1), atol=1e-12)
    assert (d[:, 1] == 0.6).all() and (v[:, 1] == 0.0).all()
    dn, vn = actuator.step([0.6], [0.05], [-0.1], 1e9, T)
    np.testing.assert_allclose([dn[0], vn[0]], [0.6 - 0.1 * T, -0.1], atol=1e-9)
    n = 4
    pos, rate, acc = actuator.profile(d[:, 0], v[:, 0], u[:, 0], 1.0, T, n)
    np.testing.assert_allclose(pos[:: 2 * n], d[:, 0], atol=1e-12)
    h = T / (2 * n)
    np.testing.assert_allclose(np.diff(pos) / h, 0.5 * (rate[1:] + rate[:-1]), atol=1e-9)
    assert set(np.round(acc[: 2 * n * 5], 12)) == {1.0} and not acc[2 * n * 5 :].any()


def beta_closed_form(a: float, d=0.6, L=1.0, M=100.0, Ix=8.42) -> float:
    """beta of the body at rest on level ground, legs at d, leg 1 (left) accelerating
    outward at a from rest: the CM rises at a / 2 (h_R = (d1 + d2) / 2), so the force is
    f = (0, 0, -M (g + a / 2)); the body rolls at rho'' = a / L, so the moment is
    eta = -I_xx a / L about x. Eq 10 per leg (p = (0, +-L/2, -d), axis +-x):
    f* = f + eta (0, p_z, -p_y) / |p|^2, gamma the angle between f* and p."""
    fz, eta = -M * (G + 0.5 * a), -Ix * a / L
    gammas = []
    for py in (0.5 * L, -0.5 * L):
        p = np.array([py, -d])
        p2 = p @ p
        fs = np.array([eta * -d / p2, fz - eta * py / p2])
        gammas.append(math.acos(fs @ p / math.hypot(*fs) / math.sqrt(p2)))
    return min(gammas)


def test_a_leg_accelerating_on_level_ground_shifts_beta_by_the_closed_form():
    """Level ground, the legs at rest at 0.6 m, leg 1 commanded out at 0.1 m/s with a
    1 m/s^2 limit: at the first step (rate 0, acceleration the limit) beta is the closed
    form's, 0.46 deg below the quasi-static atan(0.5 / 0.6); without the legs' dynamics
    it is that atan."""
    cfg = config()
    K = 12
    u = np.zeros((K, 2))
    u[:, 0] = 0.1
    d, v = actuator.run([0.6, 0.6], u, 1.0, T, 0.3, 0.9)
    tr = flat(K)
    ev = evaluate(tr, d[:, 0], d[:, 1], cfg.robot, cfg.contact, T, legs=(v, u))
    still = evaluate(tr, d[:, 0], d[:, 1], cfg.robot, cfg.contact, T)
    b0 = math.atan(0.5 / 0.6)
    want = beta_closed_form(1.0)
    assert abs(math.degrees(want - b0) + 0.46) < 0.01
    assert abs(ev["beta"][0] - want) < 1e-6
    assert abs(still["beta"][0] - b0) < 1e-9
    # Once the rate holds (from 0.1 s) the legs' dynamics add nothing but the rate's
    # own second-order terms: beta agrees with the quasi-static legs' to 1e-4 rad.
    assert np.max(np.abs(ev["beta"][7:-1] - still["beta"][7:-1])) < 1e-4


def test_the_tyre_plant_keeps_newton_with_the_legs_accelerating():
    """On level ground with both legs ramping (leg 1 out, leg 2 in, at 1 m/s^2 to
    0.1 m/s) the tyres' vertical forces less the weight are M times the CM's vertical
    acceleration (central differences of z = h + cos(roll) cos(pitch) h_R) to 5 % of
    the largest: the legs push the plane, not the CM. With the legs taken as
    quasi-static in the plant this fails (the plane would not move)."""
    cfg = config("tyres")
    K = 60
    u = np.zeros((K, 2))
    u[:30, 0], u[:30, 1] = 0.1, -0.1
    u[30:, 0], u[30:, 1] = -0.1, 0.1
    d, v = actuator.run([0.6, 0.6], u, 1.0, T, 0.3, 0.9)
    ev = evaluate(flat(K), d[:, 0], d[:, 1], cfg.robot, cfg.contact, T, legs=(v, u))
    r = ev.ride
    assert r is not None
    z = r["heave"]["q"] + np.cos(r["roll"]["q"]) * np.cos(r["pitch"]["q"]) * r["h_r_m"]
    acc = (z[2:] - 2 * z[1:-1] + z[:-2]) / T**2
    net = r["force_n"][1:-1].sum(axis=1) / cfg.robot.mass_kg - G
    assert np.max(np.abs(net)) > 0.05  # the plane does move
    np.testing.assert_allclose(acc, net, atol=0.05 * np.max(np.abs(net)))
    # ...and the plane's roll answers the legs' relative roll: it turns against rho.
    assert np.max(np.abs(r["roll"]["q"])) > 1e-4
