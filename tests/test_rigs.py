"""Rigs as users have them, each through `aamr` as a user runs it: a synthetic run of a
vehicle config (`aamr synth --vehicle-config`, or the function it calls), the log as a
ROS bag, then `aamr init`, `aamr ingest`, `aamr model`. The truth is the generator's
(DATASET/truth/: each beam's true point by scan and beam, the true poses), never the
code under test's.

Short exact lanes (flat, 0.5 m analysed, 4 m/s, a coarse terrain grid): every test
registers a whole run in a few seconds.
"""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w

from tests.conftest import ROOT, aamr

LAUREL = ROOT / "configs" / "laurel.toml"
ROBOT = ROOT / "configs" / "aamr.toml"


# --------------------------------------------------------------------------- helpers
def _vehicle(path: Path, **sections: dict) -> Path:
    """configs/laurel.toml with the keys of ``sections`` ({"ins": {"rate_hz": 17}})
    replaced (a value None removes the key), written to ``path``."""
    doc = tomllib.loads(LAUREL.read_text())
    for section, keys in sections.items():
        for k, v in keys.items():
            if v is None:
                doc[section].pop(k, None)
            else:
                doc[section][k] = v
    path.write_text(tomli_w.dumps(doc))
    return path


def _robot(path: Path, **ingest) -> Path:
    """configs/aamr.toml with ``[ingest]`` keys set, written to ``path``."""
    doc = tomllib.loads(ROBOT.read_text())
    doc["ingest"].update(ingest)
    path.write_text(tomli_w.dumps(doc))
    return path


def _synth(
    ds: Path,
    vehicle: Path | None = None,
    fmt: str = "rosbag1",
    ros_ins: str = "odometry",
    scenario: str = "flat",
    cli: bool = False,
) -> Path:
    """An exact short run of ``vehicle`` (a vehicle config file) as `aamr synth` writes
    it: through the command with ``cli``, else through the function the command calls
    (run_synth with the config file loaded as the command loads it), in this process,
    which saves starting Python and its imports for every dataset."""
    if cli:
        args = [
            "synth", str(ds), "--scenario", scenario, "--length", "0.5", "--speed", "4",
            "--noise", "0", "--seed", "3", "--terrain-cell", "0.1", "--format", fmt,
            "--ros-ins", ros_ins,
        ]  # fmt: skip
        if vehicle is not None:
            args += ["--vehicle-config", str(vehicle)]
        aamr(*args)
        return ds
    from aamr_pipeline.config import load_named
    from aamr_pipeline.synth.generate import run_synth
    from aamr_pipeline.synth.scenarios import SynthOptions

    opts = SynthOptions(
        scenario=scenario,
        seed=3,
        length_m=0.5,
        noise=False,
        speed_m_s=4.0,
        terrain_cell_m=0.1,
        format=fmt,
        ros_ins=ros_ins,
    )
    run_synth(ds, opts, load_named("laurel", vehicle), load_named("aamr"))
    return ds


def _ingest(ds: Path, run: Path, *extra: str, check: bool = True):
    return aamr("ingest", str(ds), "--out", str(run), *extra, check=check)


def _manifest(run: Path) -> dict:
    return json.loads((run / "ingest" / "manifest.json").read_text())


def _toml(ds: Path) -> dict:
    return tomllib.loads((ds / "dataset.toml").read_text())


def _edit(ds: Path, edit) -> None:
    """dataset.toml of ``ds`` loaded, changed by ``edit(doc)`` and written back."""
    doc = _toml(ds)
    edit(doc)
    (ds / "dataset.toml").write_text(tomli_w.dumps(doc))


def _cloud_error(ds: Path, run: Path) -> np.ndarray:
    """Distance of each registered point to the true point of its (scan, beam); every
    registered point has one."""
    pts = pd.read_parquet(run / "ingest" / "points.parquet")
    ret = pd.read_parquet(ds / "truth" / "returns.parquet")
    m = pts.merge(ret, on=["scan", "beam"], suffixes=("", "_true"))
    assert len(pts) > 1000 and len(m) == len(pts)
    assert (m.label != "miss").all()
    return np.linalg.norm(
        m[["x", "y", "z"]].to_numpy() - m[["x_true", "y_true", "z_true"]].to_numpy(), axis=1
    )


def _registers_exactly(ds: Path, run: Path, tol_m: float = 1e-4) -> dict:
    """The cloud of ``run`` is the truth's (exact data: to the float32 ranges and angles
    of a LaserScan, < 0.1 mm), every true return registered; the manifest."""
    err = _cloud_error(ds, run)
    assert np.median(err) <= 1e-5 and err.max() <= tol_m, (np.median(err), err.max())
    man = _manifest(run)
    ret = pd.read_parquet(ds / "truth" / "returns.parquet", columns=["label"])
    assert man["counts"]["points"] == int((ret.label != "miss").sum())
    return man


def _refused_line(proc) -> str:
    """The one line `aamr` printed when it refused its input with exit status 2."""
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    return lines[0]


# ---------------------------------------------------------------- 1. 17 Hz odometry
@pytest.fixture(scope="module")
def odom17(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("odom17")
    vehicle = _vehicle(d / "vehicle.toml", ins={"rate_hz": 17.0})
    return _synth(d / "ds", vehicle, "rosbag1", "odometry", cli=True)


def test_odometry_at_17_hz_registers_to_the_truth(odom17, tmp_path):
    """Odometry at 17 Hz (a wheel-odometry/EKF rate): the gap limit is 5 of its own
    intervals, not 50 ms, so no beam is dropped, and the cloud is the truth's."""
    assert _toml(odom17)["sensors"]["ins"]["rate_hz"] == 17.0
    _ingest(odom17, tmp_path / "run")
    man = _registers_exactly(odom17, tmp_path / "run")
    c = man["counts"]
    assert c["dropped"]["pose_gap"] <= 0.02 * c["beams"]
    assert c["dropped_for_timing_share"] <= 0.02
    assert man["poses"]["max_gap_s"] == pytest.approx(5 / 17, rel=0.01)
    assert "max_pose_gap_intervals" in man["poses"]["gap_rule"]
    # 17 Hz records: about 17 a second over the run.
    span = man["ins_span_s"][1] - man["ins_span_s"][0]
    assert c["ins_records"] == pytest.approx(17 * span, abs=2)


def test_odometry_at_17_hz_with_an_absolute_gap_limit_is_refused(odom17, tmp_path):
    """[ingest] max_pose_gap_s = 0.05 (the 100 Hz INS's limit) makes every 59 ms interval
    a gap: refused in one line naming the key."""
    robot = _robot(tmp_path / "aamr.toml", max_pose_gap_s=0.05)
    proc = _ingest(odom17, tmp_path / "run", "--robot-config", str(robot), check=False)
    line = _refused_line(proc)
    assert "max_pose_gap_s" in line, line
    assert not (tmp_path / "run" / "ingest").exists()


# ---------------------------------------------------------------------- 2. scanners
def _beams(fov_deg: float, res_deg: float) -> int:
    """Beams a scanner of ``fov_deg`` at ``res_deg`` has: every whole step, both ends where
    the view is not a full turn (a 360 deg scanner's last beam is not its first again)."""
    steps = fov_deg / abs(res_deg)
    whole = int(np.floor(steps + 1e-9))
    return whole if fov_deg == 360.0 else whole + 1


SCANNERS = [
    pytest.param(0.5, 270.0, id="0.5deg-270"),
    pytest.param(0.25, 270.0, id="0.25deg-270"),
    pytest.param(0.185, 270.0, id="0.185deg-270"),
    pytest.param(0.5, 360.0, id="0.5deg-360"),
    pytest.param(0.25, 360.0, id="0.25deg-360"),
    pytest.param(0.185, 360.0, id="0.185deg-360"),  # 1945.9 steps: not a whole number
]


@pytest.mark.parametrize(("res_deg", "fov_deg"), SCANNERS)
def test_scanner_geometry_registers_to_the_truth(tmp_path, res_deg, fov_deg):
    """270 and 360 deg scanners at 0.5, 0.25 and 0.185 deg (one sweep a scan): each scan
    has the beams of its geometry and the cloud is the truth's."""
    vehicle = _vehicle(
        tmp_path / "vehicle.toml",
        laser={"fov_deg": fov_deg, "resolution_deg": res_deg, "interlace": 1},
    )
    ds = _synth(tmp_path / "ds", vehicle)
    n = _beams(fov_deg, res_deg)
    ret = pd.read_parquet(ds / "truth" / "returns.parquet", columns=["scan", "beam"])
    assert ret.groupby("scan").beam.max().eq(n - 1).all() and len(ret) % n == 0
    _ingest(ds, tmp_path / "run")
    man = _registers_exactly(ds, tmp_path / "run")
    assert man["counts"]["beams"] == n * man["counts"]["scans"]
    # The bearings span the view: a full turn never repeats its first beam.
    pts = pd.read_parquet(tmp_path / "run" / "ingest" / "points.parquet")
    span = np.degrees(pts.bearing.max() - pts.bearing.min())
    assert span <= (n - 1) * res_deg + 1e-3
    assert span < 360.0 - 0.5 * res_deg


@pytest.mark.parametrize(
    ("no_return", "missing"),
    [
        pytest.param({"no_return_value_m": None}, "not_finite", id="inf"),
        pytest.param(
            {"no_return_value_m": None, "no_return_at_range_max": True}, "no_return", id="range_max"
        ),
    ],
)
def test_a_scanner_s_no_return_encoding(tmp_path, no_return, missing):
    """A scanner writing inf for no echo (REP 117; no no_return_value_m), or range_max
    itself (no_return_at_range_max = true): no echo is no point, the cloud is the
    truth's. The flag unstated, range_max is a range: every miss a point at range_max."""
    vehicle = _vehicle(tmp_path / "vehicle.toml", laser=no_return)
    ds = _synth(tmp_path / "ds", vehicle, "rosbag1", "odometry", cli=True)
    n_miss = int((pd.read_parquet(ds / "truth" / "returns.parquet").label == "miss").sum())
    assert n_miss > 1000
    _ingest(ds, tmp_path / "run")
    man = _registers_exactly(ds, tmp_path / "run")
    assert man["counts"]["dropped"][missing] == n_miss
    if "no_return_at_range_max" in no_return:
        _edit(ds, lambda d: d["sensors"]["laser"].pop("no_return_at_range_max"))
        _ingest(ds, tmp_path / "unflagged")
        pts = pd.read_parquet(tmp_path / "unflagged" / "ingest" / "points.parquet")
        assert (
            _manifest(tmp_path / "unflagged")["counts"]["points"]
            == man["counts"]["points"] + n_miss
        )
        assert int(np.isclose(pts.range, 80.0).sum()) == n_miss


# ------------------------------------------------- 3. reversed scan, upside-down mount
def test_a_scan_sweeping_the_other_way_registers_to_the_truth(tmp_path):
    """resolution_deg < 0: the scan sweeps from +fov/2 down (angle_min = +90 deg, a
    negative angle_increment); every beam lands on its true point."""
    vehicle = _vehicle(tmp_path / "vehicle.toml", laser={"resolution_deg": -1.0})
    ds = _synth(tmp_path / "ds", vehicle)
    _ingest(ds, tmp_path / "run")
    _registers_exactly(ds, tmp_path / "run")
    pts = pd.read_parquet(tmp_path / "run" / "ingest" / "points.parquet")
    # Beam k at bearing +90 - k deg (LaserScan float32 angles).
    np.testing.assert_allclose(np.degrees(pts.bearing), 90.0 - pts.beam, atol=1e-4)


@pytest.mark.parametrize("rpy", [pytest.param([180.0, 20.0, 0.0], id="roll180-pitch20")])
def test_an_upside_down_laser_registers_to_the_truth(tmp_path, rpy):
    """A laser mounted upside down (roll 180). With ZYX angles (R = Rz Ry Rx) the roll
    turns the scan plane about the laser's own x axis, which pitch alone aims: pitch
    > 0 still looks down; the scan runs right to left instead."""
    vehicle = _vehicle(tmp_path / "vehicle.toml", laser={"mount_rpy_deg": rpy})
    ds = _synth(tmp_path / "ds", vehicle)
    ret = pd.read_parquet(ds / "truth" / "returns.parquet")
    assert (ret.label == "ground").mean() > 0.5  # it does look at the ground
    _ingest(ds, tmp_path / "run")
    man = _registers_exactly(ds, tmp_path / "run")
    assert man["counts"]["returns_looking_down"] == man["counts"]["points"]
    assert not any("does not look down" in w for w in man["warnings"])
    # Upside down, the beam at bearing +b lands on the vehicle's right (-y) side: the
    # truth of beam 0 (bearing -90 deg) is left of the lane (larger y) than beam 180's.
    g = ret[ret.label == "ground"].groupby("beam").y.median()
    assert g.loc[g.index.min()] > g.loc[g.index.max()]


# ------------------------------------------------------------- 4. a horizontal laser
def test_a_horizontal_laser_is_ingested_with_a_warning_and_refused_by_the_model(tmp_path):
    """A laser mounted level (mount_rpy_deg [0, 0, 0], 0.5 m up) over rough ground with
    obstacles: its returns register (it sees the rises and the obstacles), with a
    warning that it does not look down; `aamr model` refuses the cloud in one line."""
    vehicle = _vehicle(
        tmp_path / "vehicle.toml",
        laser={"mount_rpy_deg": [0.0, 0.0, 0.0], "mount_xyz_m": [1.2, 0.0, 0.5]},
    )
    ds = _synth(tmp_path / "ds", vehicle, "rosbag1", "odometry", "random")
    run = tmp_path / "run"
    _ingest(ds, run)
    err = _cloud_error(ds, run)
    assert np.median(err) < 1e-3
    man = _manifest(run)
    assert man["counts"]["returns_looking_down"] == 0
    look = [w for w in man["warnings"] if "does not look down" in w]
    assert len(look) == 1 and "sensors.laser.mount_rpy_deg" in look[0], man["warnings"]
    line = _refused_line(aamr("model", str(run), check=False))
    assert "never sees the ground" in line and "mount_rpy_deg" in line, line
    assert not (run / "model").exists()


# ----------------------------------------------------------------- 5. a rotated IMU
@pytest.fixture(scope="module")
def rotated_imu(tmp_path_factory) -> Path:
    """A NavSatFix + Imu bag of an IMU mounted rolled 90 deg on the vehicle, across a
    10 deg slope (the vehicle rolls), its dataset.toml stating the boresight."""
    d = tmp_path_factory.mktemp("rotated-imu")
    vehicle = _vehicle(d / "vehicle.toml", ins={"boresight_rpy_deg": [90.0, 0.0, 0.0]})
    return _synth(d / "ds", vehicle, "rosbag1", "navsat_imu", "slope")


def _copy(ds: Path, to: Path) -> Path:
    """A copy of the dataset folder (ingest refuses a source linked from elsewhere)."""
    shutil.copytree(ds, to)
    return to


def _unix_of_sow(ds: Path, sow) -> np.ndarray:
    """UNIX seconds of GPS seconds of week, by dataset.toml's [time] (the GPS epoch is
    1980-01-06, 315964800 s after the UNIX one)."""
    tm = _toml(ds)["time"]
    return np.asarray(sow) + tm["gps_week"] * 604800.0 + 315964800.0 - tm["leap_seconds_s"]


def test_an_imu_rotated_on_the_vehicle(rotated_imu, tmp_path):
    """The IMU's attitude is its own frame's, rolled 90 deg from the vehicle's. Unstated
    (no boresight_rpy_deg in dataset.toml) the vehicle would lie on its side: refused in
    one line naming sensors.ins.boresight_rpy_deg. Stated, the vehicle's roll is the
    truth's (within 0.01 deg: exact data) and the cloud too."""
    assert _toml(rotated_imu)["sensors"]["ins"]["boresight_rpy_deg"] == [90.0, 0.0, 0.0]
    bare = _copy(rotated_imu, tmp_path / "bare")
    _edit(bare, lambda d: d["sensors"]["ins"].pop("boresight_rpy_deg"))
    line = _refused_line(_ingest(bare, tmp_path / "bare-run", check=False))
    assert "sensors.ins.boresight_rpy_deg" in line and "tilted" in line, line
    assert not (tmp_path / "bare-run" / "ingest").exists()

    run = tmp_path / "run"
    _ingest(rotated_imu, run)
    traj = pd.read_parquet(run / "ingest" / "trajectory.parquet")
    truth = pd.read_parquet(rotated_imu / "truth" / "trajectory.parquet")
    t_true = _unix_of_sow(rotated_imu, truth.t.to_numpy())
    roll_true = np.interp(traj.t, t_true, truth.roll)
    assert np.degrees(np.abs(truth.roll)).max() > 5.0  # the slope does roll it
    # Exact data: the roll is the truth's to far better than a degree.
    assert np.degrees(np.abs(traj.roll - roll_true)).max() < 0.01
    assert np.degrees(np.abs(traj.pitch - np.interp(traj.t, t_true, truth.pitch))).max() < 0.01
    _registers_exactly(rotated_imu, run)


# --------------------------------------------------------------------- 6. MSL heights
def _proj_has_egm96() -> bool:
    import warnings

    from pyproj.transformer import TransformerGroup

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "Best transformation is not available"
        group = TransformerGroup("EPSG:4326+5773", "EPSG:4979", always_xy=True)
    return any("ballpark" not in t.description.lower() for t in group.transformers)


def test_fix_altitudes_above_mean_sea_level(rotated_imu, tmp_path):
    """[ins] altitude = "msl": converted through the EGM96 geoid where PROJ has its grid;
    where it has none (this machine), a warning naming the geoid and the heights kept.
    Unstated: a warning naming ins.altitude (taken as ellipsoidal)."""
    run = tmp_path / "unstated"
    _ingest(rotated_imu, run)
    man = _manifest(run)
    assert any("ins.altitude" in w for w in man["warnings"]), man["warnings"]
    assert man["poses"]["heights"] == "ellipsoidal"

    msl = _copy(rotated_imu, tmp_path / "msl")
    _edit(msl, lambda d: d["ins"].update(altitude="msl"))
    run = tmp_path / "msl-run"
    proc = _ingest(msl, run)
    assert proc.returncode == 0
    man = _manifest(run)
    assert not any("ins.altitude not stated" in w for w in man["warnings"])
    if _proj_has_egm96():
        assert man["poses"]["heights"].startswith("ellipsoidal (from msl")
        return
    geoid = [w for w in man["warnings"] if "geoid" in w]
    assert len(geoid) == 1 and 'altitude = "msl"' in geoid[0], man["warnings"]
    assert man["poses"]["heights"] == "msl"
    _registers_exactly(msl, run)  # heights kept as they are


# ------------------------------------------------------- 7. extrinsics from /tf_static
# A mount as a URDF states it: metres to the millimetre and a fraction, radians.
MOUNT_XYZ = [1.1534, 0.0512, 1.4027]
MOUNT_RPY = [float(v) for v in np.degrees([0.03, 0.35, -0.05])]


def _rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    """Rz(y) Ry(p) Rx(r) of angles in degrees (REP 103's fixed-axis roll, pitch, yaw)."""
    r, p, y = np.radians([r, p, y])
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


@pytest.fixture(scope="module")
def tf_rig(tmp_path_factory) -> dict[str, Path]:
    """An odometry bag of the vehicle frame itself (lever arm 0, one clock) and the same
    bag as a robot records it: the odometry's child frame base_link, and /tf_static
    holding base_link -> laser, the mount of the vehicle config."""
    from rosbags.rosbag1 import Reader, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    from scipy.spatial.transform import Rotation

    d = tmp_path_factory.mktemp("tf")
    vehicle = _vehicle(
        d / "vehicle.toml",
        ins={"lever_arm_m": [0.0, 0.0, 0.0]},
        laser={"mount_xyz_m": MOUNT_XYZ, "mount_rpy_deg": MOUNT_RPY, "time_offset_s": 0.0},
    )
    plain = _synth(d / "plain", vehicle)
    tf = d / "tf"
    tf.mkdir()
    shutil.copytree(plain / "truth", tf / "truth")
    store = get_typestore(Stores.ROS1_NOETIC)
    tf_type = "tf2_msgs/msg/TFMessage"  # not in rosbags' Noetic store: its ROS 1 definition
    store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", tf_type))
    T = store.types
    odom_type = "nav_msgs/msg/Odometry"
    q = Rotation.from_matrix(_rpy_matrix(*MOUNT_RPY)).as_quat()
    with Reader(plain / "run.bag") as reader, Writer(tf / "run.bag") as writer:
        conns = {}
        for c in reader.connections:
            conns[c.id] = writer.add_connection(c.topic, c.msgtype, typestore=store)
        first = min(t for _, t, _ in reader.messages())
        static = writer.add_connection("/tf_static", tf_type, typestore=store)
        stamp = T["builtin_interfaces/msg/Time"](sec=first // 10**9, nanosec=first % 10**9)
        x, y, z = MOUNT_XYZ
        msg = T[tf_type](
            transforms=[
                T["geometry_msgs/msg/TransformStamped"](
                    header=T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="base_link"),
                    child_frame_id="laser",
                    transform=T["geometry_msgs/msg/Transform"](
                        translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
                        rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
                    ),
                )
            ]
        )
        writer.write(static, first, store.serialize_ros1(msg, tf_type))
        n_odom = 0
        for c, t, raw in reader.messages():
            if c.msgtype == odom_type:
                m = store.deserialize_ros1(raw, odom_type)
                assert m.child_frame_id == "ins"  # what `aamr synth` writes
                m.child_frame_id = "base_link"
                raw = store.serialize_ros1(m, odom_type)
                n_odom += 1
            writer.write(conns[c.id], t, raw)
    assert n_odom > 100
    (plain / "dataset.toml").unlink()
    return {"plain": plain, "tf": tf}


def _init(ds: Path, *extra: str, check: bool = True):
    return aamr("init", str(ds), *extra, check=check)


def test_init_reads_the_mount_from_tf_static(tf_rig, tmp_path):
    """`aamr init` on a bag with /tf_static: the mount base_link -> laser (the
    odometry's child frame) written to dataset.toml, equal to the rig's to 1e-6; the
    dataset ingests to the true cloud."""
    ds = _copy(tf_rig["tf"], tmp_path / "ds")
    _init(ds)
    laser = _toml(ds)["sensors"]["laser"]
    np.testing.assert_allclose(laser["mount_xyz_m"], MOUNT_XYZ, rtol=0, atol=1e-6)
    # (written to 1e-4 deg: test_init_writes_the_tf_rotation_to_1e_6 below)
    np.testing.assert_allclose(laser["mount_rpy_deg"], MOUNT_RPY, rtol=0, atol=1e-4)
    assert _toml(ds)["sensors"]["ins"]["lever_arm_m"] == [0.0, 0.0, 0.0]
    _ingest(ds, tmp_path / "run")
    _registers_exactly(ds, tmp_path / "run")


def test_init_without_tf_leaves_the_mount_unstated(tf_rig, tmp_path):
    """No tf and no --mount-*: the mount is written commented out and ingest refuses the
    dataset in one line naming sensors.laser.mount_xyz_m; given on the command line it
    is written and the dataset ingests to the true cloud."""
    ds = _copy(tf_rig["plain"], tmp_path / "ds")
    proc = _init(ds)
    assert "not stated: sensors.laser.mount_xyz_m" in proc.stderr
    text = (ds / "dataset.toml").read_text()
    assert "# mount_xyz_m = ..." in text and "# mount_rpy_deg = ..." in text
    assert "mount_xyz_m" not in _toml(ds)["sensors"]["laser"]
    line = _refused_line(_ingest(ds, tmp_path / "run", check=False))
    assert "sensors.laser.mount_xyz_m" in line and "aamr init" in line, line

    xyz, rpy = (",".join(repr(v) for v in m) for m in (MOUNT_XYZ, MOUNT_RPY))
    _init(ds, "--mount-xyz", xyz, "--mount-rpy", rpy, "--force")
    laser = _toml(ds)["sensors"]["laser"]
    assert laser["mount_xyz_m"] == MOUNT_XYZ and laser["mount_rpy_deg"] == MOUNT_RPY
    _ingest(ds, tmp_path / "run")
    _registers_exactly(ds, tmp_path / "run")


def test_init_writes_the_tf_rotation_to_1e_6(tf_rig, tmp_path):
    """The mount's rotation read from /tf_static as it is, to 1e-6 deg (as its
    translation is to 1e-6 m)."""
    ds = _copy(tf_rig["tf"], tmp_path / "ds")
    text = _init(ds, "--print").stdout
    rpy = tomllib.loads(text)["sensors"]["laser"]["mount_rpy_deg"]
    np.testing.assert_allclose(rpy, MOUNT_RPY, rtol=0, atol=1e-6)


def test_init_print_and_an_existing_dataset_toml(tf_rig, tmp_path):
    """--print writes nothing (dataset.toml's text on stdout); an existing dataset.toml
    is not replaced without --force (exit 2, one line)."""
    ds = _copy(tf_rig["tf"], tmp_path / "ds")
    before = sorted(p.name for p in ds.iterdir())
    proc = _init(ds, "--print")
    assert sorted(p.name for p in ds.iterdir()) == before
    assert tomllib.loads(proc.stdout)["sensors"]["laser"]["mount_xyz_m"] == pytest.approx(
        MOUNT_XYZ, abs=1e-6
    )
    (ds / "dataset.toml").write_text("# mine\n")
    line = _refused_line(_init(ds, check=False))
    assert "dataset.toml" in line and "--force" in line, line
    assert (ds / "dataset.toml").read_text() == "# mine\n"
    _init(ds, "--force")
    assert "mount_rpy_deg" in _toml(ds)["sensors"]["laser"]


# ---------------------------------------------------------------- 8. a missing rig
MINIMAL = (
    '[ins]\nformat = "rosbag"\npath = "run.bag"\ntopic = "/odom"\n'
    'position = "local_enu"\nattitude = "enu_flu"\n\n'
    '[laser]\nformat = "rosbag"\npath = "run.bag"\ntopic = "/scan"\n'
)


def test_a_dataset_toml_without_a_rig_is_refused(odom17, tmp_path):
    """A hand-written dataset.toml naming the log and nothing of the rig: refused in one
    line naming sensors.laser.mount_xyz_m (no default mount is taken); with the mount
    but no lever arm, naming sensors.ins.lever_arm_m."""
    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / "run.bag").write_bytes((odom17 / "run.bag").read_bytes())
    (ds / "dataset.toml").write_text(MINIMAL)
    line = _refused_line(_ingest(ds, tmp_path / "run", check=False))
    assert "sensors.laser.mount_xyz_m" in line and "is not stated" in line, line
    assert not (tmp_path / "run" / "ingest").exists()
    (ds / "dataset.toml").write_text(
        MINIMAL + "\n[sensors.laser]\nmount_xyz_m = [1.2, 0.0, 1.46]\n"
        "mount_rpy_deg = [0.0, 20.0, 0.0]\n"
    )
    line = _refused_line(_ingest(ds, tmp_path / "run", check=False))
    assert "sensors.ins.lever_arm_m" in line and "is not stated" in line, line


def test_the_defaults_a_stated_rig_takes_are_warned_of(odom17, tmp_path):
    """The rig stated (mount, lever arm) and nothing else: ingested, each default taken
    (the laser's clock offset 0, no boresight, each source's time base) one warning in
    the manifest; the cloud is the truth's once the laser's clock offset is given."""
    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / "run.bag").write_bytes((odom17 / "run.bag").read_bytes())
    shutil.copytree(odom17 / "truth", ds / "truth")
    rig = _toml(odom17)["sensors"]
    (ds / "dataset.toml").write_text(
        MINIMAL
        + f"\n[sensors.ins]\nlever_arm_m = {rig['ins']['lever_arm_m']}\n"
        + f"\n[sensors.laser]\nmount_xyz_m = {rig['laser']['mount_xyz_m']}\n"
        + f"mount_rpy_deg = {rig['laser']['mount_rpy_deg']}\n"
    )
    _ingest(ds, tmp_path / "run")
    warnings = _manifest(tmp_path / "run")["warnings"]
    for key in (
        "sensors.laser.time_offset_s not stated",
        "sensors.ins.boresight_rpy_deg not stated",
        "ins.time_base not stated",
        "laser.time_base not stated",
    ):
        assert sum(key in w for w in warnings) == 1, (key, warnings)
    offset = rig["laser"]["time_offset_s"]
    assert offset != 0.0  # the run's laser clock is off: the default shows in the cloud
    assert np.median(_cloud_error(ds, tmp_path / "run")) > 1e-3
    _ingest(ds, tmp_path / "run", "--time-offset-s", str(offset))
    _registers_exactly(ds, tmp_path / "run")
