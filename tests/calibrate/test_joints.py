"""Joint calibration: offsets, sign errors, swaps and limits from a known pose; motion checks; simulated robot."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hal.geometry import LYING_POSE, foot_positions
from pie_deploy.calibrate.joints import (
    JointMotion,
    MotionConfig,
    analyse_motions,
    analyse_pose,
    calibrate_joints,
    describe_motion,
)
from pie_deploy.calibrate.operator import MotionObservation
from pie_deploy.config.profile import load_profile
from pie_deploy.errors import CheckFailed, UserError
from tests.support.calibrate import run_calibrate, through_the_driver

PROF = load_profile()
NAMES = PROF.joints.names
STAND = PROF.stand.pose_array


def idx(name: str) -> int:
    return NAMES.index(name)


def test_pose_offsets_signs_swaps_and_limits():
    reading = STAND.copy()
    reading[idx("FL_Knee")] += 0.1
    reading[idx("HR_HipX")] -= 0.05
    reading[[idx("FR_HipY"), idx("FR_Knee")]] = reading[[idx("FR_Knee"), idx("FR_HipY")]]
    reading[idx("HL_Knee")] *= -1
    noise = np.random.default_rng(0).normal(0, 0.002, (20, 12))
    res = analyse_pose(reading + noise, STAND, PROF.joints)
    assert res.offset[idx("FL_Knee")] == pytest.approx(0.1, abs=0.003)
    assert res.offset[idx("HR_HipX")] == pytest.approx(-0.05, abs=0.003)
    assert res.swapped_pairs == [("FR_HipY", "FR_Knee")]
    assert res.sign_errors == ["HL_Knee"]
    assert {idx("FR_HipY"), idx("FR_Knee"), idx("HL_Knee")} == set(res.suspect)
    assert res.offset[idx("HL_Knee")] == 0.0  # a sign error is not written as an offset
    limits = {f.joints[0] for f in res.findings if f.kind == "limit"}
    assert limits == {"FR_HipY", "FR_Knee", "HL_Knee"}
    untouched = [i for i in range(12) if NAMES[i] not in ("FL_Knee", "HR_HipX")]
    assert np.all(res.offset[untouched] == 0.0)


def test_pose_far_off_is_a_mismatch_not_an_offset():
    reading = LYING_POSE.copy()
    reading[idx("FL_HipY")] += 0.6
    res = analyse_pose(reading, LYING_POSE, PROF.joints)
    assert [f.kind for f in res.findings] == ["mismatch"]
    assert res.offset[idx("FL_HipY")] == 0.0


def test_motion_descriptions_match_the_kinematics():
    """+HipX moves the foot to the robot's right, +HipY swings it forward, +Knee folds (foot back and up)."""
    base = foot_positions(STAND)
    for leg, name in enumerate(("FL", "FR", "HL", "HR")):
        for joint, axis, sign in (("HipX", 1, -1), ("HipY", 0, +1)):
            q = STAND.copy()
            q[idx(f"{name}_{joint}")] += 0.05
            move = foot_positions(q)[leg] - base[leg]
            assert np.sign(move[axis]) == sign
        assert "right" in describe_motion(f"{name}_HipX", 0.1) and "left" in describe_motion(f"{name}_HipX", -0.1)
        assert "forward" in describe_motion(f"{name}_HipY", 0.1)
        assert "folds" in describe_motion(f"{name}_Knee", 0.1)


def _motion(j: int, moved: int, amount: float, seen: str | None = None, as_expected: bool = True) -> JointMotion:
    response = np.zeros(12)
    response[moved] = amount
    obs = None if seen is None else MotionObservation(seen, as_expected)
    return JointMotion(j, 0.1, response, obs)


def test_motion_analysis_names_swaps_from_readings_and_from_the_operator():
    a, b, c = idx("FL_HipX"), idx("HR_Knee"), idx("FR_HipY")
    # readings: a motion on a shows up on b and vice versa
    found = analyse_motions([_motion(a, b, 0.09), _motion(b, a, 0.09), _motion(c, c, 0.09)], NAMES)
    assert [(f.kind, f.joints) for f in found] == [("swap", ("FL_HipX", "HR_Knee"))]
    # a swap wired consistently: the readings look fine, the operator sees the other leg move
    found = analyse_motions(
        [_motion(a, a, 0.09, seen="HR_Knee"), _motion(b, b, 0.09, seen="FL_HipX"), _motion(c, c, 0.09, seen="FR_HipY")],
        NAMES,
    )
    assert [(f.kind, f.joints) for f in found] == [("swap", ("FL_HipX", "HR_Knee"))]
    found = analyse_motions([_motion(a, a, 0.01), _motion(b, b, -0.09), _motion(c, a, 0.08)], NAMES)
    assert [(f.kind, f.joints[0]) for f in found] == [
        ("still", "FL_HipX"),
        ("direction", "HR_Knee"),
        ("crossed", "FR_HipY"),
    ]
    found = analyse_motions([_motion(c, c, 0.09, seen="FR_HipY", as_expected=False)], NAMES)
    assert [f.kind for f in found] == ["direction"]


def test_motion_config_refuses_high_gain_or_amplitude():
    with pytest.raises(ValueError):
        MotionConfig(kp=80.0)
    with pytest.raises(ValueError):
        MotionConfig(amplitude=0.5)


# --- on the simulated robot ---------------------------------------------------------------------------------------


def sim_joints(move: bool = True, **faults):
    from pie_deploy.commands.calibrate import _sim_joints, raw_profile

    off = [f"{k}={v}" for k, v in faults.get("offsets", {}).items()]
    bus, operator = _sim_joints(
        raw_profile(PROF), PROF, "stand", off, faults.get("swap"), faults.get("signs", []), STAND
    )
    with bus:
        return calibrate_joints(bus, bus.clock, PROF.joints, STAND, operator, MotionConfig(), move=move)


def test_sim_joint_offsets_recovered_within_0_01_rad():
    cal = sim_joints(move=False, offsets={"FL_Knee": 0.1, "HR_HipX": -0.1, "HL_HipY": 0.1})
    for name, value in (("FL_Knee", 0.1), ("HR_HipX", -0.1), ("HL_HipY", 0.1)):
        assert cal.pose.offset[idx(name)] == pytest.approx(value, abs=0.01)
    others = [i for i in range(12) if NAMES[i] not in ("FL_Knee", "HR_HipX", "HL_HipY")]
    assert np.all(cal.pose.offset[others] == 0.0)
    assert not cal.problems


def test_sim_healthy_robot_passes_the_motion_stage():
    cal = sim_joints()
    assert cal.motion is not None and len(cal.motion.motions) == 12
    assert not cal.problems, [f.message for f in cal.problems]
    for m in cal.motion.motions:
        assert m.own == pytest.approx(m.delta, abs=0.05)


@pytest.mark.parametrize("pair", [("FL_HipY", "FR_HipY"), ("HL_HipX", "HR_HipX")])
def test_sim_swapped_joints_of_one_kind_are_named_by_the_motion_stage(pair):
    cal = sim_joints(swap=",".join(pair))
    assert not cal.pose.swapped_pairs  # the same stand angle: the pose cannot tell them apart
    assert cal.swapped_pairs == [pair]


def test_sim_swapped_joints_of_two_kinds_and_a_sign_error_are_named_by_the_pose():
    cal = sim_joints(swap="FR_HipY,FR_Knee", signs=["HL_Knee"])
    assert cal.swapped_pairs == [("FR_HipY", "FR_Knee")]
    assert cal.pose.sign_errors == ["HL_Knee"]
    assert {"FR_HipY", "FR_Knee", "HL_Knee"} <= set(cal.motion.skipped)


def test_cli_joints_writes_offsets_and_refuses_to_write_a_swap(tmp_path):
    out = tmp_path / "robot.yaml"
    res = run_calibrate(["joints", "--yes", "--no-move", "--out", str(out), "--sim-offset", "FL_Knee=0.1", "--json"])
    assert res.exit_code == 0, res.output
    assert load_profile(out).joints.position_offset_array[idx("FL_Knee")] == pytest.approx(0.1, abs=0.01)
    doc = json.loads(res.stdout[res.stdout.index("{") :])  # --json: the measurement and the verdict
    assert doc["routine"] == "joints" and doc["passed"] is True and doc["written"] == str(out)
    assert doc["offsets"]["FL_Knee"] == pytest.approx(0.1, abs=0.01) and doc["offsets"]["FR_Knee"] == 0.0
    res = run_calibrate(["joints", "--yes", "--out", str(tmp_path / "b.yaml"), "--sim-swap", "FL_HipY,FR_HipY"])
    assert isinstance(res.exception, CheckFailed)  # exit code 1
    assert "swapped FL_HipY/FR_HipY" in str(res.exception)
    assert not (tmp_path / "b.yaml").exists()


@pytest.mark.parametrize(
    "args",
    [["--pose", "1,2,3"], ["--kp", "100"], ["--amplitude", "0.5"], ["--sim-swap", "FL_Knee"], ["--sim-offset", "X=1"]],
)
def test_cli_joints_bad_input_moves_nothing(tmp_path, args):
    res = run_calibrate(["joints", "--yes", "--out", str(tmp_path / "r.yaml"), *args])
    assert isinstance(res.exception, UserError), res.output  # the entry point prints one line, exit code 2
    assert not (tmp_path / "r.yaml").exists()


def test_written_joint_offsets_make_the_driver_deliver_true_angles(tmp_path):
    from hal.sim.robot import SensorFaults, SimRobot

    out = tmp_path / "robot.yaml"
    args = ["joints", "--yes", "--no-move", "--out", str(out), "--sim-offset", "FL_Knee=0.1", "--sim-offset",
            "HR_HipY=-0.08"]  # fmt: skip
    assert run_calibrate(args).exit_code == 0
    calibrated = load_profile(out)
    offsets = np.zeros(12)
    offsets[[idx("FL_Knee"), idx("HR_HipY")]] = [0.1, -0.08]
    robot = SimRobot(PROF, spawn="standing", sensor_faults=SensorFaults(joint_offsets=tuple(offsets)))
    robot.step(0.5)
    state = robot.read_state()
    delivered = through_the_driver(state, calibrated, calibrated.joints.position_offset_array)
    assert np.max(np.abs(state.q - robot.ground_truth().q)) > 0.07
    np.testing.assert_allclose(delivered.q, robot.ground_truth().q, atol=0.01)
