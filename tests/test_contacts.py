"""Wheel contacts and the plane fit against analytic terrains."""

import numpy as np
import pandas as pd
import pytest

from aamr_pipeline.model.contacts import (
    HeightGrid,
    first_seen_grid,
    fit_planes,
    observed_at,
    plane_sequence,
    uniform_l_grid,
    wheel_contacts,
    wheel_first_seen,
)

WHEELS = [[0.5, 0.5], [0.5, -0.5], [-0.5, 0.5], [-0.5, -0.5]]


def plane_grid(a, b, c, cell=0.02, half=5.0):
    xs = np.arange(-half, half + cell / 2, cell)
    X, Y = np.meshgrid(xs, xs)
    return HeightGrid(a * X + b * Y + c, float(xs[0]), float(xs[0]), cell)


def straight_trajectory(yaw: float, n: int = 50) -> pd.DataFrame:
    l = np.linspace(-2, 2, n)
    return pd.DataFrame(
        {"t": l + 10.0, "x": l * np.cos(yaw), "y": l * np.sin(yaw), "yaw": np.full(n, yaw), "l": l}
    )


def test_bilinear_sample_is_exact_on_a_plane():
    g = plane_grid(0.1, -0.2, 0.3)
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-4, 4, (2, 1000))
    z, ok = g.sample(x, y)
    assert ok.all()
    assert np.allclose(z, 0.1 * x - 0.2 * y + 0.3, atol=1e-12)
    z, ok = g.sample(np.array([10.0]), np.array([0.0]))
    assert not ok[0] and np.isnan(z[0])


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_planes_on_a_tilted_plane(yaw):
    """A plane rising to the robot's left by phi gives roll = phi and pitch = theta."""
    phi, theta = np.radians(10.0), np.radians(-4.0)
    # Heading-frame plane z = -tan(theta) x' + tan(phi)/cos(theta) y' ... expressed in ENU.
    gx_h, gy_h = -np.tan(theta), np.tan(phi) / np.cos(theta)
    c, s = np.cos(yaw), np.sin(yaw)
    a = c * gx_h - s * gy_h
    b = s * gx_h + c * gy_h
    g = plane_grid(a, b, 0.25)
    traj = straight_trajectory(yaw)
    planes, contacts = plane_sequence(traj, g, WHEELS, 0.15, 0.1, uniform_l_grid(-1, 1, 0.1))
    assert planes["valid"].all()
    # Rolling discs on a plane all rise by the same amount, so the angles are exact.
    assert np.allclose(planes["pitch"], theta, atol=1e-9)
    # roll = atan2(-n_y, hypot(n_x, n_z)) with n = (-gx, -gy, 1)
    expected_roll = np.arctan2(gy_h, np.hypot(gx_h, 1.0))
    assert np.allclose(planes["roll"], expected_roll, atol=1e-9)
    assert np.isclose(np.degrees(expected_roll), 10.0, atol=0.05)
    # World normal is a unit vector with the plane's gradient.
    n = planes[["nx", "ny", "nz"]].to_numpy()
    assert np.allclose(n, np.array([-a, -b, 1.0]) / np.linalg.norm([-a, -b, 1.0]), atol=1e-9)


def test_flat_ground_contact_height_is_the_ground():
    g = plane_grid(0.0, 0.0, 0.4)
    _, _, cz, ok = wheel_contacts(g, [0.0], [0.0], [0.3], WHEELS, 0.15, 0.1)
    assert ok.all() and np.allclose(cz, 0.4, atol=1e-12)


def test_wheel_bridges_a_trench_narrower_than_itself():
    """A wheel of radius r over a trench of width w rests on its edges:
    contact = sqrt(r^2 - (w/2)^2) - r below the ground, not the trench floor."""
    cell = 0.0025
    xs = np.arange(-1, 1 + cell / 2, cell)
    X, Y = np.meshgrid(xs, xs)
    Z = np.where(np.abs(X) < 0.05 - 1e-9, -0.2, 0.0)
    g = HeightGrid(Z, float(xs[0]), float(xs[0]), cell)
    r = 0.15
    _, _, cz, ok = wheel_contacts(g, [0.0], [0.0], [0.0], [[0.0, 0.0]], r, 0.05, spacing_m=0.001)
    expected = np.sqrt(r**2 - 0.05**2) - r
    assert ok.all()
    assert abs(cz[0, 0] - expected) < 2e-3
    assert cz[0, 0] > -0.05  # nowhere near the trench floor at -0.2


def test_wheel_on_a_post_rests_on_its_top():
    cell = 0.01
    xs = np.arange(-1, 1 + cell / 2, cell)
    X, Y = np.meshgrid(xs, xs)
    Z = np.where((np.abs(X - 0.05) < 0.011) & (np.abs(Y) < 0.011), 0.12, 0.0)
    g = HeightGrid(Z, float(xs[0]), float(xs[0]), cell)
    _, _, cz, _ = wheel_contacts(g, [0.0], [0.0], [0.0], [[0.0, 0.0]], 0.15, 0.1)
    # Highest point under the disc: post top 0.12 at u = 0.05 -> centre at
    # 0.12 + sqrt(r^2 - u^2), contact = that - r.
    expected = 0.12 + np.sqrt(0.15**2 - 0.05**2) - 0.15
    assert abs(cz[0, 0] - expected) < 5e-3


def test_no_data_makes_contacts_and_planes_invalid():
    g = plane_grid(0.0, 0.0, 0.0)
    h = g.heights.copy()
    h[:, : h.shape[1] // 2] = np.nan  # x < 0 unknown
    g = HeightGrid(h, g.x0, g.y0, g.cell_m)
    _, _, cz, ok = wheel_contacts(g, [0.0, 3.0], [0.0, 0.0], [0.0, 0.0], WHEELS, 0.15, 0.1)
    assert not ok[0, 2:].any() and ok[0, :2].all()  # rear wheels over no-data
    assert ok[1].all()
    _, _, valid = fit_planes(WHEELS, cz, ok)
    assert list(valid) == [False, True]


def test_fit_planes_recovers_an_exact_plane_from_four_contacts():
    rng = np.random.default_rng(5)
    a, b, c = rng.normal(size=(3, 20)) * 0.2
    w = np.asarray(WHEELS)
    z = a[:, None] * w[:, 0] + b[:, None] * w[:, 1] + c[:, None]
    c_fit, n, valid = fit_planes(WHEELS, z, np.ones_like(z, dtype=bool))
    assert valid.all()
    assert np.allclose(c_fit, c)
    assert np.allclose(
        n,
        np.column_stack([-a, -b, np.ones(20)])
        / np.linalg.norm(np.column_stack([-a, -b, np.ones(20)]), axis=1)[:, None],
    )


def test_observed_at_is_the_last_wheel_first_seen():
    # Ground returns sweep forward along x at 1 m/s starting at t = 0 from x = -2.
    xs = np.arange(-2, 2, 0.01)
    ys = np.linspace(-1, 1, 41)
    X, Y = np.meshgrid(xs, ys)
    T = X.ravel() + 2.0
    first = first_seen_grid(X.ravel(), Y.ravel(), T, -2.5, -1.5, 0.05, (60, 100))
    cx = np.array([[0.5, 0.5, -0.5, -0.5]])
    cy = np.array([[0.5, -0.5, 0.5, -0.5]])
    wf = wheel_first_seen(first, -2.5, -1.5, 0.05, cx, cy, np.array([0.0]), 0.15, 0.1, margin_m=0.0)
    # Each wheel is first seen when the sweep reaches its rear edge (x - r).
    assert np.allclose(wf[0], [2.5 - 0.15, 2.5 - 0.15, 1.5 - 0.15, 1.5 - 0.15], atol=0.03)
    assert np.isclose(observed_at(wf)[0], 2.35, atol=0.03)
    # With a margin, the ground just behind the wheel counts too.
    wf = wheel_first_seen(first, -2.5, -1.5, 0.05, cx, cy, np.array([0.0]), 0.15, 0.1, margin_m=0.1)
    assert np.allclose(wf[0], [2.25, 2.25, 1.25, 1.25], atol=0.03)


def test_a_short_gap_under_a_wheel_is_bridged_along_its_track():
    from aamr_pipeline.model.contacts import bridge_gaps

    l = np.arange(100) * 0.02
    cz = np.column_stack([0.1 * l, 0.05 + 0.0 * l])
    ok = np.ones_like(cz, dtype=bool)
    first = np.column_stack([l, l + 1.0])
    ok[40:60, 0] = False  # 0.40 m unseen under wheel 0: bridged
    ok[10:40, 1] = False  # 0.60 m under wheel 1: too long
    ok[95:, 1] = False  # to the end of the run: nothing on the far side
    z, v, f, bridged, gaps = bridge_gaps(l, np.where(ok, cz, np.nan), ok, first, 0.5)
    assert bridged[40:60, 0].all() and bridged.sum() == 20
    np.testing.assert_allclose(z[40:60, 0], 0.1 * l[40:60], atol=1e-12)
    assert v[:, 0].all() and not v[10:40, 1].any() and not v[95:, 1].any()
    assert np.all(f[40:60, 0] == first[60, 0])  # seen once both ends had been
    assert gaps == pytest.approx([0.40])
