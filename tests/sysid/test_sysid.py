"""``pie-deploy sysid`` on runs recorded from the simulated Lite3 with known, non-default drive parameters: the
parameters come back within 10 %, the override it writes loads as a profile and makes SimRobot reproduce the run,
and bad input is one line (exit 2)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from pie_deploy.cli import app
from pie_deploy.config.profile import load_profile
from pie_deploy.errors import UserError
from pie_deploy.simcheck.check import run_trials
from pie_deploy.simcheck.suites import expand, load_suite
from pie_deploy.sysid.data import load_recording
from pie_deploy.sysid.replay import DriveParams, replay
from tests.support.drive import PLANT as TRUE
from tests.support.drive import SHORT_STAND, WALKER, plant_sim, write_excitation, write_yaml
from tests.support.paths import BLIND_POLICY


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """A 4 s run recorded on the plant with 0.5 mrad of encoder noise: a 1 s stand-up from lying, then the trained
    walker sideways, turning and forward."""
    tmp = tmp_path_factory.mktemp("sysid")
    # The stand-up starts at once (the rest gate opened wide): the replay starts the robot at rest in the first
    # recorded pose, which a lying robot settling under damping for 0.2 s is not.
    safety = {"rest_speed_rad_s": 5.0, "rest_periods": 1}
    plant = write_yaml(tmp / "plant.yaml", {"sim": plant_sim(noise_rad=0.0005), "stand": SHORT_STAND, "safety": safety})
    args = ["run", "--robot", "sim", "--policy", str(WALKER), "--cmd-profile", str(write_excitation(tmp / "cmd.yaml")),
            "--duration", "4", "--record", str(tmp / "run"), "--profile", str(plant)]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    return tmp / "run"


def test_sysid_recovers_the_drive_within_10_percent(recorded: Path, tmp_path: Path):
    out = tmp_path / "drive.yaml"
    result = CliRunner().invoke(app, ["sysid", str(recorded), "--out", str(out), "--max-s", "4", "--json"])
    assert result.exit_code == 0, result.output
    doc = yaml.safe_load(result.stdout)  # JSON is YAML
    got = {(r["parameter"], r["group"]): (r["value"], r["std"]) for r in doc["rows"]}
    groups = ("HipX", "HipY", "Knee")
    for name in ("armature", "damping", "frictionloss"):
        for group, true in zip(groups, getattr(TRUE, name)):
            value, std = got[(name, group)]
            assert value == pytest.approx(true, rel=0.10), (name, group, value, std)
            assert 0 < std < 0.2 * true  # an uncertainty, and a small one
    assert got[("motor_strength", "all")][0] == pytest.approx(TRUE.motor_strength, rel=0.02)
    assert got[("delay_s", "all")][0] == pytest.approx(TRUE.delay_s, rel=0.10)
    assert doc["rms_rad"] < 0.001 < doc["rms_start_rad"]  # down to about the encoder noise

    # the override is a profile layer: SimRobot built from it replays the run about as well as the plant itself
    profile = load_profile(out)
    rec = load_recording(recorded, list(profile.joints.names), max_s=4)
    identified = DriveParams.from_profile(profile)
    steps = round(identified.delay_s / profile.sim.physics_dt)
    rms = float(np.sqrt(np.mean((replay(rec, profile, identified, steps) - rec.q[1:]) ** 2)))
    assert rms < 0.001
    assert "motor_strength" in out.read_text() and out.read_text().startswith("# Drive parameters identified")

    # and the trials run on it: the same smoke trial on the identified drive is another trial
    spec = expand(load_suite("smoke"))[0].with_policy(BLIND_POLICY)
    (default,) = run_trials([spec], workers=1)
    (tuned,) = run_trials([spec], workers=1, profile_files=[out])
    assert tuned.metrics != default.metrics


def test_bad_input_is_one_line_before_any_work(tmp_path: Path):
    """Each refusal is a UserError (``pie-deploy`` prints its one line and exits 2)."""
    runner = CliRunner()
    empty = tmp_path / "empty"
    empty.mkdir()
    for args, message in (
        ([str(tmp_path / "nothing")], "nothing: no such bag"),
        ([str(tmp_path), "--max-s", "nan"], "--max-s nan"),
        ([str(empty)], "empty: no bag found"),
    ):
        result = runner.invoke(app, ["sysid", *args])
        assert isinstance(result.exception, UserError) and message in str(result.exception), result.output
        assert "\n" not in str(result.exception)


def test_a_real_robot_bag_with_states_at_1_khz_pairs_each_command_with_the_state_it_was_computed_from(tmp_path: Path):
    """States at 1 kHz, commands at 50 Hz (what a Lite3 bag holds): each command meets the newest state at or
    before its stamp, and the replay from the first state reproduces the recorded joints exactly."""
    from hal.sim.robot import SimRobot, Spawn
    from hal.types import JointCommand
    from pie_deploy.recording.recorder import Recorder

    profile = load_profile()
    robot = SimRobot(profile, realtime=True, spawn=Spawn("standing"))  # send() only stores; step() advances
    stand, rng = profile.stand, np.random.default_rng(3)
    with Recorder(tmp_path / "lite3", list(profile.joints.names)) as rec:
        rec.write_state(robot.read_state())
        for _ in range(60):
            target = stand.pose_array + rng.normal(0.0, 0.05, 12)
            cmd = JointCommand(robot.clock.now(), target, np.zeros(12), np.zeros(12), np.full(12, 40.0), np.ones(12))
            robot.send(cmd)
            rec.write_command(cmd)
            for _ms in range(20):  # 1 ms state stream between two commands
                robot.step(0.001)
                rec.write_state(robot.read_state())
    recording = load_recording(tmp_path / "lite3", list(profile.joints.names))
    assert recording.periods == 59  # the last command has no next one to pair with
    np.testing.assert_allclose(np.diff(recording.stamps), 0.02)
    predicted = replay(recording, profile, DriveParams.from_profile(profile), 0)
    np.testing.assert_allclose(predicted, recording.q[1:], atol=1e-9)
