"""The robot profile loads into typed objects; broken files are refused naming the file and the field."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from pie_deploy.config.profile import DEFAULT_PROFILE_PATH, load_profile
from pie_deploy.errors import ConfigError


def test_default_profile_matches_reference_facts():
    p = load_profile()
    assert p.joints.names[:3] == ["FL_HipX", "FL_HipY", "FL_Knee"]
    assert p.joints.names[9:] == ["HR_HipX", "HR_HipY", "HR_Knee"]
    assert p.joints.lower[2] == pytest.approx(0.524) and p.joints.upper[1] == pytest.approx(0.314)
    assert p.joints.torque_limit[:3] == [24.0, 24.0, 36.0]
    assert p.network.command_port == 43893 and p.network.state_port == 43897
    assert p.stand.kp == 100.0 and p.stand.kd == 2.5
    assert p.camera.intrinsics.hfov_deg == pytest.approx(87.0, abs=0.05)
    assert np.all(p.joints.soft_lower > p.joints.lower_array)


def test_joint_index_accepts_urdf_suffix():
    p = load_profile()
    assert p.joints.index("HL_Knee_joint") == 8


def test_override_layers_on_top(tmp_path: Path):
    override = tmp_path / "my_lite3.yaml"
    override.write_text("camera:\n  mount:\n    pitch_deg: 23.5\nimu:\n  gyro_unit: deg_s\n")
    p = load_profile(override)
    assert p.camera.mount.pitch_deg == 23.5
    assert p.camera.mount.position == [0.255, 0.0, 0.0725]
    assert p.imu.gyro_to_rad_s == pytest.approx(math.pi / 180)
    assert p.sources[-1] == str(override)


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("joints:\n  torque_limit: [1, 2]\n", "joints.torque_limit"),
        ("imu:\n  gyro_unit: furlongs\n", "imu.gyro_unit"),
        ("network:\n  state_port: 70000\n", "network.state_port"),
        ("camera:\n  mount:\n    pitch: 3\n", "camera.mount.pitch"),
        ("stand:\n  pose: [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]\n", "stand.pose"),
        ("safety:\n  max_roll_deg: fast\n", "safety.max_roll_deg"),
    ],
)
def test_broken_override_names_file_and_field(tmp_path: Path, override: str, field: str):
    path = tmp_path / "bad.yaml"
    path.write_text(override)
    with pytest.raises(ConfigError) as info:
        load_profile(path)
    assert str(path) in str(info.value)
    assert field in str(info.value)


def test_incomplete_profile_names_missing_field(tmp_path: Path):
    data = yaml.safe_load(DEFAULT_PROFILE_PATH.read_text())
    del data["network"]["motion_host"]
    path = tmp_path / "incomplete.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"incomplete.yaml: network.motion_host: missing"):
        load_profile(base=path)


def test_unreadable_files_are_config_errors(tmp_path: Path):
    with pytest.raises(ConfigError, match="file not found"):
        load_profile(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("joints: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_profile(bad)


def test_cli_version_and_help():
    out = subprocess.run([sys.executable, "-m", "pie_deploy", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.startswith("pie-deploy ")
    out = subprocess.run([sys.executable, "-m", "pie_deploy", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "Usage" in out.stdout


#: Bad numbers in a profile override: every one refused in one line naming the file and the field.
BAD_NUMBERS = [
    ("network:\n  watchdog_periods: 0\n", "network.watchdog_periods"),
    ("network:\n  command_port: 0\n", "network.command_port"),
    ("network:\n  state_port: 70000\n", "network.state_port"),
    ("network:\n  robot_command_timeout_s: 0\n", "network.robot_command_timeout_s"),
    ("network:\n  command_rate_hz: .nan\n", "network.command_rate_hz"),
    ("network:\n  connect_timeout_s: -1\n", "network.connect_timeout_s"),
    ("stand:\n  crouch_duration_s: 0\n", "stand.crouch_duration_s"),
    ("stand:\n  rise_duration_s: .inf\n", "stand.rise_duration_s"),
    ("stand:\n  kp: 1e6\n", "stand.kp"),
    ("damping:\n  release_wait_s: -2\n", "damping.release_wait_s"),
    ("safety:\n  state_stale_periods: 0\n", "safety.state_stale_periods"),
    ("safety:\n  max_target_step: -0.1\n", "safety.max_target_step"),
    ("safety:\n  motor_temp_warn_c: 95\n", "safety.motor_temp_warn_c"),
    ("safety:\n  not_following_periods: 0\n", "safety.not_following_periods"),
    ("camera:\n  fps: 0\n", "camera.fps"),
    ("camera:\n  intrinsics:\n    width: 0\n", "camera.intrinsics.width"),
    ("sim:\n  state_latency_s: 5\n", "sim.state_latency_s"),
    ("j60:\n  bitrate: 0\n", "j60.bitrate"),
    ("imu:\n  gyro_bias: [0, 0, 50]\n", "imu.gyro_bias"),
]


@pytest.mark.parametrize(("override", "field"), BAD_NUMBERS, ids=[f for _, f in BAD_NUMBERS])
def test_bad_numbers_are_refused_naming_the_field(tmp_path: Path, override: str, field: str):
    path = tmp_path / "bad.yaml"
    path.write_text(override)
    with pytest.raises(ConfigError) as exc:
        load_profile(path)
    assert str(exc.value).startswith(f"{path}: {field}") and "\n" not in str(exc.value)


@pytest.mark.parametrize("override", ["safety:\n  max_roll_deg: 1000\n", "safety:\n  max_target_step: 100\n"])
def test_values_that_switch_a_check_off_need_unsafe_limits(tmp_path: Path, override: str):
    path = tmp_path / "off.yaml"
    path.write_text(override)
    with pytest.raises(ConfigError, match=r"would switch the check off.*--unsafe-limits") as exc:
        load_profile(path)
    assert "\n" not in str(exc.value)
    assert load_profile(path, unsafe_limits=True).sources[-1] == str(path)
