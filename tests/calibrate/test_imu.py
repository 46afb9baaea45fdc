"""IMU calibration: gyro unit and frame from data, gravity attitude and bias, synthetic and on the simulated robot."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hal.geometry import rotation_vector, rpy_to_matrix
from pie_deploy.calibrate.imu import ImuSamples, analyse_rest, analyse_rotation, gravity_attitude
from pie_deploy.calibrate.sim_operator import guided_rotation_rpy
from tests.support.calibrate import run_calibrate, through_the_driver

DT = 0.02


def recording(unit: str, frame: str, rpy_fn=guided_rotation_rpy, duration=10.0, bias=(0.0, 0.0, 0.0), noise=0.0):
    t = np.arange(0, duration, DT)
    rpy = np.array([rpy_fn(x) for x in t])
    rot = rpy_to_matrix(rpy)
    h = 1e-4  # body angular velocity from the analytic trajectory
    rot_h = rpy_to_matrix(np.array([rpy_fn(x + h) for x in t]))
    w_body = rotation_vector(np.einsum("nji,njk->nik", rot, rot_h)) / h
    w = np.einsum("nij,nj->ni", rot, w_body) if frame == "world" else w_body
    w = w * (180 / math.pi if unit == "deg_s" else 1.0) + np.asarray(bias)
    w = w + np.random.default_rng(0).normal(0, noise, w.shape)
    acc = np.einsum("nji,j->ni", rot, [0, 0, 9.81])
    return ImuSamples(t, rpy, w, acc)


@pytest.mark.parametrize("unit", ["rad_s", "deg_s"])
@pytest.mark.parametrize("frame", ["body", "world"])
def test_unit_and_frame_identified_from_a_guided_rotation(unit, frame):
    result = analyse_rotation(recording(unit, frame, noise=0.01))
    assert (result.unit, result.frame) == (unit, frame), result
    assert result.separation > 0.3
    other = next(f for f in result.fits if f.frame != frame)
    best = next(f for f in result.fits if f.frame == frame)
    assert best.residual < 0.05 < other.residual


def test_bias_is_removed_before_the_fit():
    bias = np.array([0.02, -0.01, 0.03])
    result = analyse_rotation(recording("rad_s", "body", bias=bias), bias_raw=bias)
    assert (result.unit, result.frame) == ("rad_s", "body")


def test_rotation_about_one_axis_cannot_tell_the_frame():
    def yaw_only(t):
        return np.array([0.0, 0.0, math.radians(90) * math.sin(t)])

    result = analyse_rotation(recording("deg_s", "world", rpy_fn=yaw_only))
    assert result.unit == "deg_s"
    assert result.frame is None and "tilt" in result.problem


def test_too_little_rotation_is_reported():
    def nudge(t):
        return np.array([0.0, math.radians(2) * math.sin(t), 0.0])

    result = analyse_rotation(recording("rad_s", "body", rpy_fn=nudge))
    assert result.unit is None and result.frame is None and "turn it further" in result.problem


def test_gyro_that_does_not_follow_the_orientation_is_not_identified():
    rec = recording("rad_s", "body")
    scrambled = ImuSamples(rec.t, rec.rpy, rec.gyro[:, [2, 0, 1]], rec.acc)
    result = analyse_rotation(scrambled)
    assert result.frame is None and result.unit is None


def test_gravity_attitude_and_rest_bias():
    rpy = np.array([0.1, -0.2, 1.0])
    acc = rpy_to_matrix(rpy).T @ [0, 0, 9.81]
    roll, pitch = gravity_attitude(acc)
    assert roll == pytest.approx(0.1) and pitch == pytest.approx(-0.2)
    n = 100
    rest = analyse_rest(
        ImuSamples(np.arange(n) * DT, np.tile(rpy, (n, 1)), np.tile([0.01, 0.0, -0.02], (n, 1)), np.tile(acc, (n, 1)))
    )
    assert rest.attitude_error_deg < 1e-6
    np.testing.assert_allclose(rest.gyro_bias_raw, [0.01, 0.0, -0.02])
    # an attitude filter that reports 3 deg off the gravity direction is caught
    off = analyse_rest(
        ImuSamples(
            np.arange(n) * DT,
            np.tile(rpy + np.array([0.0, math.radians(3), 0]), (n, 1)),
            np.zeros((n, 3)),
            np.tile(acc, (n, 1)),
        )
    )
    assert off.attitude_error_deg == pytest.approx(3.0, abs=1e-6)


# --- on the simulated robot: the routine sees only the JointBus, a simulated operator turns the robot -------------


def sim_imu(**faults):
    from hal.sim.robot import SensorFaults, SimRobot
    from pie_deploy.calibrate.imu import calibrate_imu
    from pie_deploy.calibrate.sim_operator import SimOperator
    from pie_deploy.config.profile import load_profile

    prof = load_profile()
    robot = SimRobot(prof, spawn="hanging", control_dt=0.005, sensor_faults=SensorFaults(**faults))
    with robot:
        return calibrate_imu(robot, robot.clock, SimOperator(robot, rotation_s=6.0), prof.damping.kd, 1.0, 6.0)


@pytest.mark.parametrize(
    ("faults", "unit", "frame"),
    [
        ({}, "rad_s", "body"),
        ({"gyro_deg_s": True}, "deg_s", "body"),
        ({"gyro_world_frame": True}, "rad_s", "world"),
        ({"gyro_deg_s": True, "gyro_world_frame": True}, "deg_s", "world"),
    ],
)
def test_sim_gyro_unit_and_frame_identified(faults, unit, frame):
    cal = sim_imu(**faults)
    assert (cal.rotation.unit, cal.rotation.frame) == (unit, frame), cal.rotation
    assert cal.rest.attitude_error_deg < 0.5  # the simulated attitude matches gravity
    assert np.all(np.abs(cal.gyro_bias) < 0.01)


def test_cli_imu_writes_unit_frame_and_bias(tmp_path):
    from pie_deploy.config.profile import load_profile

    out = tmp_path / "robot.yaml"
    res = run_calibrate(
        [
            "imu",
            "--yes",
            "--out",
            str(out),
            "--rest-s",
            "0.5",
            "--rotation-s",
            "6",
            "--sim-gyro-deg-s",
            "--sim-gyro-world",
            "--json",
        ]
    )
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout[res.stdout.index("{") :])
    assert (doc["gyro_unit"], doc["gyro_frame"], doc["passed"]) == ("deg_s", "world", True)
    assert "gyro_unit rad_s -> deg_s" in res.output and "gyro_frame body -> world" in res.output
    imu = load_profile(out).imu
    assert (imu.gyro_unit, imu.gyro_frame) == ("deg_s", "world")
    assert len(imu.gyro_bias) == 3


def test_cli_imu_too_short_a_rotation_is_refused_before_anything_runs(tmp_path):
    res = run_calibrate(["imu", "--yes", "--out", str(tmp_path / "r.yaml"), "--rotation-s", "0.5"])
    assert res.exit_code == 2
    assert not (tmp_path / "r.yaml").exists()


def test_written_imu_calibration_makes_the_driver_deliver_body_rad_s(tmp_path):
    from hal.sim.robot import SensorFaults, SimRobot
    from pie_deploy.calibrate.sim_operator import SimOperator
    from pie_deploy.config.profile import load_profile

    out = tmp_path / "robot.yaml"
    res = run_calibrate(["imu", "--yes", "--out", str(out), "--rest-s", "0.5", "--rotation-s", "6",
                         "--sim-gyro-deg-s", "--sim-gyro-world"])  # fmt: skip
    assert res.exit_code == 0, res.output
    calibrated = load_profile(out)
    robot = SimRobot(load_profile(), spawn="hanging", control_dt=0.005,
                     sensor_faults=SensorFaults(gyro_deg_s=True, gyro_world_frame=True))  # fmt: skip
    operator = SimOperator(robot, rotation_s=6.0)
    for k in range(700):  # part-way through the guided turn: tipped and turning
        operator.tick("rotate", k * 0.005)
        robot.step(0.005)
    state = robot.read_state()
    truth = robot.ground_truth().ang_vel_body
    assert np.linalg.norm(truth) > 0.3
    assert np.linalg.norm(state.imu.gyro - truth) > 10  # what the robot sends is far off
    np.testing.assert_allclose(through_the_driver(state, calibrated).imu.gyro, truth, atol=2e-3)
