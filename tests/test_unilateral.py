"""The unilateral plant (robot.unilateral, [contact] model = "tyres"): its linear limit
against robot.tyres' exact modes, the static loads on a tilt against the lever rule
written out here, a tilt beyond the tip angle, and the bundled sample driven faster."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from aamr_pipeline.along import enveloped_planes, terrain_along
from aamr_pipeline.config import AamrConfig, load_named
from aamr_pipeline.robot.contact import effective_plane
from aamr_pipeline.robot.unilateral import legs_linear, ride, substeps
from aamr_pipeline.rundir import read_truth_planes
from aamr_pipeline.simulate.core import evaluate, summarise, time_grid
from aamr_pipeline.simulate.events import plant_events
from tests.conftest import BUNDLED

BASE = load_named("aamr")
T = 0.02


def tyres_config(k=50_000.0, c=220.0) -> AamrConfig:
    d = BASE.model_dump()
    d["contact"] = {"model": "tyres", "path_window_s": 0.5}
    d["tyres"] = {"stiffness_n_m": k, "damping_n_s_m": c, "unloaded_radius_m": 0.15}
    return AamrConfig.model_validate(d)


def ride_on(cfg, h, roll, pitch, state0=None, d=0.6):
    K = len(h)
    tm = cfg.contact.tyres
    legs = legs_linear(np.full(K, d), np.full(K, d), substeps(tm, cfg.robot.mass_kg, T), 1.0)
    return ride(h, roll, pitch, T, tm, cfg.robot, legs, state0)


def test_small_motions_are_the_linear_modes():
    """A 0.1 deg roll ramp, a 0.4 mm heave step and a 0.1 deg pitch ramp: the plant on
    its wheels equals robot.tyres' exact linear response (robot.contact.follow) to
    within 1 % of each mode's peak (what is left is the geometry's second order)."""
    cfg = tyres_config()
    t = np.arange(200) * T
    roll = np.radians(0.1) * np.clip((t - 0.5) / 0.1, 0, 1)
    h = 0.0004 * np.clip((t - 1.5) / 0.04, 0, 1)
    pitch = np.radians(0.1) * np.clip((t - 2.5) / 0.1, 0, 1)
    got = ride_on(cfg, h, roll, pitch)
    want = effective_plane(h, roll, pitch, T, cfg.contact)
    assert got["steps"] == 200 and (got["off"] == 0).all()
    for m in ("heave", "roll", "pitch"):
        for key in ("q", "qd"):
            peak = np.max(np.abs(want[m][key]))
            assert np.max(np.abs(got[m][key] - want[m][key])) < 0.01 * peak, (m, key)


@pytest.mark.parametrize("tilt_deg", [20.0, 35.0])
def test_static_loads_on_a_tilt_follow_the_lever_rule(tilt_deg):
    """At rest on a plane rolled by phi (terrain held), the body leans to q and its
    weight, at h_R above the wheels' plane, is shared by the wheel lines +-L/2 apart:
    F_left = M g / 2 (1 - 2 h_R tan q / L) (moments about the plane's midpoint, forces
    vertical, arms L/2 cos q and h_R sin q)."""
    cfg = tyres_config()
    K = 150
    roll = np.full(K, math.radians(tilt_deg))
    got = ride_on(cfg, np.zeros(K), roll, np.zeros(K))
    q = got["roll"]["q"][-1]
    assert q > roll[0]  # gravity leans it beyond the terrain
    F = got["force_n"][-1]
    left = F[[0, 2]].sum()
    M, g = cfg.robot.mass_kg, 9.81
    assert left == pytest.approx(0.5 * M * g * (1.0 - 2.0 * 0.6 * math.tan(q)), rel=1e-4)
    assert F.sum() == pytest.approx(M * g, rel=1e-6)
    assert got["off"].sum() == 0


def test_placed_beyond_the_tip_angle_it_lifts_and_tips_about_the_low_edge():
    """Placed at rest on a plane rolled 45 deg, beyond atan(L / 2 h_R) = 39.8 deg: the
    uphill (left) wheels lift, the body turns about the right wheels and goes over; at
    35 deg (the test above) every wheel stays down."""
    cfg = tyres_config()
    K = 150
    roll = np.full(K, math.radians(45.0))
    state0 = (np.array([0.0, roll[0], 0.0]), np.zeros(3))
    r = ride_on(cfg, np.zeros(K), roll, np.zeros(K), state0)
    assert r["steps"] < K  # the plane turned past a quarter turn: the integration stopped
    t = np.arange(K) * T
    from aamr_pipeline.frames import euler_to_matrix

    R = euler_to_matrix(r["roll"]["q"], r["pitch"]["q"], np.zeros(K))
    d = np.full(K, 0.6)
    ev = plant_events(t, 0.03 * np.arange(K), r, R, d, d, cfg.robot, r["wheels"])
    # The uphill tyres, placed at their static deflection, unload within a step or two.
    assert ev["lift_off"]["t_s"] <= 2 * T
    assert set(ev["lift_off"]["wheels"]) == {"front left", "rear left"}
    assert ev["lift_off"]["edge"] == "right"
    assert ev["tip_over"]["edge"] == "right" and ev["end"] <= r["steps"]


def bundled_at(speed: float, cfg):
    """The bundled sample's true terrain driven at ``speed`` times its speed (the
    trajectory's times divided by it), std legs (d = d0)."""
    traj = pd.read_parquet(BUNDLED / "truth" / "trajectory.parquet")
    traj["t"] = traj.t.iloc[0] + (traj.t - traj.t.iloc[0]) / speed
    planes = enveloped_planes(
        read_truth_planes(Path(BUNDLED / "truth" / "planes.parquet")), cfg.contact.patch_m()
    )
    t = time_grid(traj, (0.0, 13.4), T)
    pt = terrain_along(t, traj, planes)
    d = np.full(t.size, 0.6)
    ev = evaluate(pt, d, d, cfg.robot, cfg.contact, T)
    events = plant_events(t, pt["l"], ev.ride, ev.R, d, d, cfg.robot, ev.ride["wheels"])
    end = events.pop("end")
    for k in ("h", "roll", "dgamma", "beta"):
        ev[k][end:] = np.nan
    s = {**ev.series, "u1": np.zeros(t.size), "u2": np.zeros(t.size), "solve_s": np.zeros(t.size)}
    return summarise({"std": {**s, "events": events}}, cfg.robot)["std"], end, t.size


def test_the_sample_driven_at_twice_its_speed_lifts_a_wheel_and_tips_over():
    """At twice the speed (3 m/s) the wheels leave the ground and the body goes over
    before the end of the window, the run says when, where and about which edge; at a
    quarter of it the same tyres carry the body through. The cited stiffness with heave
    damping ratio 0.5 (c = 0.5 sqrt(4 k M) / 2 per wheel): the default damping (0.1)
    tips it at a quarter of the speed too, on the bank's pitch."""
    cfg = tyres_config(c=0.5 * math.sqrt(4 * 50_000.0 * 100.0) / 2)
    fast, end, K = bundled_at(2.0, cfg)
    assert fast["lift_off"] is not None and fast["lift_off"]["wheels"]
    assert fast["tipped_over"] and fast["tip_over"]["edge"] in ("left", "right", "front", "rear")
    assert fast["lift_off"]["t_s"] <= fast["tip_over"]["t_s"]
    assert 9.0 < fast["tip_over"]["l_m"] < 12.0  # at the bank (the crest at l = 10.3 m)
    assert end < K and fast["lift_episodes"]
    slow, end, K = bundled_at(0.25, cfg)
    assert not slow["tipped_over"] and end == K and slow["beta_min_deg"] > 0.0
