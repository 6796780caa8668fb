"""The truth of theta(l) (synth.truth): exact on surfaces with a closed-form answer,
in agreement with the model stage's grid solver as its grid is refined, and
independent of the model stage's code."""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from aamr_pipeline.synth.truth import (
    footprint_lattice,
    least_squares_planes,
    plane_attitude,
    true_planes,
    true_wheel_contacts,
)
from tests.conftest import ROOT

WHEELS = [[0.15, 0.50], [0.15, -0.50], [-0.15, 0.50], [-0.15, -0.50]]
R, W = 0.15, 0.10


def plane(z0, gx, gy):
    """z = z0 + gx x + gy y (ENU)."""
    return lambda x, y: z0 + gx * np.asarray(x) + gy * np.asarray(y)


# ----------------------------------------------------------------------------- analytic
def test_flat_ground_is_touched_under_the_axle():
    x, y, yaw = np.array([0.0, 3.2]), np.array([0.0, -1.7]), np.array([0.0, 2.5])
    planes, c = true_planes(plane(0.37, 0.0, 0.0), x, y, yaw, WHEELS, R, W)
    assert np.allclose(c.z, 0.37, atol=1e-12)
    assert np.allclose(c.u, 0.0, atol=1e-12)
    assert c.valid.all() and planes.valid.all()
    assert np.allclose(planes.h, 0.37, atol=1e-12)
    assert np.allclose([planes.roll, planes.pitch, planes.nx, planes.ny], 0.0, atol=1e-12)
    assert np.allclose(planes.nz, 1.0, atol=1e-12)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.4])
def test_inclined_plane_in_closed_form(yaw):
    """On z = z0 + g . p a disc of radius r touches where the slope along the heading
    g_u is tangent to it, u = r g_u / sqrt(1 + g_u^2), and the uphill edge of its tyre,
    v = sign(g_v) w/2: every contact is z(centre) + |g_v| w/2 + r (sqrt(1 + g_u^2) - 1),
    the same offset for every wheel, so the plane has the ground's slopes."""
    gx, gy, z0 = 0.21, -0.33, 1.5
    x0, y0 = np.array([2.0]), np.array([-1.0])
    planes, c = true_planes(plane(z0, gx, gy), x0, y0, np.array([yaw]), WHEELS, R, W)
    gu = gx * np.cos(yaw) + gy * np.sin(yaw)
    gv = -gx * np.sin(yaw) + gy * np.cos(yaw)
    lift = abs(gv) * W / 2 + R * (np.sqrt(1 + gu**2) - 1)
    assert np.allclose(c.u, R * gu / np.sqrt(1 + gu**2), atol=1e-5)
    assert np.allclose(c.v, np.sign(gv) * W / 2, atol=0)
    assert np.allclose(c.z, plane(z0, gx, gy)(c.x, c.y) + lift, atol=1e-10)
    assert np.allclose(planes.h, plane(z0, gx, gy)(x0, y0) + lift, atol=1e-10)
    # roll = atan2(-n_y', sqrt(n_x'^2 + n_z'^2)) and pitch = atan2(n_x', n_z') with
    # n' = (-g_u, -g_v, 1)/|.|: roll = atan(g_v / sqrt(1 + g_u^2)), pitch = -atan(g_u).
    assert np.allclose(planes.roll, np.arctan(gv / np.sqrt(1 + gu**2)), atol=1e-10)
    assert np.allclose(planes.pitch, -np.arctan(gu), atol=1e-10)
    n = np.array([-gx, -gy, 1.0]) / np.sqrt(1 + gx**2 + gy**2)
    assert np.allclose([planes.nx[0], planes.ny[0], planes.nz[0]], n, atol=1e-10)


def test_cross_slope_gives_its_roll_and_a_rising_plane_a_negative_pitch():
    """The signs of ARCHITECTURE.md: roll > 0 lifts the left side, pitch > 0 lowers the
    nose (heading east: x forward, y left)."""
    one = (np.zeros(1), np.zeros(1), np.zeros(1))
    left_up, _ = true_planes(plane(0.0, 0.0, np.tan(0.2)), *one, WHEELS, R, W)
    nose_up, _ = true_planes(plane(0.0, np.tan(0.1), 0.0), *one, WHEELS, R, W)
    assert np.isclose(left_up.roll[0], 0.2, atol=1e-10) and abs(left_up.pitch[0]) < 1e-12
    assert np.isclose(nose_up.pitch[0], -0.1, atol=1e-10) and abs(nose_up.roll[0]) < 1e-12


def test_disc_rests_on_the_edge_of_a_step():
    """A step of height H at d ahead of the axle (d < r, not on the lattice): the rim
    touches the edge, centre H + sqrt(r^2 - d^2), contact that minus r."""
    H, d = 0.05, 0.0813
    step = lambda x, y: np.where(np.asarray(x) >= d, H, 0.0)  # noqa: E731
    c = true_wheel_contacts(step, [0.0], [0.0], [0.0], [[0.0, 0.0]], R, W)
    expected = H + np.sqrt(R**2 - d**2) - R
    assert abs(c.z[0, 0] - expected) < 5e-6  # the edge is approached to ~1 um along
    assert abs(c.u[0, 0] - d) < 5e-6
    # Heading the other way, the same edge is behind the axle.
    c = true_wheel_contacts(step, [0.0], [0.0], [np.pi], [[0.0, 0.0]], R, W)
    assert abs(c.z[0, 0] - expected) < 5e-6
    assert abs(c.u[0, 0] + d) < 5e-6


def test_disc_rests_on_a_log():
    """A log of radius Rc lying across the path on flat ground, its axis d ahead of the
    axle: the disc's centre is Rc + r from the axis, at sqrt((Rc + r)^2 - d^2) above it,
    touching the log at d r / (Rc + r) ahead."""
    Rc, d = 0.10, 0.12

    def log(x, y):
        dx = np.asarray(x) - d
        return np.sqrt(np.maximum(Rc**2 - dx**2, 0.0)) + 0.0 * np.asarray(y)

    c = true_wheel_contacts(log, [0.0], [0.0], [0.0], [[0.0, 0.0]], R, W)
    assert abs(c.z[0, 0] - (np.sqrt((Rc + R) ** 2 - d**2) - R)) < 1e-9
    assert abs(c.u[0, 0] - d * R / (Rc + R)) < 1e-5


def test_disc_bridges_a_trench():
    """A trench 10 cm wide under the axle: the disc rests on both rims, 5 cm either side,
    its centre sqrt(r^2 - 0.05^2) above them."""
    trench = lambda x, y: np.where(np.abs(np.asarray(x)) < 0.05, -0.3, 0.0)  # noqa: E731
    c = true_wheel_contacts(trench, [0.0], [0.0], [0.0], [[0.0, 0.0]], R, W)
    assert abs(c.z[0, 0] - (np.sqrt(R**2 - 0.05**2) - R)) < 5e-6
    assert abs(abs(c.u[0, 0]) - 0.05) < 5e-6


def test_tyre_rests_on_a_ridge_between_its_edges():
    """A ridge along the heading, its crest 1.83 cm left of the tyre's middle (between
    lattice nodes across): the tyre rests on the crest, under the axle."""
    crest = 0.0183

    def ridge(x, y):
        return 0.02 * np.exp(-0.5 * ((np.asarray(y) - crest) / 0.02) ** 2) + 0.0 * np.asarray(x)

    c = true_wheel_contacts(ridge, [0.0], [0.0], [0.0], [[0.0, 0.0]], R, W)
    assert abs(c.z[0, 0] - 0.02) < 1e-9
    assert abs(c.v[0, 0] - crest) < 1e-4 and abs(c.u[0, 0]) < 1e-5


def test_contacts_match_a_far_denser_brute_force_on_rough_ground():
    """On a random rough surface (bumps 0.2-1 m long, up to 2 cm high) with a bank, at
    headings oblique to the features, the defaults agree with a lattice 10 x denser
    along and 25 x across (refined the same way) to well under a micrometre, and never
    lie above it (every value is the surface's at a point of the footprint)."""
    rng = np.random.default_rng(4)
    k = rng.uniform(5, 25, (12, 2)) * rng.choice([-1, 1], (12, 2))
    amp, ph = rng.uniform(0.002, 0.02, 12), rng.uniform(0, 6, 12)

    def rough(x, y):
        x, y = np.asarray(x), np.asarray(y)
        # A bank 15 cm high rising over 0.45 m (with a continuous slope: see the module).
        z = 0.075 * (1.0 - np.cos(np.pi * np.clip((x - 1.0) / 0.45, 0.0, 1.0)))
        for (kx, ky), a, p in zip(k, amp, ph, strict=True):
            z = z + a * np.cos(kx * x + ky * y + p)
        return z

    n = 12
    x = np.linspace(0.7, 1.6, n)
    y, yaw = rng.uniform(-0.2, 0.2, n), rng.uniform(-0.3, 0.3, n)
    fast = true_wheel_contacts(rough, x, y, yaw, WHEELS, R, W)
    dense = true_wheel_contacts(
        rough, x, y, yaw, WHEELS, R, W, du_m=0.0005, dv_m=0.002, candidates=6
    )
    assert np.all(fast.z <= dense.z + 1e-9)
    assert np.abs(fast.z - dense.z).max() < 1e-7


def test_footprint_lattice_holds_the_axle_and_both_tyre_edges():
    u, v = footprint_lattice(0.15, 0.10, 0.005, 0.05)
    assert u.size % 2 == 1 and np.isclose(u[u.size // 2], 0.0) and np.diff(u).max() <= 0.005 + 1e-12
    assert np.allclose([u[0], u[-1]], [-0.15, 0.15]) and np.allclose(v, [-0.05, 0.0, 0.05])
    _, v0 = footprint_lattice(0.15, 0.0)
    assert np.array_equal(v0, [0.0])


def test_undefined_ground_makes_the_wheel_and_its_plane_invalid():
    hole = lambda x, y: np.where(np.asarray(x) > 0.4, np.nan, 0.0)  # noqa: E731
    planes, c = true_planes(hole, [0.0, 5.0], [0.0, 0.0], [0.0, 0.0], WHEELS, R, W)
    assert c.valid[0].all() and not c.valid[1].any()
    assert planes.valid.tolist() == [True, False]
    assert np.isnan(c.z[1]).all() and np.isnan([planes.h[1], planes.roll[1]]).all()


def test_least_squares_plane_of_four_contacts():
    rng = np.random.default_rng(1)
    z = rng.normal(0, 0.05, (5, 4))
    a, b, c = least_squares_planes(WHEELS, z)
    A = np.column_stack([np.asarray(WHEELS), np.ones(4)])
    coef = np.linalg.solve(A.T @ A, A.T @ z.T)  # the normal equations
    assert np.allclose([a, b, c], coef, atol=1e-12)
    exact = 0.1 * np.asarray(WHEELS)[:, 0] - 0.2 * np.asarray(WHEELS)[:, 1] + 0.3
    assert np.allclose(least_squares_planes(WHEELS, exact[None, :]), [[0.1], [-0.2], [0.3]])
    with pytest.raises(ValueError):
        least_squares_planes([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], np.zeros((1, 3)))


def test_plane_attitude_normal_is_the_body_z_axis():
    """With R = Rz(0) Ry(pitch) Rx(roll) (eq 8), the third column is the normal."""
    a, b = np.array([0.3, -0.1]), np.array([-0.2, 0.4])
    nx, ny, nz, roll, pitch = plane_attitude(a, b)
    sr, cr, sp, cp = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    assert np.allclose(np.stack([cr * sp, -sr, cr * cp]), np.stack([nx, ny, nz]), atol=1e-12)


# ----------------------------------------------------------------------------- model
@pytest.fixture(scope="module")
def orchard_lane():
    """A soergel-like lane (its roughness, a bank of the calibrated height) and the
    reference poses along a wavy path over l in [0, 13.4] m, with the exact truth."""
    from aamr_pipeline.synth.scenarios import ORCHARD
    from aamr_pipeline.synth.terrain import BankFeature, Lane, Roughness, TerrainModel

    lane = Lane(12.0, 6.0, 0.35)
    rough = Roughness.random(np.random.default_rng([7, 1]), n=40, rms_m=0.035)
    bank = BankFeature(amp_m=0.247, **ORCHARD["soergel"]["bank"])
    terrain = TerrainModel(lane, roughness=rough, bank=bank, half_width_m=3.0)
    s = np.arange(0.0, 13.4 + 1e-9, 0.02)
    phase = 2 * np.pi * (s - 7.0) / 30.0
    x, y = lane.to_enu(s, 0.25 * np.sin(phase))
    yaw = lane.azimuth + np.arctan(0.25 * 2 * np.pi / 30.0 * np.cos(phase))
    exact, _ = true_planes(terrain.height, x, y, yaw, WHEELS, R, W)
    assert exact.valid.all() and 15.5 < np.degrees(exact.roll.max()) < 16.5
    return terrain, x, y, yaw, exact


@pytest.mark.parametrize(
    ("cell", "roll_deg", "pitch_deg", "h_mm"),
    # Measured on this lane (max over the window): 2 cm (the grid of the truth before
    # synth.truth): 0.015 deg, 0.053 deg, 0.23 mm; 1 cm: 0.0041 deg, 0.019 deg,
    # 0.072 mm; 5 mm: 0.0014 deg, 0.0034 deg, 0.017 mm. Bounds are about twice those.
    [(0.02, 0.03, 0.1, 0.5), (0.01, 0.01, 0.04, 0.15), (0.005, 0.003, 0.008, 0.04)],
)
def test_truth_agrees_with_the_model_solver_on_a_fine_grid(
    orchard_lane, cell, roll_deg, pitch_deg, h_mm
):
    """The model stage's contacts (bilinear grid, disc sampled at the cell) and plane fit
    on a grid of the same analytic lane converge to the truth as the grid is refined."""
    from aamr_pipeline.frames import plane_angles
    from aamr_pipeline.model.contacts import fit_planes, wheel_contacts
    from aamr_pipeline.synth.terrain import GridSpec, sample_grid

    terrain, x, y, yaw, exact = orchard_lane
    spec = GridSpec.covering(terrain.lane, -2.0, 16.0, 1.5, cell)
    grid = sample_grid(terrain, spec, spec.window(x, y, 1.0))
    _, _, cz, ok = wheel_contacts(grid, x, y, yaw, WHEELS, R, W)
    h, normal, valid = fit_planes(WHEELS, cz, ok)
    roll, pitch = plane_angles(normal)
    assert valid.all()
    assert np.degrees(np.abs(roll - exact.roll)).max() < roll_deg
    assert np.degrees(np.abs(pitch - exact.pitch)).max() < pitch_deg
    assert np.abs(h - exact.h).max() * 1e3 < h_mm
    assert abs(np.degrees(roll.max() - exact.roll.max())) < roll_deg  # the bank's peak


# ----------------------------------------------------------------------------- independence
def test_truth_module_imports_nothing_of_the_pipeline():
    tree = ast.parse((ROOT / "aamr_pipeline" / "synth" / "truth.py").read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add("." * node.level + (node.module or ""))
    assert imported <= {"__future__", "collections.abc", "dataclasses", "numpy"}, imported


def test_truth_runs_with_the_model_stage_and_frames_unimportable():
    code = textwrap.dedent(
        """
        import sys
        for name in ("aamr_pipeline.model", "aamr_pipeline.model.contacts",
                     "aamr_pipeline.frames"):
            sys.modules[name] = None  # any import of them raises ImportError
        import numpy as np
        from aamr_pipeline.synth.truth import true_planes
        wheels = [[0.15, 0.5], [0.15, -0.5], [-0.15, 0.5], [-0.15, -0.5]]
        p, _ = true_planes(lambda x, y: 0.1 * y, [0.0], [0.0], [0.0], wheels, 0.15, 0.1)
        loaded = [m for m, v in sys.modules.items() if v is not None and
                  m.startswith("aamr_pipeline.") and m != "aamr_pipeline.synth.truth"]
        print(round(float(np.degrees(p.roll[0])), 6), sorted(loaded))
        """
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=False
    )
    assert proc.returncode == 0, proc.stderr
    roll, loaded = proc.stdout.split(" ", 1)
    assert float(roll) == round(float(np.degrees(np.arctan(0.1))), 6)
    assert loaded.strip() == "['aamr_pipeline.synth']"


def _imported_names(path) -> set[str]:
    tree = ast.parse(path.read_text())
    return {
        a.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) for a in node.names
    }


def test_generator_and_calibration_take_the_truth_from_synth_truth():
    """truth/planes.parquet and the bank calibration are computed by synth.truth, not
    by the model stage's contact, plane-fit or plane-angle functions."""
    for module in ("truth_files", "scenarios"):
        names = _imported_names(ROOT / "aamr_pipeline" / "synth" / f"{module}.py")
        assert "true_planes" in names, module
        shared = names & {"plane_sequence", "wheel_contacts", "fit_planes", "plane_angles"}
        assert not shared, (module, shared)


def test_bundled_truth_contacts_carry_its_planes():
    """truth/contacts.parquet holds the wheels under truth/planes.parquet: each wheel at
    its offset from the reference pose, and the least-squares plane through the four
    contact heights (numpy's lstsq here) is the stored theta(l)."""
    import pandas as pd

    truth = ROOT / "data" / "soergel-sim" / "truth"
    planes = pd.read_parquet(truth / "planes.parquet")
    wheels = pd.read_parquet(truth / "contacts.parquet")
    assert list(wheels.columns) == ["l", "t", "wheel", "x", "y", "z", "valid"]
    n = len(WHEELS)
    assert len(wheels) == n * len(planes)
    assert (wheels.l.to_numpy().reshape(-1, n) == planes.l.to_numpy()[:, None]).all()
    off = np.asarray(WHEELS)
    yaw = planes.yaw.to_numpy()[:, None]
    cx = planes.x.to_numpy()[:, None] + np.cos(yaw) * off[:, 0] - np.sin(yaw) * off[:, 1]
    cy = planes.y.to_numpy()[:, None] + np.sin(yaw) * off[:, 0] + np.cos(yaw) * off[:, 1]
    np.testing.assert_allclose(wheels.x.to_numpy().reshape(-1, n), cx, atol=1e-9)
    np.testing.assert_allclose(wheels.y.to_numpy().reshape(-1, n), cy, atol=1e-9)
    ok = planes.valid.to_numpy()
    assert ok.mean() > 0.9
    assert (wheels.valid.to_numpy().reshape(-1, n).all(axis=1) == ok).all()
    z = wheels.z.to_numpy().reshape(-1, n)[ok]
    design = np.column_stack([off, np.ones(n)])
    a, b, c = np.linalg.lstsq(design, z.T, rcond=None)[0]
    norm = np.sqrt(a * a + b * b + 1)
    nx, ny, nz = -a / norm, -b / norm, 1 / norm
    np.testing.assert_allclose(planes.h.to_numpy()[ok], c, atol=1e-9)
    np.testing.assert_allclose(
        planes.roll.to_numpy()[ok], np.arctan2(-ny, np.hypot(nx, nz)), atol=1e-9
    )
    np.testing.assert_allclose(planes.pitch.to_numpy()[ok], np.arctan2(nx, nz), atol=1e-9)
