"""The controller's state machine on the simulated robot (lockstep) and on the fake Lite3 over UDP.

Faults are injected at the HAL boundary (a bus wrapper that freezes or tilts the reported state, a camera that
stops), so the code under test is exactly the loop that drives the robot.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from hal import geometry
from hal.base import DepthCamera, JointBus
from hal.clock import MonotonicClock
from hal.sim.robot import SimRobot
from hal.types import CameraIntrinsics, DepthFrame, ImuReading, JointCommand, RobotState
from pie_deploy.config.profile import load_profile, profile_from_dict
from pie_deploy.control.controller import Controller
from pie_deploy.control.inputs.operator import OperatorEvent, ScriptedOperator
from pie_deploy.control.inputs.velocity import CommandProfile, ConstantCommand
from pie_deploy.control.modes import Mode
from pie_deploy.control.safety import Fault, GuardLimits, command_within_limits, pd_torque
from pie_deploy.control.standup import StandUpSpline, crouch_pose
from pie_deploy.errors import ConfigError, UserError
from pie_deploy.policy.runner import PolicyRunner
from tests.support.fake_robot import (
    UDP_RT_PRIORITY,
    UDP_STALE_PERIODS,
    fast_profile,
    udp_pair,
    udp_profile_data,
)
from tests.support.policies import make_constant_policy

ROOT = Path(__file__).resolve().parents[2]
PROFILE = load_profile()
LIMITS = GuardLimits.from_profile(PROFILE, 0.02)


@pytest.fixture(scope="module")
def blind():
    return PolicyRunner.load(ROOT / "policies" / "blind_reference.onnx", profile=PROFILE)


@pytest.fixture(scope="module")
def pie():
    return PolicyRunner.load(ROOT / "policies" / "pie_reference.onnx", profile=PROFILE)


class WatchedBus(JointBus):
    """A SimRobot behind hooks: records every command with the state it was computed against, and can freeze
    (blackout) or tilt the reported state from a given simulated time."""

    def __init__(self, robot: SimRobot) -> None:
        self.robot = robot
        self.clock = robot.clock
        self.control_dt = robot.control_dt
        self.sent: list[tuple[float, JointCommand, RobotState]] = []
        self.blackout_at = math.inf
        self.tilt_at = math.inf
        self.zero_imu = False
        self._frozen: RobotState | None = None
        self._last: RobotState | None = None
        self.connected = self.disconnected = 0
        #: (simulated time, reason): from then on `control_lost` says ``reason`` (a state gap, our sender's
        #: stall) until `retake_control`, as the UDP bus does.
        self.losses_at: list[tuple[float, str]] = []
        self._lost: str | None = None
        self.retakes: list[float] = []

    def connect(self) -> None:
        self.connected += 1
        self.robot.connect()

    def disconnect(self) -> None:
        self.disconnected += 1
        self.robot.disconnect()

    def read_state(self) -> RobotState:
        now = self.clock.now()
        if now >= self.blackout_at:
            if self._frozen is None:
                self._frozen = self._last or self.robot.read_state()
            state = self._frozen.copy()
        else:
            state = self.robot.read_state()
        if now >= self.tilt_at:
            state.imu.rpy[0] = math.radians(35.0)
        if self.zero_imu:
            state.imu = ImuReading(stamp=state.stamp)
        self._last = state
        return state

    def send(self, command: JointCommand) -> None:
        self.sent.append((self.clock.now(), command.copy(), self._last))
        self.robot.send(command)

    def control_lost(self) -> str | None:
        while self.losses_at and self.clock.now() >= self.losses_at[0][0] - 1e-9:
            self._lost = self.losses_at.pop(0)[1]
        return self._lost

    def retake_control(self) -> None:
        self.retakes.append(self.clock.now())
        self._lost = None


class TestCamera(DepthCamera):
    """Flat floor at 1.2 m, one z16 frame per 0.1 s of clock time, until ``stop_at``."""

    __test__ = False

    def __init__(self, clock, stop_at: float = math.inf) -> None:
        self.clock, self.stop_at = clock, stop_at
        self.intr = CameraIntrinsics(106, 60, 61.0, 61.0, 53.0, 30.0)
        self.frames = 0
        self._frame: DepthFrame | None = None

    def connect(self) -> None:
        pass

    def disconnect(self) -> None:
        pass

    def latest(self) -> DepthFrame | None:
        now = self.clock.now()
        due = int(now / 0.1 + 1e-9)
        if now < self.stop_at and (self._frame is None or due > self._frame.index):
            depth = np.full((60, 106), 1200, dtype=np.uint16)
            self._frame = DepthFrame(stamp=due * 0.1, depth=depth, intrinsics=self.intr, index=due)
            self.frames += 1
        return self._frame


def make(policy, *, camera=None, spawn="standing", profile=PROFILE, **kw):
    robot = SimRobot(profile, control_dt=0.02, spawn=spawn)
    bus = WatchedBus(robot)
    ctrl = Controller(bus, camera, policy, profile, bus.clock, kw.pop("command_source", ConstantCommand(0.3)), **kw)
    return ctrl, bus


def assert_all_safe(bus: WatchedBus) -> None:
    assert bus.sent
    for _, cmd, state in bus.sent:
        assert command_within_limits(cmd, LIMITS, atol=0.0) is None
        if state is not None and state.is_finite():
            assert np.all(np.abs(pd_torque(cmd, state.q, state.dq)) <= LIMITS.torque)


def modes(ctrl):
    return [t.mode for t in ctrl.transitions]


# ---- the normal path ------------------------------------------------------------------------------------------


def test_stand_up_from_lying_then_policy_then_release(blind):
    ctrl, bus = make(blind, spawn="lying")
    records = []
    ctrl.observers.append(records.append)
    summary = ctrl.run(duration_s=4.5)
    assert modes(ctrl) == [Mode.WAIT_STATE, Mode.STAND_UP, Mode.POLICY, Mode.DAMP, Mode.RELEASE]
    assert all(t.reason for t in ctrl.transitions)
    rest = next(t for t in ctrl.transitions if t.mode == Mode.STAND_UP)
    assert 0.1 <= rest.stamp <= 0.5  # the stand-up starts once the lying robot has settled (at rest)
    stand = next(t for t in ctrl.transitions if t.mode == Mode.POLICY)
    assert stand.stamp - rest.stamp == pytest.approx(3.0, abs=0.05) and stand.reason == "stand-up complete"
    assert summary.periods == 225 and summary.policy_steps > 40 and summary.fault is None
    assert bus.connected == 1 and bus.disconnected == 1
    assert_all_safe(bus)
    # the stand-up really stood the robot up: base height close to the stand pose's at the end of STAND_UP
    standing = [r for r in records if r.mode == Mode.STAND_UP][-1]
    np.testing.assert_allclose(standing.command.q, PROFILE.stand.pose_array, atol=1e-6)
    policy = [r for r in records if r.mode == Mode.POLICY]
    assert all(r.action is not None and r.observation.shape == (45,) for r in policy)
    np.testing.assert_allclose(policy[0].velocity_command, [0.3, 0.0, 0.0])
    assert records[-1].mode == Mode.RELEASE and records[-1].command.is_damping()
    assert np.all(records[-1].command.kd <= PROFILE.damping.release_kd)


def test_policy_commands_follow_the_card(blind):
    ctrl, _ = make(blind, skip_stand_up=True)
    with ctrl:
        recs = [ctrl.step() for _ in range(5)]
    scale = np.array(blind.card.control.action_scale_array)
    unclipped = [r for r in recs if r.safety.clipped_step == r.safety.clipped_torque == r.safety.clipped_limit == 0]
    assert all(r.mode == Mode.POLICY for r in recs) and len(unclipped) >= 3
    for rec in unclipped:
        expected = np.array(blind.card.control.stand_pose) + rec.action * scale  # identity joint map for this card
        np.testing.assert_allclose(rec.command.q, expected, atol=1e-6)
    assert np.all(rec.command.kp == 30.0) and np.all(rec.command.kd == 1.0)


def test_card_step_limit_and_last_action_as_training_feeds_it(tmp_path):
    """A policy asking for targets far off the stand pose: the card's max_target_step (tighter than the profile's)
    bounds every step, and each observation's last action is the previous action after the card's clip (as
    pie_deploy.train.envs.legged feeds it), not the action the guard's moved target stands for."""
    path, card_path = make_constant_policy(tmp_path, value=3.0, name="far", kp=30.0, kd=1.0)
    card = yaml.safe_load(card_path.read_text())
    card["control"].update(action_clip=2.0, max_target_step=0.1)
    card_path.write_text(yaml.safe_dump(card))
    policy = PolicyRunner.load(path, card_yaml=card_path, profile=PROFILE)
    ctrl, bus = make(policy, skip_stand_up=True)
    assert np.all(ctrl.limits.max_target_step == 0.1)
    with ctrl:
        recs = [ctrl.step() for _ in range(4)]
    assert all(r.mode == Mode.POLICY and r.safety.clipped_step > 0 for r in recs)
    last = policy.card.observation.slices()["last_action"]
    np.testing.assert_array_equal(recs[0].observation[last], 0.0)
    for rec in recs[1:]:
        np.testing.assert_array_equal(rec.observation[last], 2.0)
    steps = [b.command.q - a.command.q for a, b in itertools.pairwise(recs) if b.safety.clipped_torque == 0]
    assert len(steps) >= 2 and np.abs(steps).max() == pytest.approx(0.1)  # the torque clip may step back toward q
    assert_all_safe(bus)


def test_pie_policy_with_depth_runs_and_reports_depth(pie):
    robot = SimRobot(PROFILE, control_dt=0.02, spawn="standing")
    bus = WatchedBus(robot)
    cam = TestCamera(bus.clock)
    ctrl = Controller(bus, cam, pie, PROFILE, bus.clock, ConstantCommand(0.5), skip_stand_up=True)
    records = []
    ctrl.observers.append(records.append)
    ctrl.run(duration_s=1.0)
    pol = [r for r in records if r.mode == Mode.POLICY]
    assert len(pol) >= 45
    assert all(r.depth_input.shape == (1, 2, 58, 87) for r in pol)
    assert sum(r.depth_changed for r in pol) >= 8  # a new stack about every 5 periods (10 Hz)
    assert all(r.depth_age_s <= 0.35 for r in pol)
    assert {"v_hat", "foot_clearance", "height_map"} <= set(pol[-1].estimates)
    assert_all_safe(bus)


class ChangingCamera(TestCamera):
    """TestCamera whose frames differ: depth (mm) grows with the frame index."""

    def latest(self) -> DepthFrame | None:
        got = super().latest()
        if got is not None and got.depth[0, 0] == 1200:
            rng = np.random.default_rng(got.index)
            got.depth[:] = rng.integers(300, 1900, got.depth.shape, dtype=np.uint16)
        return got


def test_depth_features_computed_ahead_leave_every_step_as_it_was(pie, monkeypatch):
    """The period after a taken frame computes, after its send, the features of the stack the next frame will
    present: the frame's own period then runs only the rest of the graph, and every action is the one computed
    without the prefetch, bit for bit."""

    def run():
        robot = SimRobot(PROFILE, control_dt=0.02, spawn="standing")
        bus = WatchedBus(robot)
        ctrl = Controller(bus, ChangingCamera(bus.clock), pie, PROFILE, bus.clock, ConstantCommand(0.5),
                          skip_stand_up=True)  # fmt: skip
        records = []
        ctrl.observers.append(records.append)
        ctrl.run(duration_s=1.5)
        return [r for r in records if r.mode == Mode.POLICY]

    ahead = run()
    with monkeypatch.context() as m:
        m.setattr(PolicyRunner, "prefetches_depth", property(lambda self: False))
        plain = run()
    assert len(ahead) == len(plain) >= 70
    for a, b in zip(ahead, plain):
        np.testing.assert_array_equal(a.action, b.action)
        np.testing.assert_array_equal(a.depth_input, b.depth_input)
    prefetched = [i for i, r in enumerate(ahead) if r.timings.prefetch_s > 0]
    taken = [i for i, r in enumerate(ahead) if r.depth_changed]
    assert len(taken) >= 14 and not set(prefetched) & set(taken)
    # one prefetch in the period after each taken frame (a frame taken in the policy phase's first period aside)
    assert prefetched == [i + 1 for i in taken if i + 1 < len(ahead)][-len(prefetched):]
    assert len(prefetched) >= len(taken) - 2
    assert all(r.timings.prefetch_s == 0 for r in plain)


def test_dry_run_computes_everything_and_sends_only_damping(blind):
    ctrl, bus = make(blind, dry_run=True, skip_stand_up=True)
    records = []
    ctrl.observers.append(records.append)
    ctrl.run(duration_s=0.5)
    assert any(r.mode == Mode.POLICY and r.action is not None for r in records)
    assert all(cmd.is_damping() for _, cmd, _ in bus.sent)
    assert_all_safe(bus)


def test_command_profile_drives_the_velocity_command(blind, tmp_path):
    f = tmp_path / "cmd.yaml"
    f.write_text(yaml.safe_dump({"points": [[0.0, 0.2, 0.0, 0.0], [0.3, 0.8, 0.0, 0.5]]}))
    ctrl, _ = make(blind, skip_stand_up=True, command_source=CommandProfile.load(f))
    records = []
    ctrl.observers.append(records.append)
    ctrl.run(duration_s=0.6)
    cmds = [r.velocity_command for r in records if r.velocity_command is not None]
    np.testing.assert_allclose(cmds[0], [0.2, 0.0, 0.0])
    np.testing.assert_allclose(cmds[-1], [0.8, 0.0, 0.5])


# ---- operator -------------------------------------------------------------------------------------------------


def test_operator_start_stop_reset_estop_quit(blind):
    fast = fast_profile()
    script = ScriptedOperator(
        [
            # the robot spawns standing and sinks under WAIT_STATE's damping; the stand-up starts at rest (~0.6 s)
            (0.5, OperatorEvent.START_POLICY),  # ignored: stand-up not finished
            (1.8, OperatorEvent.START_POLICY),
            (2.2, OperatorEvent.STOP),
            (2.4, OperatorEvent.RESET),  # DAMP -> WAIT_STATE -> STAND_UP
            (3.8, OperatorEvent.ESTOP),
            (4.0, OperatorEvent.START_POLICY),  # ignored in DAMP
            (4.2, OperatorEvent.QUIT),
        ]
    )
    ctrl, bus = make(blind, profile=fast, auto=False, operator=script)
    summary = ctrl.run(duration_s=10.0)
    assert modes(ctrl) == [
        Mode.WAIT_STATE,
        Mode.STAND_UP,
        Mode.POLICY,
        Mode.DAMP,
        Mode.WAIT_STATE,
        Mode.STAND_UP,
        Mode.DAMP,
        Mode.RELEASE,
    ]
    reasons = [t.reason for t in ctrl.transitions]
    assert "operator start" in reasons and "operator stop" in reasons and "operator emergency stop" in reasons
    assert summary.fault is Fault.OPERATOR_ESTOP
    assert summary.periods < 230  # quit ended the run at 4.2 s, not the 10 s duration
    assert_all_safe(bus)


def test_manual_mode_holds_the_stand_until_start(blind):
    ctrl, bus = make(blind, profile=fast_profile(), auto=False)
    ctrl.run(duration_s=2.0)
    assert Mode.POLICY not in modes(ctrl)
    np.testing.assert_allclose(bus.sent[-2][1].q, PROFILE.stand.pose_array, atol=1e-9)  # last before release


def test_without_a_policy_the_robot_stands_and_holds():
    ctrl, bus = make(None, profile=fast_profile(), spawn="lying")
    ctrl.run(duration_s=2.0)  # 0.5 s of fresh state, a 1 s stand-up, then holding
    assert modes(ctrl) == [Mode.WAIT_STATE, Mode.STAND_UP, Mode.DAMP, Mode.RELEASE]
    np.testing.assert_allclose(bus.sent[-2][1].q, PROFILE.stand.pose_array, atol=1e-9)
    assert bus.sent[-2][1].kp[0] == PROFILE.stand.kp
    assert_all_safe(bus)


def test_a_state_gap_or_our_stall_before_the_stand_up_is_a_warning_and_control_is_retaken(blind):
    ctrl, bus = make(blind, profile=fast_profile(), spawn="lying")
    bus.losses_at = [(0.2, "no state for 60 ms (robot command timeout 50 ms)"),
                     (0.4, "command stream paused 70 ms (robot command timeout 50 ms)")]  # fmt: skip
    summary = ctrl.run(duration_s=2.5)
    assert summary.failure is None and summary.fault is None, summary.transitions
    assert summary.warnings == ("no state for 60 ms (robot command timeout 50 ms)",
                                "command stream paused 70 ms (robot command timeout 50 ms)")  # fmt: skip
    assert bus.retakes == pytest.approx([0.2, 0.4])  # re-taken at once, from damping
    stand = next(t for t in ctrl.transitions if t.mode == Mode.STAND_UP)
    assert stand.stamp >= 0.4 + ctrl.profile.safety.fresh_state_s - 1e-9  # 0.5 s of fresh state after the last
    assert all(cmd.is_damping() for t, cmd, _ in bus.sent if t < stand.stamp - 1e-9)  # nothing moved before
    assert modes(ctrl)[:3] == [Mode.WAIT_STATE, Mode.STAND_UP, Mode.POLICY]
    assert_all_safe(bus)


def test_the_status_line_shows_a_hiccup_before_the_stand_up_as_a_warning(blind):
    ctrl, bus = make(blind, profile=fast_profile(), spawn="lying")
    bus.losses_at = [(0.1, "no state for 60 ms (robot command timeout 50 ms)")]
    ctrl.run(duration_s=0.3)
    assert "WARN no state for 60 ms" in ctrl.status_line() and "FAULT" not in ctrl.status_line()


def test_the_stand_up_waits_for_half_a_second_of_unbroken_fresh_state(blind):
    ctrl, bus = make(blind, profile=fast_profile(), spawn="lying")
    bus.blackout_at = 0.3  # stale from 0.3 s on, fresh again from 0.5 s
    original = bus.read_state

    def read_state():
        if bus.clock.now() >= 0.5:
            bus.blackout_at, bus._frozen = math.inf, None
        return original()

    bus.read_state = read_state
    ctrl.run(duration_s=1.5)
    stand = next(t for t in ctrl.transitions if t.mode == Mode.STAND_UP)
    assert stand.stamp >= 0.5 + ctrl.profile.safety.fresh_state_s - 1e-9
    assert ctrl.summary().fault is None and ctrl.summary().warnings == ()


def test_after_the_stand_up_began_a_state_gap_is_still_a_loss_of_control(blind):
    ctrl, bus = make(blind, profile=fast_profile(), spawn="lying")
    t_stand = ctrl.profile.safety.fresh_state_s  # the earliest the stand-up can start: 0.5 s of fresh state
    bus.losses_at = [(t_stand + 0.2, "no state for 60 ms (robot command timeout 50 ms)")]
    summary = ctrl.run(duration_s=3.0)
    assert summary.fault is Fault.CONTROL_LOST and summary.failure.startswith("fault: control_lost")
    assert summary.warnings == ()
    assert Mode.DAMP in modes(ctrl) and Mode.POLICY not in modes(ctrl)


# ---- faults ---------------------------------------------------------------------------------------------------


def test_state_blackout_damps_within_two_periods(blind):
    ctrl, bus = make(blind, skip_stand_up=True)
    bus.blackout_at = 0.5
    records = []
    ctrl.observers.append(records.append)
    ctrl.run(duration_s=1.0)
    last_fresh = max(r.state.stamp for r in records)
    first_damp = next(r for r in records if r.mode == Mode.DAMP)
    assert first_damp.stamp - last_fresh <= 2 * 0.02 + 1e-9
    assert first_damp.safety.fault is Fault.STALE_STATE and first_damp.command.is_damping()
    assert all(r.command.is_damping() for r in records if r.stamp >= first_damp.stamp)
    assert ctrl.latch.fault is Fault.STALE_STATE
    assert_all_safe(bus)


def test_attitude_cutoff_damps_in_the_same_period_and_latches(blind):
    ctrl, bus = make(blind, skip_stand_up=True)
    bus.tilt_at = 0.3
    records = []
    ctrl.observers.append(records.append)
    ctrl.run(duration_s=0.8)
    tilted = [r for r in records if r.stamp >= 0.3 - 1e-9]
    assert tilted[0].mode == Mode.DAMP and tilted[0].command.is_damping()
    assert tilted[0].safety.fault is Fault.ATTITUDE and "roll 35.0" in tilted[0].safety.reason
    assert all(r.command.is_damping() for r in tilted)
    assert any(e.kind == "attitude" for e in tilted[0].safety_events)
    assert ctrl.latch.latched
    assert_all_safe(bus)


def test_stale_depth_damps(pie):
    robot = SimRobot(PROFILE, control_dt=0.02)
    bus = WatchedBus(robot)
    cam = TestCamera(bus.clock, stop_at=0.5)
    ctrl = Controller(bus, cam, pie, PROFILE, bus.clock, ConstantCommand(0.5), skip_stand_up=True)
    records = []
    ctrl.observers.append(records.append)
    ctrl.run(duration_s=1.5)
    damp = next(r for r in records if r.mode == Mode.DAMP)
    assert damp.safety.fault is Fault.STALE_DEPTH
    # the last frame was captured at 0.4 s and the policy sees the one before (0.3 s); 0.35 s limit -> ~0.66 s
    assert 0.6 <= damp.stamp <= 0.72
    assert_all_safe(bus)


def test_stale_depth_hold_last_keeps_the_policy_running(tmp_path):
    card = tmp_path / "card.yaml"
    card.write_text(yaml.safe_dump({"depth": {"stale_fallback": "hold_last"}}))
    policy = PolicyRunner.load(ROOT / "policies" / "pie_reference.onnx", card_yaml=card, profile=PROFILE)
    robot = SimRobot(PROFILE, control_dt=0.02)
    bus = WatchedBus(robot)
    ctrl = Controller(bus, TestCamera(bus.clock, stop_at=0.5), policy, PROFILE, bus.clock, skip_stand_up=True)
    records = []
    ctrl.observers.append(records.append)
    ctrl.run(duration_s=1.2)
    late = [r for r in records if 0.8 <= r.stamp < 1.2]
    assert late and all(r.mode == Mode.POLICY and not r.command.is_damping() for r in late)
    assert all(any(e.kind == "depth_hold" for e in r.safety_events) for r in late)


def test_operator_start_is_refused_without_fresh_depth(pie):
    robot = SimRobot(fast_profile(), control_dt=0.02)
    bus = WatchedBus(robot)
    script = ScriptedOperator([(1.2, OperatorEvent.START_POLICY)])
    camera = TestCamera(bus.clock, stop_at=0.0)  # never delivers a frame
    ctrl = Controller(bus, camera, pie, fast_profile(), bus.clock, auto=False, operator=script)
    ctrl.run(duration_s=1.6)
    assert Mode.POLICY not in modes(ctrl)
    assert not any(cmd.kp[0] == 30.0 for _, cmd, _ in bus.sent)  # never a policy-gain command


def test_no_valid_state_is_one_line_and_moves_nothing(blind):
    ctrl, bus = make(blind, wait_state_timeout_s=0.2)
    bus.zero_imu = True
    with pytest.raises(UserError, match="IMU reads all zeros"):
        ctrl.run(duration_s=2.0)
    assert bus.sent and all(cmd.is_damping() for _, cmd, _ in bus.sent)
    assert bus.disconnected >= 1 and ctrl.mode == Mode.RELEASE


def test_card_stand_pose_outside_limits_is_refused_before_connecting(blind, tmp_path):
    card = tmp_path / "card.yaml"
    card.write_text(yaml.safe_dump({"control": {"stand_pose": [0.0, -0.8, 2.9] * 4}}))
    policy = PolicyRunner.load(ROOT / "policies" / "blind_reference.onnx", card_yaml=card, profile=PROFILE)
    robot = SimRobot(PROFILE)
    bus = WatchedBus(robot)
    with pytest.raises(ConfigError, match=r"control\.stand_pose"):
        Controller(bus, None, policy, PROFILE, bus.clock)
    assert bus.connected == 0 and not bus.sent


def test_depth_policy_without_camera_is_refused(pie):
    bus = WatchedBus(SimRobot(PROFILE))
    with pytest.raises(UserError, match="needs a depth camera"):
        Controller(bus, None, pie, PROFILE, bus.clock)


def test_exception_in_an_observer_still_releases(blind):
    ctrl, bus = make(blind, skip_stand_up=True)

    def boom(rec):
        if rec.index == 3:
            raise RuntimeError("observer failed")

    ctrl.observers.append(boom)
    with pytest.raises(RuntimeError):
        ctrl.run(duration_s=1.0)
    assert ctrl.mode == Mode.RELEASE and bus.disconnected == 1
    assert bus.sent[-1][1].is_damping()


# ---- stand-up geometry ----------------------------------------------------------------------------------------


def test_crouch_pose_is_the_leg_ik():
    """The crouch puts every foot centre crouch_height straight below its thigh joint, by the forward kinematics
    that is checked against MuJoCo (tests/hal/sim/test_model.py): one leg geometry, the URDF's 0.21012 m shank."""
    q = crouch_pose(PROFILE)
    feet = geometry.foot_positions(q)
    thigh_joints = geometry.HIP_OFFSETS + np.c_[np.zeros(4), geometry.THIGH_OFFSET_Y, np.zeros(4)]
    np.testing.assert_allclose(feet[:, 2], -PROFILE.stand.crouch_height, atol=1e-9)
    np.testing.assert_allclose(feet[:, :2], thigh_joints[:, :2], atol=1e-9)
    assert np.all(q >= LIMITS.q_lower) and np.all(q <= LIMITS.q_upper)


def test_stand_up_spline_ends_and_is_continuous():
    start, crouch, stand = np.zeros(12), crouch_pose(PROFILE), PROFILE.stand.pose_array
    s = StandUpSpline(start, crouch, stand, 1.5, 1.5)
    np.testing.assert_allclose(s(0.0), start)
    np.testing.assert_allclose(s(1.5), crouch)
    np.testing.assert_allclose(s(3.0), stand)
    np.testing.assert_allclose(s(99.0), stand)
    ts = np.arange(0, 3.0, 0.02)
    steps = np.abs(np.diff([s(t).copy() for t in ts], axis=0)).max()
    assert steps < LIMITS.max_target_step.min() / 3


# ---- the fake Lite3 over UDP ----------------------------------------------------------------------------------


class _OperatorAfterStandUp:
    """An operator that presses start 0.3 s after the stand-up has finished, stop after 1 s of policy and quit
    0.3 s later. Its times follow the controller's own transitions, so a slow WAIT_STATE on a loaded machine
    shifts the script instead of pressing start while the robot is still standing up."""

    def __init__(self, clock, stand_s: float) -> None:
        self.clock, self.stand_s, self.ctrl = clock, stand_s, None
        self.pending = [
            (Mode.STAND_UP, stand_s + 0.3, OperatorEvent.START_POLICY),
            (Mode.POLICY, 1.0, OperatorEvent.STOP),
            (Mode.DAMP, 0.3, OperatorEvent.QUIT),
        ]

    def poll(self, t: float) -> list:
        entered = {tr.mode: tr.stamp for tr in self.ctrl.transitions}
        if self.pending:
            mode, after_s, event = self.pending[0]
            if mode in entered and self.clock.now() - entered[mode] >= after_s:
                self.pending.pop(0)
                return [event]
        return []


@pytest.mark.timing  # real time over UDP; lockstep twins above
def test_fake_lite3_over_udp_stand_policy_stop_release(blind):
    data = udp_profile_data()
    profile = profile_from_dict(data)
    limits = GuardLimits.from_profile(profile, 0.02)
    clock = MonotonicClock()
    bus, fake = udp_pair(data, clock)
    stand_s = profile.stand.crouch_duration_s + profile.stand.rise_duration_s
    script = _OperatorAfterStandUp(clock, stand_s)
    ctrl = Controller(
        bus, None, blind, profile, clock, ConstantCommand(0.2), auto=False, operator=script, wait_state_timeout_s=2.0,
        rt_priority=UDP_RT_PRIORITY,
    )
    script.ctrl = ctrl
    records = []
    ctrl.observers.append(records.append)
    try:
        summary = ctrl.run(duration_s=6.0)
    finally:
        fake.stop()
    assert modes(ctrl) == [Mode.WAIT_STATE, Mode.STAND_UP, Mode.POLICY, Mode.DAMP, Mode.RELEASE], [
        (t.mode.value, t.reason) for t in ctrl.transitions
    ]
    assert [t.reason for t in ctrl.transitions][2:] == ["operator start", "operator stop", "operator quit"]
    assert summary.policy_steps >= 30
    assert len(fake.received) > 500  # streamed at 500 Hz by the bus
    hard_lo, hard_hi = limits.hard_lower - 1e-5, limits.hard_upper + 1e-5
    for _, cmd in fake.received:  # checked on the robot's side, as decoded from the wire (float32)
        assert np.all(np.isfinite(cmd.q)) and np.all((cmd.q >= hard_lo) & (cmd.q <= hard_hi))
        assert np.all(cmd.kp <= max(profile.stand.kp, 30.0)) and np.all(cmd.kd <= profile.damping.release_kd)
        if np.any(cmd.kp):  # a position command: inside the soft limits, no feed-forward (damping targets are moot)
            problem = command_within_limits(cmd, limits, atol=1e-5)
            assert problem is None, problem
    for r in records:  # and the PD torque of every command at the state it was computed from
        assert np.all(np.abs(pd_torque(r.command, r.state.q, r.state.dq)) <= limits.torque)
    assert bus.stats.clamped_commands == 0  # the guard, not the driver's last-resort clamp, kept them inside
    assert fake.sdk_control is False  # control handed back at release
    stand_rows = [r for r in records if r.mode == Mode.STAND_UP]
    assert stand_rows and np.abs(stand_rows[-1].state.q - profile.stand.pose_array).max() < 0.15


@pytest.mark.timing  # real time over UDP; lockstep twins above
def test_fake_lite3_state_blackout_over_udp_damps(blind):
    """The robot's state stops arriving (link to this computer blacked out): the controller damps as soon as the
    newest state is ``state_stale_periods`` old, and the robot receives only damping from then on."""
    data = udp_profile_data()
    profile = profile_from_dict(data)
    clock = MonotonicClock()
    bus, fake = udp_pair(data, clock, spawn="standing")
    ctrl = Controller(
        bus, None, blind, profile, clock, ConstantCommand(0.0), skip_stand_up=True, rt_priority=UDP_RT_PRIORITY
    )
    records = []
    ctrl.observers.append(records.append)
    blackout = {}

    def cut(rec):
        if "t" not in blackout and rec.mode == Mode.POLICY and rec.step == 25:
            blackout["mono"] = fake.blackout(5.0)
            blackout["t"] = rec.stamp
        return "t" in blackout and rec.stamp - blackout["t"] > 0.3

    try:
        ctrl.run(duration_s=5.0, stop=cut)
    finally:
        fake.stop()
    assert "t" in blackout, [t.reason for t in ctrl.transitions]
    damp = next(r for r in records if r.mode == Mode.DAMP)
    last_fresh = max(r.state.stamp for r in records)
    assert damp.safety.fault is Fault.STALE_STATE and damp.command.is_damping()
    assert damp.stamp > blackout["t"]
    # damping was decided at the first period in which the newest state was state_stale_periods old
    assert damp.stamp - last_fresh < UDP_STALE_PERIODS * 0.02 + 0.02 + 0.01  # the rule + one period + jitter
    after = [cmd for t, cmd in fake.received if t > blackout["mono"] + 0.2]
    assert after and all(cmd.is_damping() for cmd in after)


# ---- the stand-up's round trip ----------------------------------------------------------------------------------


def test_stand_up_measures_the_round_trip_and_enters_policy_below_the_bound(blind):
    ctrl, _ = make(blind, spawn="lying", profile=fast_profile())
    summary = ctrl.run(duration_s=2.0)
    assert Mode.POLICY in modes(ctrl) and summary.failure is None
    # lockstep: the step goes out with one send, the answering state is the next period's
    assert summary.round_trip_s == pytest.approx(0.02, abs=1e-9)


def test_a_round_trip_above_the_bound_is_refused_before_policy(blind):
    from pie_deploy.config.profile import profile_from_dict
    from tests.support.fake_robot import fast_profile_data

    data = fast_profile_data()
    data["sim"]["state_latency_s"] = 0.025  # 25 ms old state: the answer is read two periods after the step
    data["safety"]["max_round_trip_s"] = 0.03
    ctrl, bus = make(blind, spawn="lying", profile=profile_from_dict(data))
    summary = ctrl.run(duration_s=2.0)
    assert Mode.POLICY not in modes(ctrl), [(t.mode.value, t.reason) for t in ctrl.transitions]
    assert summary.fault is Fault.LATENCY and "round trip" in summary.fault_reason
    assert summary.round_trip_s >= 0.04  # at the period's resolution, from above
    assert summary.failure.startswith("fault: latency: round trip")
    assert_all_safe(bus)
