"""``pie-deploy run`` end to end, its refusals (one line, exit 2, nothing moves), and the command sources."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from pie_deploy.cli import app
from pie_deploy.control.inputs.operator import KeyboardOperator, OperatorEvent, ScriptedOperator, TerminalKeys
from pie_deploy.control.inputs.velocity import CommandProfile, ConstantCommand, KeyboardCommand, parse_cmd
from pie_deploy.errors import ConfigError, UserError

ROOT = Path(__file__).resolve().parents[2]
BLIND = str(ROOT / "policies" / "blind_reference.onnx")
runner = CliRunner()


def invoke(*args: str):
    return runner.invoke(app, ["run", *args], catch_exceptions=True)


def test_sim_run_with_the_reference_pie_policy():
    result = invoke("--robot", "sim", "--duration", "4", "--quiet")
    assert result.exit_code == 0, result.output
    out = result.output
    assert "STAND_UP -> POLICY: stand-up complete" in out
    assert "DAMP -> RELEASE" in out
    assert "200 periods at 50.0 Hz" in out


def test_sim_run_standing_with_a_command_profile(tmp_path):
    f = tmp_path / "cmd.csv"
    f.write_text("t,vx,vy,wz\n0,0.2,0,0\n0.5,0.4,0,0.3\n")
    result = invoke("--policy", BLIND, "--spawn", "standing", "--cmd-profile", str(f), "--duration", "1", "--quiet")
    assert result.exit_code == 0, result.output
    assert "WAIT_STATE -> POLICY: state valid; stand-up skipped" in result.output


def test_dry_run_on_sim():
    result = invoke("--policy", BLIND, "--dry-run", "--spawn", "standing", "--duration", "0.5", "--quiet")
    assert result.exit_code == 0, result.output


def test_recording_a_sim_run(tmp_path):
    from pie_deploy.recording.bag import open_bag

    bag = tmp_path / "run_bag"
    result = invoke("--policy", BLIND, "--spawn", "standing", "--duration", "1", "--record", str(bag), "--quiet")
    assert result.exit_code == 0, result.output
    topics = open_bag(bag).topics
    assert topics["/pie/joint_command"].count == 51  # 50 periods + the release command
    modes = [m.mode for _, _, m in open_bag(bag).messages(["/pie/controller_mode"])]
    assert modes == ["POLICY", "RELEASE"]  # the mode each period ended in


def test_a_run_bag_says_what_ran(tmp_path):
    import json

    from pie_deploy.recording.bag import load_trial
    from pie_deploy.simcheck.trial.spec import file_sha256

    bag = tmp_path / "run_bag"
    args = ("--policy", BLIND, "--spawn", "standing", "--cmd", "0.3,0,0", "--terrain", "step", "--level", "2")
    result = invoke(*args, "--duration", "1", "--record", str(bag), "--quiet")
    assert result.exit_code == 0, result.output
    info = load_trial(bag).info
    assert (info["robot"], info["scenario"], info["terrain"], info["level"]) == ("sim", "run/step-L2", "step", 2)
    assert info["policy"] == BLIND and info["policy_sha256"] == file_sha256(BLIND)
    assert json.loads(info["card_json"])["kind"] == "mlp" and json.loads(info["profile_json"])["joints"]["names"]
    assert info["extra"]["command_source"] == "constant 0.3,0,0" and info["extra"]["profile_overrides"] == []
    assert (info["outcome"], info["reason"]) == ("success", "run ended")
    assert info["duration"] == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--cmd", "1,2"], "--cmd '1,2': expected three finite numbers"),
        (["--cmd", "0,0,0", "--cmd-profile", "x.yaml"], "--cmd and --cmd-profile exclude each other"),
        (["--robot", "lite3"], "--robot lite3 needs an explicit --policy PATH"),
        (["--robot", "lite3", "--policy", BLIND, "--video", "v.mp4"], "--video works only with --robot sim"),
        (["--level", "3"], "--level needs --terrain KIND"),
        (["--terrain", "step", "--level", "11"], "--level 11: choose 1-10"),
        (["--terrain", "missing_track.yaml"], "--terrain missing_track.yaml: track file not found"),
        (["--host", "1.2.3.4"], "--host is for --robot lite3"),
        (["--duration", "-1"], "--duration -1.0: must be a positive"),
        (["--policy", "nope.onnx"], "nope.onnx: policy file not found"),
        (["--robot", "lite3", "--policy", BLIND, "--host", "127.0.0.1"], "untrained (trained: false); on a real"),
        (["--manual"], "--manual needs a terminal"),
        (["--video", "out.gif"], "use a .mp4 or .avi file name"),
        (["--cmd-profile", "missing.yaml"], "missing.yaml: file not found"),
        (["--terrain", "volcano", "--duration", "1"], "--terrain 'volcano'"),
    ],
)
def test_bad_input_is_refused_before_anything_moves(args, message):
    result = invoke(*args)
    assert isinstance(result.exception, UserError), result.output
    assert message in str(result.exception)
    assert "\n" not in str(result.exception)


def test_a_sim_only_policy_is_refused_on_the_real_robot(tmp_path):
    from pie_deploy.policy.card import PROVENANCE_KEYS

    provenance = {k: "x" for k in PROVENANCE_KEYS}
    provenance["validation"] = "trained in simulation only; never validated on hardware"
    card = tmp_path / "card.yaml"
    card.write_text(yaml.safe_dump({"trained": True, "card_version": 2, "provenance": provenance}))
    result = invoke("--robot", "lite3", "--host", "127.0.0.1", "--policy", BLIND, "--card", str(card))
    assert isinstance(result.exception, UserError), result.output
    assert "never validated on hardware; on a real robot only with --dry-run or --allow-sim-only" in str(
        result.exception
    )


def test_console_script_prints_one_line_and_exits_2():
    proc = subprocess.run(
        [sys.executable, "-m", "pie_deploy", "run", "--policy", BLIND, "--cmd", "fast"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    expected = "error: --cmd 'fast': expected three numbers vx,vy,wz (m/s, m/s, rad/s)"
    assert proc.stderr.strip().splitlines() == [expected]


def test_lite3_dry_run_against_the_fake_robot(tmp_path):
    """``--robot lite3`` wiring over UDP: connect, stand-up and policy phases computed, only damping on the wire."""
    import socket

    from tests.support.fake_robot import FakeRobotProcess, fast_profile_data

    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    state_port = probe.getsockname()[1]
    probe.close()
    data = fast_profile_data()
    data["safety"]["state_stale_periods"] = 5.0  # see tests/support/fake_robot.py: UDP_STALE_PERIODS
    fake = FakeRobotProcess(data, state_port)
    override = tmp_path / "robot.yaml"
    override.write_text(
        yaml.safe_dump(
            {
                "stand": {"crouch_duration_s": 0.5, "rise_duration_s": 0.5},
                "damping": {"release_wait_s": 0.2},
                "safety": {"state_stale_periods": 5.0},
                "network": {
                    "command_port": fake.command_port,
                    "state_port": state_port,
                    "state_bind_host": "127.0.0.1",
                },
            }
        )
    )
    bag = tmp_path / "lite3_bag"
    before = time.time_ns()
    try:
        result = invoke(
            "--robot", "lite3", "--host", "127.0.0.1", "--policy", BLIND, "--dry-run", "--auto",
            "--duration", "2", "--profile", str(override), "--quiet", "--rt-priority", "1", "--record", str(bag),
        )  # fmt: skip  (--rt-priority: see tests/support/fake_robot.py, UDP_RT_PRIORITY)
    finally:
        fake.stop()
    assert result.exit_code == 0, result.output
    assert "STAND_UP -> POLICY: stand-up complete" in result.output
    assert len(fake.received) > 300 and all(cmd.is_damping() for _, cmd in fake.received)
    assert fake.sdk_control is False
    _check_lite3_bag(bag, before, time.time_ns())


def _check_lite3_bag(bag: Path, before: int, after: int) -> None:
    """The real-robot bag, read by an independent MCAP reader: the robot's description, ROS time, what ran."""
    import json

    from tests.support.bags import read_mcap, stamp_ns

    topics = read_mcap(bag)
    assert "/robot_description" in topics and "/tf" in topics and "/ground_truth/odom" not in topics
    static = {(t.header.frame_id, t.child_frame_id) for t in topics["/tf_static"][0][1].transforms}
    assert ("TORSO", "camera_link") in static and ("TORSO", "imu_link") in static
    names = list(topics["/joint_states"][0][1].name)
    assert len(names) == 12 and all(n.endswith("_joint") for n in names)
    stamps = [t for messages in topics.values() for t, _ in messages]
    assert before <= min(stamps) and max(stamps) <= after  # ROS time: the wall clock, not time since boot
    clocks = topics["/pie/state_clock"]
    assert any(msg.robot_tick for _, msg in clocks)  # the robot's own tick is kept
    for t, msg in clocks[:: max(1, len(clocks) // 20)]:
        assert t == stamp_ns(msg) and msg.process_time < after * 1e-9 - 1e6  # the monotonic clock, not the epoch
    (_, first), *_, (_, last) = topics["/pie/trial_info"]
    assert first.robot == "lite3" and first.outcome == "" and first.policy_sha256 and first.card_json
    source = json.loads(last.extra_json)["command_source"]
    assert (last.outcome, last.scenario, source) == ("success", "run/flat", "zero")
    assert 1.5 < last.duration < 4.0 and json.loads(last.profile_json)["network"]["state_port"]


def _gl_available() -> bool:
    from pie_deploy.recording.video import _gl_context

    try:
        ctx, _ = _gl_context(8, 8)
    except UserError:
        return False
    ctx.free()
    return True


def test_video_of_a_sim_run(tmp_path):
    import cv2

    out = tmp_path / "run.mp4"
    result = invoke("--policy", BLIND, "--spawn", "standing", "--duration", "1", "--video", str(out), "--quiet")
    if not _gl_available():  # no offscreen OpenGL on this machine: one line, exit 2
        assert isinstance(result.exception, UserError) and "no offscreen OpenGL" in str(result.exception)
        return
    assert result.exit_code == 0, result.output
    cap = cv2.VideoCapture(str(out))
    frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, img = cap.read()
    cap.release()
    assert frames in (25, 26) and ok and img.shape == (360, 480, 3)  # 1 s at 25 fps (+ the release period)
    assert img.std() > 5  # a rendered scene, not a blank frame


# ---- command sources and operator input ---------------------------------------------------------------------


def test_parse_cmd():
    np.testing.assert_allclose(parse_cmd(" 0.5, 0 ,-0.2"), [0.5, 0.0, -0.2])
    for bad in ("", "1,2", "1,2,3,4", "a,b,c", "nan,0,0", "inf,0,0"):
        with pytest.raises(UserError):
            parse_cmd(bad)
    np.testing.assert_allclose(ConstantCommand.parse("1,0,0").command(5.0), [1, 0, 0])


def test_command_profile_step_and_linear(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text(yaml.safe_dump({"points": [[0, 0, 0, 0], [1, 1, 0, 0.5], [2, 0.5, 0, 0]]}))
    step = CommandProfile.load(f)
    assert step.interpolation == "step" and step.duration_s == 2.0
    np.testing.assert_allclose(step.command(0.5), [0, 0, 0])
    np.testing.assert_allclose(step.command(1.0), [1, 0, 0.5])
    np.testing.assert_allclose(step.command(9.0), [0.5, 0, 0])
    f.write_text(yaml.safe_dump({"interpolation": "linear", "points": [[0, 0, 0, 0], [1, 1, 0, 0.5]]}))
    lin = CommandProfile.load(f)
    np.testing.assert_allclose(lin.command(0.5), [0.5, 0, 0.25])
    np.testing.assert_allclose(lin.command(-1.0), [0, 0, 0])
    np.testing.assert_allclose(lin.command(3.0), [1, 0, 0.5])


@pytest.mark.parametrize(
    ("name", "text", "field"),
    [
        ("a.yaml", "points: [[1, 0, 0, 0], [0.5, 0, 0, 0]]\n", "points"),
        ("a.yaml", "points: [[0, 0, 0]]\n", "points"),
        ("a.yaml", "points: []\n", "points"),
        ("a.yaml", "points: [[0, 0, 0, 0]]\nspeed: 3\n", "speed"),
        ("a.yaml", "points: [[0, 0, 0, 0]]\ninterpolation: cubic\n", "interpolation"),
        ("a.csv", "t,vx,vy,wz\n0,0,0\n", "line 2"),
        ("a.csv", "0,0,0,zero\n", "line 1"),
        ("a.txt", "0,0,0,0\n", ""),
    ],
)
def test_bad_command_profiles_name_the_field(tmp_path, name, text, field):
    f = tmp_path / name
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        CommandProfile.load(f)
    assert info.value.field == field and str(f) in str(info.value)


def test_keyboard_teleop_and_operator_keys():
    teleop = KeyboardCommand([(0.0, 1.0), (-0.5, 0.5), (-1.0, 1.0)], steps=(0.1, 0.1, 0.2))
    with open(__file__) as not_a_tty:
        op = KeyboardOperator(TerminalKeys(stream=not_a_tty), teleop)
        assert op.keys.is_tty is False and op.poll(0.0) == []  # not a terminal: reads nothing, never blocks
    events = op.feed("wwwaq g xrQ")
    assert events == [
        OperatorEvent.STOP,
        OperatorEvent.START_POLICY,
        OperatorEvent.STOP,
        OperatorEvent.ESTOP,
        OperatorEvent.RESET,
        OperatorEvent.QUIT,
    ]
    np.testing.assert_allclose(teleop.command(0.0), [0.3, 0.1, 0.2])
    op.feed("w" * 30 + "d" * 30)
    np.testing.assert_allclose(teleop.command(0.0), [1.0, -0.5, 0.2])  # kept inside the ranges
    op.feed("0")
    np.testing.assert_allclose(teleop.command(0.0), [0.0, 0.0, 0.0])


def test_scripted_operator_delivers_each_event_once_in_order():
    op = ScriptedOperator([(1.0, "stop"), (0.5, "start_policy")])
    assert op.poll(0.4) == []
    assert op.poll(1.2) == [OperatorEvent.START_POLICY, OperatorEvent.STOP]
    assert op.poll(5.0) == []
