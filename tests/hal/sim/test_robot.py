"""SimRobot behaves like the Lite3 drive and reports what the UDP driver would: standing, sagging, damping, faults."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from hal import geometry
from hal.geometry import quat_to_rpy
from hal.sim.robot import DynamicsRandomisation, SensorFaults, SimRobot, Spawn
from hal.types import JointCommand
from pie_deploy.config.profile import load_profile, profile_from_dict
from pie_deploy.config.schema import to_dict

STAND = np.tile([0.0, -0.8, 1.6], 4)


@pytest.fixture(scope="module")
def profile():
    return load_profile()


def _profile_with(profile, **sim):
    data = to_dict(profile)
    data.pop("sources")
    data["sim"].update(sim)
    return profile_from_dict(data)


def _hold(robot: SimRobot, kp: float, kd: float, seconds: float, q=STAND) -> list:
    cmd = JointCommand.hold(q, kp, kd)
    truths = []
    for _ in range(round(seconds / robot.control_dt)):
        robot.send(cmd)
        truths.append(robot.ground_truth())
    return truths


def test_stands_ten_seconds_at_the_stand_up_gains(profile):
    robot = SimRobot(profile)
    start = robot.ground_truth().base_pos.copy()
    truths = _hold(robot, 100.0, 2.5, 10.0)
    fk = geometry.stand_height(STAND)
    heights = np.array([t.base_pos[2] for t in truths])
    assert np.all(np.abs(heights - fk) < 0.02), (heights.min(), heights.max(), fk)
    rpy = np.degrees(np.array([t.rpy for t in truths]))
    assert np.abs(rpy[:, :2]).max() < 2.0
    drift = np.linalg.norm(truths[-1].base_pos[:2] - start[:2])
    assert drift < 0.05
    assert robot.clock.now() == pytest.approx(10.0)
    assert not truths[-1].body_collision
    assert np.all(truths[-1].foot_clearance < 0.002)


def test_sags_at_policy_gains_but_stays_up(profile):
    robot = SimRobot(profile)
    truths = _hold(robot, 30.0, 1.0, 3.0)
    fk = geometry.stand_height(STAND)
    height = truths[-1].base_pos[2]
    pitch = math.degrees(truths[-1].rpy[1])
    sag_cm = (fk - height) * 100
    print(f"\nsag at kp 30 / kd 1: base {height:.3f} m vs FK {fk:.3f} m ({sag_cm:.1f} cm), pitch {pitch:.1f} deg")
    assert fk - height > 0.03  # sags markedly under its weight
    assert height > 0.18  # but does not lie down
    assert abs(math.degrees(truths[-1].rpy[0])) < 5


def test_damping_sinks_without_exploding(profile):
    robot = SimRobot(profile)
    cmd = JointCommand.damping(5.0)
    speeds = []
    for _ in range(150):
        robot.send(cmd)
        speeds.append(np.linalg.norm(robot.ground_truth().lin_vel_world))
    gt = robot.ground_truth()
    assert gt.base_pos[2] < 0.12  # down
    assert max(speeds) < 1.5  # slowly, not in a heap
    assert np.all(np.isfinite(gt.q)) and np.all(np.abs(gt.dq) < 1.0)


def test_no_gains_collapses_with_finite_state(profile):
    robot = SimRobot(profile)
    cmd = JointCommand()
    for _ in range(100):
        robot.send(cmd)
        state = robot.read_state()
        assert state.is_finite() and np.all(np.isfinite(state.tau)) and np.all(np.isfinite(state.imu.acc))
    assert robot.ground_truth().base_pos[2] < 0.12
    assert robot.ground_truth().body_collision


def test_drive_law_and_saturation(profile):
    robot = SimRobot(profile, spawn="hanging")
    q_des = STAND + 0.05
    cmd = JointCommand(q=q_des, dq=np.full(12, 0.3), tau_ff=np.full(12, 0.5), kp=np.full(12, 20.0), kd=np.full(12, 0.7))
    robot.send(cmd)
    robot.step(0.0)
    import mujoco

    mujoco.mj_forward(robot.model, robot.data)  # actuator forces for the current state
    gt = robot.ground_truth()
    expected = 20.0 * (q_des - gt.q) + 0.7 * (0.3 - gt.dq) + 0.5
    np.testing.assert_allclose(gt.tau, expected, atol=1e-9)
    # a huge error saturates at the profile's torque limits
    robot.send(JointCommand.hold(STAND + 1.0, 500.0, 0.0))
    mujoco.mj_forward(robot.model, robot.data)
    tau = robot.ground_truth().tau
    limits = profile.joints.torque_array
    assert np.all(np.abs(tau) <= limits + 1e-9)
    assert np.any(np.isclose(np.abs(tau), limits))


def test_state_matches_ground_truth_and_units(profile):
    robot = SimRobot(profile, spawn=Spawn("standing", yaw=0.5))
    _hold(robot, 100.0, 2.5, 0.5)
    state, gt = robot.read_state(), robot.ground_truth()
    assert state.stamp == pytest.approx(0.5) and state.tick == 500
    np.testing.assert_allclose(state.q, gt.q)
    np.testing.assert_allclose(state.dq, gt.dq)
    np.testing.assert_allclose(state.imu.rpy, gt.rpy)
    assert state.imu.rpy[2] == pytest.approx(0.5, abs=0.01)
    np.testing.assert_allclose(state.imu.gyro, gt.ang_vel_body)
    assert state.imu.acc[2] == pytest.approx(9.81, abs=0.3)  # specific force at rest
    assert not state.imu.is_all_zero()


def test_quat_to_rpy_is_intrinsic_zyx():
    import mujoco

    rpy = np.array([0.1, -0.2, 0.3])

    def axis_quat(axis: int, angle: float) -> np.ndarray:
        q = np.zeros(4)
        q[0] = math.cos(angle / 2)
        q[1 + axis] = math.sin(angle / 2)
        return q

    zy, quat = np.zeros(4), np.zeros(4)  # intrinsic Z-Y-X: q = qz(yaw) * qy(pitch) * qx(roll)
    mujoco.mju_mulQuat(zy, axis_quat(2, rpy[2]), axis_quat(1, rpy[1]))
    mujoco.mju_mulQuat(quat, zy, axis_quat(0, rpy[0]))
    np.testing.assert_allclose(quat_to_rpy(quat), rpy, atol=1e-12)


def test_system_delay_holds_the_previous_command(profile):
    dyn = DynamicsRandomisation(system_delay_s=0.01)
    delayed = SimRobot(profile, spawn="hanging", dynamics=dyn)
    manual = SimRobot(profile, spawn="hanging", realtime=True)
    first = JointCommand.hold(STAND, 20.0, 0.5)
    second = JointCommand.hold(STAND + 0.3, 20.0, 0.5)
    delayed.send(first)
    delayed.send(second)
    manual.step(0.01)  # each command takes effect 10 ms after it is sent
    manual.send(first)
    manual.step(0.02)
    manual.send(second)
    manual.step(0.01)
    np.testing.assert_allclose(delayed.ground_truth().q, manual.ground_truth().q, atol=1e-12)
    assert delayed.clock.now() == pytest.approx(manual.clock.now())
    undelayed = SimRobot(profile, spawn="hanging")
    undelayed.send(first)
    undelayed.send(second)
    assert not np.allclose(undelayed.ground_truth().q, delayed.ground_truth().q, atol=1e-6)


def test_state_latency(profile):
    robot = SimRobot(_profile_with(profile, state_latency_s=0.03), spawn="hanging")
    truth = {}
    cmd = JointCommand.hold(STAND + 0.3, 20.0, 0.5)
    reference = SimRobot(profile, spawn="hanging", realtime=True)
    reference.send(cmd)
    for _ in range(200):
        reference.step(0.001)
        truth[reference.data.time.__round__(6)] = reference.ground_truth().q
    for _ in range(5):
        robot.send(cmd)
    state = robot.read_state()
    assert robot.clock.now() == pytest.approx(0.1)
    assert state.tick == 70 and state.stamp == pytest.approx(0.1)  # measured 30 ms ago, available now
    np.testing.assert_allclose(state.q, truth[0.07], atol=1e-12)


def test_sensor_noise_is_seeded(profile):
    noisy = _profile_with(profile, gyro_noise_std=0.01, joint_position_noise_std=0.001)
    a, b, c = SimRobot(noisy, seed=1), SimRobot(noisy, seed=1), SimRobot(noisy, seed=2)
    sa, sb, sc = a.read_state(), b.read_state(), c.read_state()
    np.testing.assert_array_equal(sa.q, sb.q)
    assert not np.array_equal(sa.q, sc.q)
    assert 0 < np.abs(sa.q - a.ground_truth().q).max() < 0.01


def test_gyro_faults(profile):
    healthy = SimRobot(profile, spawn=Spawn("standing", yaw=1.0))
    deg = SimRobot(profile, spawn=Spawn("standing", yaw=1.0), sensor_faults=SensorFaults(gyro_deg_s=True))
    world = SimRobot(profile, spawn=Spawn("standing", yaw=1.0), sensor_faults=SensorFaults(gyro_world_frame=True))
    for r in (healthy, deg, world):
        r.data.qvel[3:6] = [1.0, 0.0, 0.0]
    np.testing.assert_allclose(healthy.read_state().imu.gyro, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(deg.read_state().imu.gyro, [math.degrees(1.0), 0.0, 0.0])
    np.testing.assert_allclose(world.read_state().imu.gyro, [math.cos(1.0), math.sin(1.0), 0.0], atol=1e-12)


def test_joint_faults_apply_to_state_and_commands(profile):
    offsets = [0.0] * 12
    offsets[2] = 0.1
    signs = [1.0] * 12
    signs[0] = -1.0
    faults = SensorFaults(joint_offsets=tuple(offsets), swap=(1, 4), joint_signs=tuple(signs))
    robot = SimRobot(profile, spawn="hanging", sensor_faults=faults)
    target = STAND.copy()
    target[1] = -0.3  # slot 1 is wired to physical joint 4 (FR_HipY)
    target[0] = 0.2  # slot 0 is sign-flipped
    for _ in range(50):
        robot.send(JointCommand.hold(target, 100.0, 2.5))
    gt, state = robot.ground_truth(), robot.read_state()
    assert gt.q[4] == pytest.approx(-0.3, abs=0.03) and gt.q[1] == pytest.approx(-0.8, abs=0.03)
    assert gt.q[0] == pytest.approx(-0.2, abs=0.02)
    assert gt.q[2] == pytest.approx(1.5, abs=0.03)  # the drive settles at q_des - offset
    np.testing.assert_allclose(state.q[[0, 1, 2, 4]], [-gt.q[0], gt.q[4], gt.q[2] + 0.1, gt.q[1]])
    with pytest.raises(ValueError):
        SensorFaults(swap=(3, 3))


def test_dynamics_randomisation(profile):
    base = SimRobot(profile)
    dyn = DynamicsRandomisation(payload_kg=1.5, com_shift=(0.02, 0, 0), kp_factor=0.8, motor_strength=0.9, friction=0.4)
    robot = SimRobot(profile, dynamics=dyn)
    torso = robot._base_id
    assert robot.model.body_mass[torso] == pytest.approx(base.model.body_mass[torso] + 1.5)
    assert robot.model.body_ipos[torso][0] == pytest.approx(0.02)
    np.testing.assert_allclose(robot.model.actuator_forcerange, base.model.actuator_forcerange * 0.9)
    assert robot.model.geom_friction[robot._foot_ids[0], 0] == pytest.approx(0.4)
    robot.send(JointCommand.hold(STAND, 50.0, 1.0))
    assert robot.model.actuator_gainprm[0, 0] == pytest.approx(50.0 * 0.8 * 0.9)
    # a heavier robot sags more at the same gains
    _hold(base, 30.0, 1.0, 1.0)
    _hold(robot, 30.0, 1.0, 1.0)
    assert robot.ground_truth().base_pos[2] < base.ground_truth().base_pos[2]
    # reset to nominal restores the plant
    robot.reset(dynamics=DynamicsRandomisation())
    assert robot.model.body_mass[torso] == pytest.approx(base.model.body_mass[torso])
    scaled = SimRobot(profile, dynamics=DynamicsRandomisation(init_joint_pos_factor=0.9))
    np.testing.assert_allclose(scaled.ground_truth().q, STAND * 0.9)


def test_spawns(profile):
    lying = SimRobot(profile, spawn="lying")
    _hold(lying, 100.0, 2.5, 1.0, q=geometry.LYING_POSE)
    assert lying.ground_truth().base_pos[2] < 0.13
    hanging = SimRobot(profile, spawn=Spawn("hanging", x=1.0, y=-0.5, yaw=0.7, height=0.6))
    _hold(hanging, 100.0, 2.5, 1.0, q=STAND + 0.2)
    gt = hanging.ground_truth()
    np.testing.assert_allclose(gt.base_pos, [1.0, -0.5, 0.6], atol=0.005)
    assert gt.rpy[2] == pytest.approx(0.7, abs=0.01)
    np.testing.assert_allclose(gt.q, STAND + 0.2, atol=0.03)
    with pytest.raises(ValueError, match="spawn"):
        Spawn("sitting")


def test_bad_command_is_refused_before_time_moves(profile):
    robot = SimRobot(profile)
    bad = JointCommand.hold(STAND, 30.0, 1.0)
    bad.q = np.zeros(11)
    with pytest.raises(ValueError, match="12 finite"):
        robot.send(bad)
    nan = JointCommand.hold(STAND, 30.0, 1.0)
    nan.kp[3] = np.nan
    with pytest.raises(ValueError):
        robot.send(nan)
    assert robot.clock.now() == 0.0


def test_send_copies_a_command_of_any_float_form_and_refuses_misshaped_fields(profile):
    """The drive's private copy is the command's floats whatever arrays carry them (float64, float32, lists);
    fields whose lengths only add up to 60 together are still refused."""
    from hal.sim.robot import _checked

    rng = np.random.default_rng(3)
    base = JointCommand(0.25, *(rng.normal(size=12) for _ in range(5)))
    fields = ("q", "dq", "tau_ff", "kp", "kd")
    for convert in (lambda a: a, lambda a: a.astype(np.float32), lambda a: a.tolist()):
        cmd = JointCommand(base.stamp, *(convert(getattr(base, f)) for f in fields))
        copy = _checked(cmd)
        assert copy.stamp == base.stamp
        for f in fields:
            value = getattr(copy, f)
            assert value.dtype == np.float64 and value.shape == (12,)
            assert np.array_equal(value, np.asarray(getattr(cmd, f), dtype=np.float64))
            assert not np.shares_memory(value, np.asarray(getattr(cmd, f)))
    uneven = JointCommand(0.0, np.zeros(11), np.zeros(13), np.zeros(12), np.zeros(12), np.zeros(12))
    with pytest.raises(ValueError, match=r"JointCommand\.q must be 12 finite"):
        _checked(uneven)
    for f in fields:
        for bad in (np.nan, np.inf, -np.inf):
            cmd = JointCommand(0.0, *(getattr(base, g).copy() for g in fields))
            getattr(cmd, f)[5] = bad
            with pytest.raises(ValueError, match=rf"JointCommand\.{f} must be 12 finite"):
                _checked(cmd)


def test_joint_reads_are_the_datas_joints(profile):
    """State and ground truth read the joints through views of the data (the Lite3's addresses run in order):
    the same floats as indexing by the joints' addresses, in copies of their own."""
    robot = SimRobot(profile)
    robot.send(JointCommand.hold(STAND + 0.1, 30.0, 1.0))
    assert all(view is not None for view in robot._joint_views)
    d = robot.data
    truth, state = robot.ground_truth(), robot.read_state()
    assert np.array_equal(truth.q, d.qpos[robot._qadr]) and np.array_equal(truth.dq, d.qvel[robot._vadr])
    assert np.array_equal(truth.tau, d.actuator_force[robot._act])
    for array in (truth.q, truth.dq, truth.tau, state.q, state.dq, state.tau):
        assert not np.shares_memory(array, d.qpos) and not np.shares_memory(array, d.qvel)
        assert not np.shares_memory(array, d.actuator_force)


def test_disconnect_leaves_damping(profile):
    with SimRobot(profile) as robot:
        robot.send(JointCommand.hold(STAND, 100.0, 2.5))
    cmd = robot.command
    assert cmd.is_damping() and np.all(cmd.kd == profile.damping.release_kd)


def test_realtime_thread_follows_the_wall_clock(profile):
    robot = SimRobot(profile, realtime=True)
    robot.send(JointCommand.hold(STAND, 100.0, 2.5))
    robot.start_realtime()
    t0 = time.monotonic()
    time.sleep(0.3)
    sim_t, wall = robot.clock.now(), time.monotonic() - t0
    robot.stop_realtime()
    assert 0.5 * wall < sim_t <= wall + 0.06
    with pytest.raises(RuntimeError):
        SimRobot(profile).start_realtime()


def test_terrain_heights_flat(profile):
    robot = SimRobot(profile)
    np.testing.assert_array_equal(robot.terrain_heights(np.zeros((5, 2))), np.zeros(5))


def test_body_collision_flag_is_torso_on_terrain_not_feet(profile):
    from hal.sim.terrain import Box, Terrain

    standing = SimRobot(profile)
    _hold(standing, 100.0, 2.5, 0.5)
    assert not standing.ground_truth().body_collision  # four feet on the ground are not a body collision
    # a block 0.28 m high under the torso, clear of the legs (x in [-0.13, -0.005]), just behind the spawn point:
    # the torso bottom (0.05 m below the base) comes to rest on it
    block = Terrain(boxes=[Box((-0.0675, 0.0, 0.14), (0.0625, 0.5, 0.14))])
    robot = SimRobot(profile, block)
    _hold(robot, 100.0, 2.5, 0.5)
    gt = robot.ground_truth()
    assert gt.body_collision
    assert gt.base_pos[2] == pytest.approx(0.28 + 0.05, abs=0.01)


def test_vendor_stand_up_from_lying(profile):
    """Spline from the lying pose to the vendor crouch (IK, 0.12 m) and on to the stand pose, at kp 100 / kd 2.5."""
    robot = SimRobot(profile, spawn="lying")
    stand = profile.stand
    q0 = robot.read_state().q.copy()
    crouch = geometry.crouch_pose(stand.crouch_height)
    for start, goal in ((q0, crouch), (crouch, stand.pose_array)):
        n = round(1.5 / robot.control_dt)
        for i in range(1, n + 1):
            robot.send(JointCommand.hold(start + (goal - start) * i / n, stand.kp, stand.kd))
        if goal is crouch:
            assert robot.ground_truth().base_pos[2] == pytest.approx(geometry.stand_height(crouch), abs=0.02)
    _hold(robot, stand.kp, stand.kd, 1.0, q=stand.pose_array)
    gt = robot.ground_truth()
    assert gt.base_pos[2] == pytest.approx(geometry.stand_height(stand.pose_array), abs=0.02)
    assert np.abs(np.degrees(gt.rpy[:2])).max() < 2.0
