import pytest

from aamr_pipeline.config import (
    AamrConfig,
    ControllersConfig,
    VehicleSensorsConfig,
    load_config,
    load_named,
)
from aamr_pipeline.errors import ConfigError
from tests.conftest import aamr


def test_shipped_configs_load_with_the_papers_values():
    robot = load_named("aamr")
    assert robot.robot.width_m == 1.0 and robot.robot.mass_kg == 100.0
    assert robot.robot.inertia_kg_m2 == [8.42, 0.17, 8.42]
    assert robot.robot.u_max_m_s == 0.10 and robot.robot.h_star_m == 0.60
    # The paper's window is the bundled sample's (its dataset.toml), not every dataset's.
    assert robot.simulation.step_s == 0.02 and robot.simulation.window_l_m is None
    ctl = load_named("controllers")
    assert ctl.pfc.alpha == 0.15
    assert (ctl.pfc.horizon_orientation_s, ctl.pfc.horizon_stability_s) == (3.0, 2.0)
    laurel = load_named("laurel")
    assert laurel.laser.n_beams == 181 and laurel.laser.mount_rpy_deg[1] == 20.0


def test_defaults_equal_the_shipped_files():
    assert load_named("aamr") == AamrConfig()
    assert load_named("controllers") == ControllersConfig()


def test_laurel_is_one_rig_and_no_default():
    """configs/laurel.toml states Laurel's rig; the code's defaults state none, so no
    dataset inherits Laurel's mount or lever arm."""
    laurel, none = load_named("laurel"), VehicleSensorsConfig()
    assert laurel.laser.mount_xyz_m == [1.2, 0.0, 1.46] and laurel.ins.lever_arm_m == [-0.3, 0, 1.1]
    assert none.laser.mount_xyz_m is None and none.laser.mount_rpy_deg is None
    assert none.ins.lever_arm_m is None and none.laser.time_offset_s == 0.0


def test_interlace_is_the_sensors_own():
    """The LMS 291's 0.5 deg mode is 361 beams in 2 sweeps; the interlace is stated, not
    derived from the resolution (another scanner at 0.5 deg sweeps once)."""
    lms = VehicleSensorsConfig.model_validate({"laser": {"resolution_deg": 0.5, "interlace": 2}})
    assert lms.laser.n_beams == 361 and lms.laser.interlace == 2
    other = VehicleSensorsConfig.model_validate(
        {"laser": {"resolution_deg": 0.5, "fov_deg": 270.0}}
    )
    assert other.laser.n_beams == 541 and other.laser.interlace == 1
    turn = VehicleSensorsConfig.model_validate(
        {"laser": {"resolution_deg": 0.185, "fov_deg": 360.0}}
    )
    assert turn.laser.n_beams == 1945  # floor(360 / 0.185): a whole turn, no beam twice


@pytest.mark.parametrize(
    ("text", "field", "fragment"),
    [
        ("[robot]\nu_max_m_s = -0.1\n", "robot.u_max_m_s", "allowed range (0, 10]"),
        ("[pfc]\nalpha = 1.5\n", "pfc.alpha", "allowed range (0, 1)"),
        ("[robot]\nwidht_m = 1.0\n", "robot.widht_m", "Extra inputs are not permitted"),
        ("[robot]\nd0_m = [0.6, 1.5]\n", "robot", "leg stroke"),
    ],
)
def test_bad_value_names_file_field_and_range(tmp_path, text, field, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    model = ControllersConfig if "pfc" in text else AamrConfig
    with pytest.raises(ConfigError) as err:
        load_config(path, model)
    msg = str(err.value)
    assert msg.startswith(f"{path}: {field}")
    assert fragment in msg
    assert "\n" not in msg


def test_not_toml_and_missing_file(tmp_path):
    bad = tmp_path / "x.toml"
    bad.write_text("[robot\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad, AamrConfig)
    with pytest.raises(ConfigError, match="file not found"):
        load_config(tmp_path / "nope.toml", AamrConfig)


def test_cli_reports_a_bad_config_in_one_line(tmp_path):
    path = tmp_path / "robot.toml"
    path.write_text("[footprint]\nwheel_radius_m = 0.0\n")
    proc = aamr("synth", str(tmp_path / "ds"), "--robot-config", str(path), check=False)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1
    assert str(path) in lines[0] and "footprint.wheel_radius_m" in lines[0]
    assert "allowed range (0, 2]" in lines[0]
    assert not (tmp_path / "ds").exists()


def test_config_show_prints_resolved_toml():
    proc = aamr("config", "show", "aamr")
    assert "[robot]" in proc.stdout and "u_max_m_s = 0.1" in proc.stdout


def test_config_files_state_the_code_defaults():
    """configs/ and the typed models' defaults are the same configuration."""
    from aamr_pipeline.config import DEFAULT_FILES, load_named

    for name, (_, model) in DEFAULT_FILES.items():
        if name != "laurel":  # one rig's values, not defaults (test_laurel_is_one_rig...)
            assert load_named(name) == model(), name


def test_config_show_loads_back_to_the_same_config(tmp_path):
    """Every config printed by `aamr config show` (unset settings included) reads back
    as the configuration it printed."""
    from aamr_pipeline.config import DEFAULT_FILES, load_named

    for name in DEFAULT_FILES:
        proc = aamr("config", "show", name)
        path = tmp_path / f"{name}.toml"
        path.write_text(proc.stdout.split("\n", 1)[1])
        assert load_named(name, path) == load_named(name), name
