"""`aamr simulate`: closed loops of the baselines, the saturation invariants, Table 1."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aamr_pipeline.config import load_named
from aamr_pipeline.control.controllers import Context
from aamr_pipeline.control.registry import CONTROLLERS
from aamr_pipeline.ingest.run import run_ingest
from aamr_pipeline.model.run import run_model
from aamr_pipeline.simulate.run import run_simulate, simulate_one
from tests.conftest import BUNDLED, aamr, synth_lib

CFG = load_named("aamr")
CCFG = load_named("controllers")


@pytest.fixture(scope="module")
def soergel_sim(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("sim")
    run_ingest(BUNDLED, run, CFG)
    run_model(run, CFG)
    run_simulate(run, CFG, CCFG)
    return run


def test_soergel_table_1_shape(soergel_sim):
    s = json.loads((soergel_sim / "simulate" / "summary.json").read_text())["controllers"]
    assert set(s) == set(CONTROLLERS)  # std, P and PFC
    assert 15.0 <= s["std"]["roll_max_deg"] <= 17.0  # the terrain's roll peak
    assert s["std"]["dh_max_m"] < 1e-12
    assert s["p-orientation"]["roll_max_deg"] < s["std"]["roll_max_deg"]
    assert s["p-stability"]["beta_min_deg"] > s["std"]["beta_min_deg"]
    assert s["p-stability"]["dgamma_max_deg"] < s["std"]["dgamma_max_deg"]
    assert s["p-stability"]["stability_increment_pct"] > 0
    for name in CONTROLLERS:
        assert s[name]["u_max_abs_m_s"] <= 0.10 + 1e-12
    ts = pd.read_parquet(soergel_sim / "simulate" / "timeseries.parquet")
    for col in (
        "controller",
        "t",
        "l",
        "d1",
        "d2",
        "u1",
        "u2",
        "h",
        "roll",
        "pitch",
        "gamma1",
        "gamma2",
        "dgamma",
        "beta",
        "cost",
        "solve_s",
        "coincident",
    ):
        assert col in ts.columns
    assert np.allclose(np.diff(ts[ts.controller == "std"].t), 0.02)
    man = json.loads((soergel_sim / "simulate" / "manifest.json").read_text())
    assert man["orthonormal_error_max"] < 1e-12


def test_slope_p_orientation_settles(tmp_path):
    ds = tmp_path / "slope"
    synth_lib(ds, scenario="slope", seed=3, length_m=6.0, cross_slope_deg=10.0)
    run = tmp_path / "run"
    run_ingest(ds, run, CFG)
    run_model(run, CFG, window=(0.0, 6.0))
    run_simulate(run, CFG, CCFG, ["std", "p-orientation"], window=(0.0, 6.0))
    ts = pd.read_parquet(run / "simulate" / "timeseries.parquet")
    p = ts[ts.controller == "p-orientation"]
    late = p[p.l > 4.0]
    assert np.degrees(np.abs(late.roll)).max() < 0.5
    assert np.abs(late.h - 0.6).max() < 0.005
    std = ts[ts.controller == "std"]
    assert np.isclose(np.degrees(std.roll).mean(), 10.0, atol=0.3)


@given(st.lists(st.floats(-0.35, 0.35), min_size=3, max_size=8), st.floats(0.5, 3.0))
@settings(max_examples=6, deadline=None)
def test_commands_respect_actuator_speed_and_stroke(knots, speed):
    """Whatever the terrain, |u| <= u_max and the legs stay in their stroke."""
    robot = CFG.robot
    T = 0.02
    t = np.arange(0, 6, T)
    l = speed * t
    pl = np.linspace(0, l[-1] + 1, len(knots))
    roll = np.interp(l, pl, knots)
    ctx = Context(
        T=T,
        robot=robot,
        t=t,
        l=l,
        yaw=np.zeros_like(t),
        preview_l=pl,
        preview_h=np.zeros_like(pl),
        preview_roll=np.asarray(knots),
        preview_pitch=np.zeros_like(pl),
    )
    plant = {
        "x": l,
        "y": np.zeros_like(l),
        "yaw": np.zeros_like(l),
        "h": np.zeros_like(l),
        "roll": roll,
        "pitch": np.zeros_like(l),
    }
    for name in CONTROLLERS:
        s = simulate_one(name, ctx, plant, robot, CCFG)
        assert np.abs(s["u1"]).max() <= robot.u_max_m_s + 1e-12
        assert np.abs(s["u2"]).max() <= robot.u_max_m_s + 1e-12
        d = np.concatenate([s["d1"], s["d2"]])
        assert d.min() >= robot.stroke_min_m - 1e-12 and d.max() <= robot.stroke_max_m + 1e-12
        assert np.allclose(np.diff(s["d1"]), T * s["u1"][:-1])


def test_plant_truth_and_cli(soergel_sim):
    proc = aamr(
        "simulate", str(soergel_sim), "--plant", "truth", "--controllers", "std,p-orientation"
    )
    assert "Table 1" in proc.stderr and "p-orientation" in proc.stderr
    s = json.loads((soergel_sim / "simulate" / "summary.json").read_text())
    assert s["plant"] == "truth" and set(s["controllers"]) == {"std", "p-orientation"}
    bad = aamr("simulate", str(soergel_sim), "--controllers", "std,pid", check=False)
    assert bad.returncode == 2 and "pid" in bad.stderr


def test_missing_model_is_refused(tmp_path):
    proc = aamr("simulate", str(tmp_path), check=False)
    assert proc.returncode == 2 and "missing" in proc.stderr and "aamr ingest" in proc.stderr


def test_stability_ceiling_from_the_cli(soergel_sim):
    proc = aamr(
        "simulate", str(soergel_sim), "--controllers", "std,p-stability", "--ceiling-cm", "5"
    )
    assert "stability ceiling" in proc.stderr
    s = json.loads((soergel_sim / "simulate" / "summary.json").read_text())
    c = s["ceiling"]
    assert c["dh_max_m"] == 0.05 and 0.0 <= c["l_m"] <= 13.4
    # std is one of the controllers the ceiling bounds; p-stability stays within 5 cm here.
    assert s["controllers"]["std"]["beta_min_deg"] <= c["beta_min_deg"] + 1e-9
    assert s["controllers"]["p-stability"]["dh_max_m"] <= 0.05
    assert s["controllers"]["p-stability"]["beta_min_deg"] <= c["beta_min_deg"] + 1.0
    aamr("report", str(soergel_sim))
    md = (soergel_sim / "report" / "report.md").read_text()
    assert f"beta above {c['beta_min_deg']:.1f} deg" in md
    bad = aamr("simulate", str(soergel_sim), "--ceiling-cm", "-1", check=False)
    assert bad.returncode == 2 and "--ceiling-cm" in bad.stderr
