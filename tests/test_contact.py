"""The contact model (robot.contact): each mode against the closed-form response of a
base-excited second-order system, and the body's rates against analytic motions."""

from __future__ import annotations

import numpy as np
import pytest

from aamr_pipeline.config import ContactConfig
from aamr_pipeline.robot.contact import (
    body_motion,
    effective_plane,
    follow,
    mode_state,
    rotation_rates,
)

T = 0.02


def base_excited_step(t, f_hz: float, zeta: float):
    """x(t) of x'' + 2 zeta w x' + w^2 x = w^2 u + 2 zeta w u' for a unit step u at t = 0
    (closed form: the step response of w^2 / (s^2 + 2 zeta w s + w^2) plus 2 zeta w times
    its impulse response)."""
    w = 2 * np.pi * f_hz
    wd = w * np.sqrt(1 - zeta**2)
    ex = np.exp(-zeta * w * t)
    step = 1 - ex * (np.cos(wd * t) + zeta * w / wd * np.sin(wd * t))
    impulse = ex * np.sin(wd * t) / wd
    return step + 2 * zeta * w * impulse


@pytest.mark.parametrize("f_hz, zeta", [(2.4, 0.4), (3.0, 0.2), (1.0, 0.7)])
def test_step_in_terrain_roll_overshoots_and_settles_as_the_closed_form(f_hz, zeta):
    """A 10 deg step of the terrain roll (over one 1 ms sample, so nearly a step): the
    effective plane's overshoot and 2 % settling time are those of the closed form."""
    dt = 0.001
    t = np.arange(0.0, 6.0, dt)
    step = np.radians(10.0)
    q = np.where(t >= 1.0, step, 0.0)
    q_e, _, _, _, _ = follow(q, dt, f_hz, zeta)
    after = t >= 1.0
    tau = t[after] - 1.0
    # The sampled step is a ramp over the sample before t = 1 s: compare with the closed
    # form from the ramp's midpoint, to the step response's change over half a sample.
    ref = step * base_excited_step(tau + 0.5 * dt, f_hz, zeta)
    assert np.abs(q_e[after] - ref).max() < 0.01 * step
    overshoot = q_e.max() / step - 1
    ref_overshoot = ref.max() / step - 1
    assert abs(overshoot - ref_overshoot) < 2e-3
    assert overshoot > 0.0  # base excitation overshoots even when well damped

    def settling(x):
        outside = np.flatnonzero(np.abs(x / step - 1) > 0.02)
        return tau[outside[-1]] if outside.size else 0.0

    assert abs(settling(q_e[after]) - settling(ref)) < 0.01


def test_ramp_then_hold_response_is_exact():
    """A terrain roll that ramps at r for 0.5 s, then holds: during the ramp the deviation
    settles to zero (relative damping tracks a ramp), and after the stop it is the free
    oscillation e(t) = (r / wd) exp(-zeta w t) sin(wd t); rates and accelerations too."""
    f_hz, zeta = 2.4, 0.4
    w = 2 * np.pi * f_hz
    wd = w * np.sqrt(1 - zeta**2)
    t = np.arange(0.0, 8.0, T)
    r = np.radians(20.0)  # rad/s
    q = r * np.clip(t - 1.0, 0.0, 4.0)  # a long ramp, so it is tracked before the stop
    q_e, qd, qdd, e, _ = follow(q, T, f_hz, zeta)
    assert abs(e[int(4.9 / T)]) < 1e-6  # tracked at the end of the ramp
    after = t > 5.0 + 1e-9
    s = t[after] - 5.0
    ref_e = r / wd * np.exp(-zeta * w * s) * np.sin(wd * s)
    assert np.abs(e[after] - ref_e).max() < 1e-10

    def ref_ed(s):
        return r * np.exp(-zeta * w * s) * (np.cos(wd * s) - zeta * w / wd * np.sin(wd * s))

    assert np.abs(qd[after] - ref_ed(s)).max() < 1e-9  # the terrain is at rest: q_e' = e'
    # The acceleration at a sample: the exact mean over the two steps around it.
    inner = after & (t > 5.0 + 1.5 * T) & (t < t[-1] - T)
    si = t[inner] - 5.0
    ref_mean = (ref_ed(si + T) - ref_ed(si - T)) / (2 * T)
    assert np.abs(qdd[inner] - ref_mean).max() < 1e-8
    # The analytic overshoot after the stop (sampled finely enough to catch the peak).
    dt = 0.0005
    tf = np.arange(0.0, 8.0, dt)
    ef = follow(r * np.clip(tf - 1.0, 0.0, 4.0), dt, f_hz, zeta)[3]
    t_peak = np.arctan2(np.sqrt(1 - zeta**2), zeta) / wd
    peak = r / wd * np.exp(-zeta * w * t_peak) * np.sin(wd * t_peak)
    assert abs(ef.max() - peak) < 1e-4 * peak
    assert abs(tf[np.argmax(ef)] - 5.0 - t_peak) <= dt


def test_going_on_from_a_state_equals_the_whole_response():
    """Cutting the input at any sample and going on from mode_state gives the same
    response (what the PFC does when the sensor preview holds a plane)."""
    contact = ContactConfig()
    rng = np.random.default_rng(2)
    n = 300
    terrain = {
        "h": np.cumsum(rng.normal(0, 0.002, n)),
        "roll": np.cumsum(rng.normal(0, 0.003, n)),
        "pitch": np.cumsum(rng.normal(0, 0.002, n)),
    }
    whole = effective_plane(terrain["h"], terrain["roll"], terrain["pitch"], T, contact)
    for k in (1, 57, 200):
        st = mode_state(whole, terrain, k, T)
        part = effective_plane(
            terrain["h"][k:], terrain["roll"][k:], terrain["pitch"][k:], T, contact, st
        )
        for m in ("heave", "roll", "pitch"):
            for key in ("q", "qd"):
                assert np.allclose(part[m][key], whole[m][key][k:], atol=1e-12, rtol=0)
            # The acceleration is the mean over the steps around a sample: the part's
            # first sample has only the step after it.
            assert np.allclose(part[m]["qdd"][1:], whole[m]["qdd"][k + 1 :], atol=1e-9, rtol=0)


def test_rotation_rates_match_finite_differences_of_the_rotation():
    from aamr_pipeline.frames import euler_to_matrix
    from aamr_pipeline.robot.model import body_rates

    t = np.arange(0.0, 3.0, 0.001)
    roll, pitch, yaw = 0.3 * np.sin(2 * t), 0.2 * np.cos(1.5 * t), 0.7 * t + 0.2 * np.sin(t)
    d1 = lambda a: np.gradient(a, 0.001)  # noqa: E731
    omega, omega_dot = rotation_rates(
        roll, pitch, yaw, d1(roll), d1(pitch), d1(yaw), d1(d1(roll)), d1(d1(pitch)), d1(d1(yaw))
    )
    om_fd, omd_fd = body_rates(euler_to_matrix(roll, pitch, yaw), 0.001)
    inner = slice(10, -10)
    assert np.abs(omega - om_fd)[inner].max() < 1e-5
    assert np.abs(omega_dot - omd_fd)[inner].max() < 1e-3


def test_a_stiff_contact_follows_a_smooth_motion_exactly():
    """A terrain rolling at constant acceleration a: once the start's transient has
    decayed, the effective plane's acceleration is the terrain's, a."""
    contact = ContactConfig(roll_hz=10.0, roll_damping_ratio=0.7)
    t = np.arange(0.0, 3.0, T)
    a = 0.5
    z = np.zeros_like(t)
    b = body_motion(t, z, z, z, 0.5 * a * t**2, z, T, contact)
    late = (t > 1.5) & (t < t[-1] - T)
    assert np.allclose(b["modes"]["roll"]["qdd"][late], a, atol=1e-6)


@pytest.mark.parametrize("n", [1, 2, 3, 57, 400])
@pytest.mark.parametrize("state0", [(0.0, 0.0), (0.01, -0.2)])
@pytest.mark.parametrize("rate_before", [None, 0.3])
def test_the_compiled_response_equals_the_numpy_one(n, state0, rate_before):
    """follow (one compiled pass) against follow_reference (NumPy, the filter and the
    free response as matrices) on a random terrain: every output to 1e-12."""
    from aamr_pipeline.robot.contact import follow_reference

    q = np.cumsum(np.random.default_rng(n).normal(0.0, 0.01, n))
    got = follow(q, 0.02, 6.0, 0.4, state0, rate_before)
    want = follow_reference(q, 0.02, 6.0, 0.4, state0, rate_before)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_the_compiled_response_is_one_specialisation():
    """A mode at rest and a mode in motion, a rate before or none, any length: the
    compiled recursion is called with one argument type each time, so it is compiled
    (or loaded from numba's cache) once and never again in a timed step."""
    from aamr_pipeline.robot.recursion import _follow

    q = np.linspace(0.0, 0.1, 30)
    for state0 in ((0.0, 0.0), (0.01, -0.2)):
        for rate_before in (None, 0.3):
            follow(q, 0.02, 6.0, 0.4, state0, rate_before)
            follow(q[:2], 0.02, 6.0, 0.4, state0, rate_before)
    assert len(_follow.signatures) == 1, _follow.signatures
