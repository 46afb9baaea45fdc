"""Link supervision as pure rules: the robot not following, the stand-up's round-trip probe, the state-delay
monitor (no sockets; the same rules over UDP are in the fault matrix)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.types import NUM_JOINTS, ImuReading, JointCommand, RobotState
from pie_deploy.config.profile import load_profile
from pie_deploy.control.safety import Fault, not_following, pd_torque, probe_answered
from pie_deploy.control.standup import RoundTripProbe, crouch_pose
from pie_deploy.control.supervision import LinkSupervisor

PROFILE = load_profile()
SAFETY = PROFILE.safety
TORQUE = PROFILE.joints.torque_array
STAND = PROFILE.stand.pose_array


def _state(q, dq=None, tau=None, stamp=0.0, tick=0) -> RobotState:
    q = np.asarray(q, dtype=np.float64)
    zeros = np.zeros(NUM_JOINTS)
    imu = ImuReading(stamp, np.zeros(3), np.zeros(3), np.array([0, 0, 9.81]))
    dq = zeros if dq is None else np.asarray(dq, dtype=np.float64)
    tau = zeros.copy() if tau is None else np.asarray(tau, dtype=np.float64)
    return RobotState(stamp=stamp, imu=imu, q=q, dq=dq, tau=tau, tick=tick)


vec = st.lists(st.floats(-0.5, 0.5), min_size=NUM_JOINTS, max_size=NUM_JOINTS).map(np.array)


@settings(max_examples=200, deadline=None)
@given(err=vec, dq=vec, kp=st.floats(5.0, 100.0), noise=st.floats(0.8, 1.2))
def test_a_drive_that_follows_is_never_flagged(err, dq, kp, noise):
    cmd = JointCommand.hold(STAND, kp, 1.0)
    state = _state(STAND - err, dq)
    state.tau = np.clip(pd_torque(cmd, state.q, state.dq), -TORQUE, TORQUE) * noise  # motor strength +-20 %
    assert not not_following(cmd, state, TORQUE, SAFETY.follow_min_torque_nm, SAFETY.follow_torque_deviation)[0]


@settings(max_examples=200, deadline=None)
@given(err=vec, kp=st.floats(20.0, 100.0))
def test_a_limp_robot_under_load_is_flagged(err, kp):
    err = np.where(np.abs(err) < 0.2, 0.2, err)  # loaded: kp * err well above the minimum torque
    cmd = JointCommand.hold(STAND, kp, 1.0)
    dq = np.full(NUM_JOINTS, 0.1)
    state = _state(STAND - err, dq, tau=-PROFILE.damping.kd * dq)  # its own damping, not our command
    limp, why = not_following(cmd, state, TORQUE, SAFETY.follow_min_torque_nm, SAFETY.follow_torque_deviation)
    assert limp and "not following" in why


def test_one_noisy_torque_reading_is_not_a_loss_of_control():
    cmd = JointCommand.hold(STAND, 30.0, 1.0)
    state = _state(STAND - 0.3)
    state.tau = pd_torque(cmd, state.q, state.dq)
    state.tau[2] = 0.0  # one joint reads zero
    assert not not_following(cmd, state, TORQUE, SAFETY.follow_min_torque_nm, SAFETY.follow_torque_deviation)[0]


def test_supervisor_needs_consecutive_limp_periods_and_reports_the_bus():
    sup = LinkSupervisor(SAFETY, TORQUE)
    cmd = JointCommand.hold(STAND, 30.0, 1.0)
    limp = _state(STAND - 0.3)
    faults = [sup.check(None, limp, cmd, True)[0] for _ in range(SAFETY.not_following_periods)]
    assert faults[:-1] == [None] * (SAFETY.not_following_periods - 1) and faults[-1] is Fault.CONTROL_LOST
    assert sup.check(None, limp, JointCommand.damping(2.5), True) == (None, "")  # kp 0: nothing to follow
    fault, why = sup.check("no state for 80 ms", limp, cmd, True)
    assert fault is Fault.CONTROL_LOST and "no state for 80 ms" in why


def test_a_100_ms_rise_in_state_delay_faults_at_the_first_late_state():
    sup = LinkSupervisor(SAFETY, TORQUE)
    offset = 12345.678  # the robot's clock is anywhere: a constant offset cancels
    for k in range(1, 200):  # 1 kHz states, 1-3 ms one-way delay
        tick = k
        stamp = tick * 1e-3 + offset + 0.001 + 0.002 * (k % 3) / 2
        assert sup.check(None, _state(STAND, stamp=stamp, tick=tick), None, True) == (None, "")
    late = _state(STAND, stamp=200 * 1e-3 + offset + 0.101, tick=200)
    fault, why = sup.check(None, late, None, True)
    assert fault is Fault.LATENCY and "delay rose 100 ms" in why
    # without a tick (devices that have none) nothing is judged
    assert LinkSupervisor(SAFETY, TORQUE).check(None, _state(STAND, stamp=99.0), None, True) == (None, "")


def test_round_trip_probe_steps_toward_the_crouch_and_times_the_answer():


    lying = np.clip(crouch_pose(PROFILE) + 0.3, PROFILE.joints.soft_lower, PROFILE.joints.soft_upper)
    start = _state(lying, stamp=10.0)
    lo, hi = PROFILE.joints.soft_lower, PROFILE.joints.soft_upper
    probe = RoundTripProbe(start, crouch_pose(PROFILE), lo, hi, SAFETY.round_trip_probe_step, PROFILE.stand.kp,
                           SAFETY.round_trip_probe_timeout_s)  # fmt: skip
    step = probe.target - probe.start_q
    assert np.all(np.abs(step) <= SAFETY.round_trip_probe_step + 1e-12)
    assert np.all(np.sign(step[step != 0]) == np.sign((crouch_pose(PROFILE) - probe.start_q)[step != 0]))
    probe.sent(10.0)
    assert not probe.update(_state(lying, stamp=10.02), 10.02)  # nothing yet
    assert not probe.timed_out(10.2)
    answer = _state(lying, stamp=10.04, tau=PROFILE.stand.kp * step)  # held by the ground: torque answers
    assert probe.update(answer, 10.04) and abs(probe.round_trip_s - 0.04) < 1e-9
    moved = _state(probe.target, stamp=10.03)  # a free joint answers with motion
    assert probe_answered(moved, probe.start_q, probe.target, np.zeros(NUM_JOINTS), probe.expected_tau)
    silent = RoundTripProbe(start, crouch_pose(PROFILE), PROFILE.joints.soft_lower, PROFILE.joints.soft_upper,
                            0.05, 100.0, 0.5)  # fmt: skip
    silent.sent(10.0)
    assert not silent.update(_state(lying, stamp=10.6), 10.6) and silent.timed_out(10.6)
