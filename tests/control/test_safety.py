"""The safety guard: whatever state and request come in, what goes out is inside the limits or damping."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hal.types import ImuReading, RobotState
from pie_deploy.config.profile import load_profile
from pie_deploy.control.safety import (
    DepthStatus,
    Fault,
    GuardLimits,
    SafetyLatch,
    check_action,
    check_faults,
    clip_targets,
    command_within_limits,
    derated_torque,
    guard,
    overspeed_counts,
    pd_torque,
)

PERIOD = 0.02
PROFILE = load_profile()
LIMITS = GuardLimits.from_profile(PROFILE, PERIOD)
STAND = PROFILE.stand.pose_array

any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
big_float = st.one_of(
    st.floats(min_value=-1e6, max_value=1e6, allow_nan=False),
    st.sampled_from([0.0, -0.0, 1e300, -1e300, 1e-300, math.nan, math.inf, -math.inf]),
    any_float,
)
# Positions/velocities that a real robot could report, plus the pathological ones.
plausible_q = st.floats(min_value=-3.2, max_value=3.2)
plausible_dq = st.floats(min_value=-30.0, max_value=30.0)
joint_vec = st.lists(big_float, min_size=12, max_size=12).map(np.array)
q_vec = st.lists(st.one_of(plausible_q, big_float), min_size=12, max_size=12).map(np.array)
dq_vec = st.lists(st.one_of(plausible_dq, big_float), min_size=12, max_size=12).map(np.array)
gain = st.one_of(st.floats(min_value=0.0, max_value=500.0), big_float)


def make_state(q=None, dq=None, rpy=(0.0, 0.0, 0.0), stamp=1.0, gyro=(0.0, 0.0, 0.0), temperature=None) -> RobotState:
    return RobotState(
        stamp=stamp,
        imu=ImuReading(stamp=stamp, rpy=np.asarray(rpy, float), gyro=np.asarray(gyro, float),
                       acc=np.array([0, 0, 9.81])),
        q=STAND.copy() if q is None else np.asarray(q, float),
        dq=np.zeros(12) if dq is None else np.asarray(dq, float),
        temperature=np.full(12, 30.0) if temperature is None else np.asarray(temperature, float),
    )


def assert_safe(result, state):
    cmd = result.command
    problem = command_within_limits(cmd, LIMITS, atol=0.0)
    assert problem is None, problem
    if result.damping:
        assert not np.any(cmd.kp)
        assert np.all(cmd.kd <= LIMITS.damping_kd)
    if state.is_finite():
        tau = pd_torque(cmd, state.q, state.dq)
        assert np.all(np.abs(tau) <= LIMITS.torque), (tau, cmd)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    q=q_vec,
    dq=dq_vec,
    target=joint_vec,
    kp=gain,
    kd=gain,
    prev=st.one_of(st.none(), joint_vec),
    rpy=st.lists(st.one_of(st.floats(-0.4, 0.4), big_float), min_size=3, max_size=3),
    age=st.one_of(st.floats(0.0, 0.1), big_float),
    dry=st.booleans(),
)
def test_guard_never_emits_a_target_outside_limits_or_torque(q, dq, target, kp, kd, prev, rpy, age, dry):
    state = make_state(q, dq, rpy, stamp=1.0)
    now = 1.0 + age if math.isfinite(age) else age
    result = guard(LIMITS, state, now, target, kp, kd, prev_target=prev, dry_run=dry)
    assert_safe(result, state)
    if dry:
        assert result.damping


@settings(max_examples=300, deadline=None)
@given(
    q=st.lists(plausible_q, min_size=12, max_size=12).map(np.array),
    dq=st.lists(st.floats(-17.0, 17.0), min_size=12, max_size=12).map(np.array),
    target=st.lists(st.floats(-5.0, 5.0), min_size=12, max_size=12).map(np.array),
    kp=st.floats(0.0, 300.0),
    kd=st.floats(0.0, 10.0),
)
def test_plausible_requests_pass_clipped_and_keep_the_step_limit(q, dq, target, kp, kd):
    """With a sane state the guard does not damp; it clips, and the target never moves away from the previous
    target by more than the step limit unless it moves toward the measured position (torque clip)."""
    q = np.clip(q, LIMITS.hard_lower, LIMITS.hard_upper)
    state = make_state(q, dq)
    prev = np.clip(STAND, LIMITS.q_lower, LIMITS.q_upper)
    result = guard(LIMITS, state, 1.0, target, kp, kd, prev_target=prev)
    assert not result.damping and result.fault is None
    assert_safe(result, state)
    out = result.command.q
    step_ok = np.abs(out - prev) <= LIMITS.max_target_step + 1e-12
    toward_q = np.abs(out - q) <= np.abs(np.clip(target, prev - 0.25, prev + 0.25) - q) + 1e-12
    assert np.all(step_ok | toward_q)
    assert np.all(result.command.kp <= kp + 1e-12) and np.all(result.command.kd <= kd + 1e-12)


def test_in_range_request_passes_unchanged():
    state = make_state()
    target = STAND + 0.05
    result = guard(LIMITS, state, 1.0, target, 30.0, 1.0, prev_target=STAND)
    assert result.ok and not result.damping
    np.testing.assert_allclose(result.command.q, target)
    assert (result.clipped_limit, result.clipped_step, result.clipped_torque) == (0, 0, 0)
    assert np.all(result.command.kp == 30.0) and np.all(result.command.kd == 1.0)


def test_torque_clip_binds_and_counts():
    state = make_state()
    target = STAND.copy()
    target[2] += 0.2  # 0.2 rad at kp 300 = 60 Nm > 36 Nm on the knee
    result = guard(LIMITS, state, 1.0, target, 300.0, 0.0, prev_target=STAND)
    assert result.clipped_torque == 1
    assert pd_torque(result.command, state.q, state.dq)[2] == pytest.approx(36.0, rel=1e-5)


def test_step_limit_binds():
    result = guard(LIMITS, make_state(), 1.0, STAND + 1.0, 1.0, 0.0, prev_target=STAND)
    assert result.clipped_step > 0
    assert np.all(result.command.q - STAND <= LIMITS.max_target_step + 1e-12)


@pytest.mark.parametrize(
    ("state_kw", "now", "fault"),
    [
        ({"rpy": (math.radians(31), 0, 0)}, 1.0, Fault.ATTITUDE),
        ({"rpy": (0, math.radians(-46), 0)}, 1.0, Fault.ATTITUDE),
        ({}, 1.0 + 2 * PERIOD, Fault.STALE_STATE),
        ({"dq": [0.0] * 11 + [40.0]}, 1.0, Fault.JOINT_SPEED),  # beyond twice the knee's 17.3 rad/s: at once
        ({"gyro": (0.0, 13.0, 0.0)}, 1.0, Fault.ANGULAR_RATE),
        ({"temperature": [30.0] * 11 + [95.0]}, 1.0, Fault.MOTOR_TEMPERATURE),
        ({"q": [0.0, -0.8, 1.6] * 3 + [0.0, -0.8, 3.5]}, 1.0, Fault.JOINT_RANGE),
        ({"q": [math.nan] + [0.0] * 11}, 1.0, Fault.NONFINITE_STATE),
    ],
)
def test_faults_lead_to_damping(state_kw, now, fault):
    state = make_state(**state_kw)
    result = guard(LIMITS, state, now, STAND, 30.0, 1.0, prev_target=STAND)
    assert result.fault is fault and result.damping
    assert result.command.is_damping()
    assert_safe(result, state)


def test_attitude_inside_cutoff_and_fresh_state_pass():
    state = make_state(rpy=(math.radians(29), math.radians(44), 3.0))
    assert guard(LIMITS, state, 1.0 + 1.9 * PERIOD, STAND, 30.0, 1.0).ok


def test_nonfinite_request_damps():
    target = STAND.copy()
    target[4] = math.inf
    result = guard(LIMITS, make_state(), 1.0, target, 30.0, 1.0)
    assert result.fault is Fault.NONFINITE_REQUEST and result.command.is_damping()
    assert guard(LIMITS, make_state(), 1.0, STAND, math.nan, 1.0).fault is Fault.NONFINITE_REQUEST


def test_stale_depth_damps_or_holds_by_the_card_rule():
    state = make_state()
    fresh = DepthStatus(age_s=0.2, max_age_s=0.35)
    assert guard(LIMITS, state, 1.0, STAND, 30.0, 1.0, depth=fresh).ok
    stale = DepthStatus(age_s=0.5, max_age_s=0.35)
    assert guard(LIMITS, state, 1.0, STAND, 30.0, 1.0, depth=stale).fault is Fault.STALE_DEPTH
    never = DepthStatus(age_s=math.inf, max_age_s=0.35)
    assert guard(LIMITS, state, 1.0, STAND, 30.0, 1.0, depth=never).fault is Fault.STALE_DEPTH
    hold = DepthStatus(age_s=0.5, max_age_s=0.35, fallback="hold_last")
    result = guard(LIMITS, state, 1.0, STAND, 30.0, 1.0, depth=hold)
    assert result.ok and result.depth_fallback and not result.damping


def test_damping_lowers_kd_for_a_fast_joint():
    dq = np.zeros(12)
    dq[0] = 26.0 * 0.99  # just under the speed limit: 2.5 * 25.7 = 64 Nm > 24 Nm
    state = make_state(dq=dq, rpy=(1.0, 0, 0))  # attitude fault -> damping
    result = guard(LIMITS, state, 1.0, STAND, 30.0, 1.0)
    assert result.damping and result.command.kd[0] < LIMITS.damping_kd
    assert abs(pd_torque(result.command, state.q, state.dq)[0]) <= LIMITS.torque[0]
    assert result.command.kd[1] == LIMITS.damping_kd


def test_latch_holds_first_fault_until_reset():
    latch = SafetyLatch()
    bad = guard(LIMITS, make_state(rpy=(1.0, 0, 0)), 1.0, STAND, 30.0, 1.0)
    assert latch.update(bad) is Fault.ATTITUDE
    good = guard(LIMITS, make_state(), 1.0, STAND, 30.0, 1.0)
    assert latch.update(good) is Fault.ATTITUDE and latch.latched
    latch.reset()
    assert latch.update(good) is None and not latch.latched


def test_check_faults_reports_ok():
    assert check_faults(LIMITS, make_state(), 1.0) == (None, "ok", False)


# ---- the guard's gaps: absurd actions, joint-speed noise, temperature, held depth -----------------------------


@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=PROFILE.safety.max_abs_action * 1.0001, max_value=1e300), st.integers(0, 11))
def test_a_finite_but_absurd_action_is_a_fault_not_a_clip(value, i):
    action = np.zeros(12)
    action[i] = value
    fault, why = check_action(action, PROFILE.safety.max_abs_action)
    assert fault is Fault.ABSURD_ACTION and "limit" in why
    assert check_action(np.full(12, PROFILE.safety.max_abs_action), PROFILE.safety.max_abs_action)[0] is None
    assert check_action(np.full(12, np.nan), PROFILE.safety.max_abs_action)[0] is Fault.NONFINITE_REQUEST


def test_one_noisy_speed_sample_is_tolerated_but_not_a_run_of_them():
    """The documented rule: over the limit for ``joint_speed_samples`` consecutive samples, or beyond
    ``joint_speed_hard_factor`` times it once."""
    dq = np.zeros(12)
    dq[11] = 20.0  # over the knee's 17.3 rad/s, under twice it
    noisy = make_state(dq=dq)
    counts = overspeed_counts(LIMITS, noisy.dq, None)
    assert guard(LIMITS, noisy, 1.0, STAND, 30.0, 1.0, overspeed=counts).ok
    quiet = overspeed_counts(LIMITS, np.zeros(12), counts)
    assert guard(LIMITS, make_state(), 1.0, STAND, 30.0, 1.0, overspeed=quiet).ok and not quiet.any()
    again = overspeed_counts(LIMITS, noisy.dq, counts)
    assert guard(LIMITS, noisy, 1.0, STAND, 30.0, 1.0, overspeed=again).fault is Fault.JOINT_SPEED


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-20.0, 150.0), min_size=12, max_size=12), st.lists(st.floats(-0.5, 0.5), min_size=12,
       max_size=12), st.floats(1.0, 100.0))  # fmt: skip
def test_hot_motors_derate_the_torque_limit_and_the_command_respects_it(temps, err, kp):
    state = make_state(temperature=temps)
    limit = derated_torque(LIMITS, state.temperature)
    assert np.all(limit <= LIMITS.torque) and np.all(limit >= 0)
    warm = np.asarray(temps) <= LIMITS.temp_warn_c
    assert np.all(limit[warm] == LIMITS.torque[warm])
    result = guard(LIMITS, state, 1.0, STAND + np.asarray(err), kp, 1.0)
    if np.any(np.asarray(temps) > LIMITS.temp_max_c):
        assert result.fault is Fault.MOTOR_TEMPERATURE and result.damping
    elif not result.damping:
        assert np.all(np.abs(pd_torque(result.command, state.q, state.dq)) <= limit + 1e-9)


def test_a_motor_exactly_at_its_maximum_temperature_gets_a_finite_command():
    """There the derated limit is 0 Nm (no fault yet: the fault is above the maximum): kp and the torque go to 0,
    never to NaN (0 / 0 in the kd cap sent NaN before)."""
    temps = np.full(12, 30.0)
    temps[11] = LIMITS.temp_max_c
    state = make_state(temperature=temps)
    for over_travel in (False, True):
        result = guard(LIMITS, state, 1.0, STAND + 0.1, 30.0, 1.0, STAND, over_travel=over_travel)
        assert result.ok and command_within_limits(result.command, LIMITS) is None
        assert pd_torque(result.command, state.q, state.dq)[11] == 0.0


def test_held_depth_has_a_maximum_age():
    state = make_state()
    held = DepthStatus(age_s=0.5, max_age_s=0.35, fallback="hold_last", hold_max_age_s=1.0)
    assert guard(LIMITS, state, 1.0, STAND, 30.0, 1.0, depth=held).depth_fallback
    too_old = DepthStatus(age_s=1.2, max_age_s=0.35, fallback="hold_last", hold_max_age_s=1.0)
    result = guard(LIMITS, state, 1.0, STAND, 30.0, 1.0, depth=too_old)
    assert result.fault is Fault.STALE_DEPTH and "too old to hold" in result.reason


# ---- torque feasibility over one period of travel; the step limit from the card or the motor speed -------------

finite_q = st.lists(plausible_q, min_size=12, max_size=12).map(np.array)
in_speed_dq = st.lists(st.floats(-17.3, 17.3), min_size=12, max_size=12).map(np.array)
any_target = st.lists(st.floats(-5.0, 5.0), min_size=12, max_size=12).map(np.array)
in_range_q = finite_q.map(lambda q: np.clip(q, LIMITS.hard_lower, LIMITS.hard_upper))  # no joint-range fault


def worst_torque_over_travel(target, kp, kd, q, dq, travel, points=9):
    """|kp (target - q') - kd dq| at ``points`` positions q' evenly over q +- travel, the worst per joint."""
    offsets = np.linspace(-1.0, 1.0, points)[:, None] * travel
    return np.max(np.abs(kp * (target - (q + offsets)) - kd * dq), axis=0)


def test_travel_is_the_speed_limit_times_the_period():
    np.testing.assert_allclose(LIMITS.travel, PROFILE.joints.velocity_array * PERIOD)
    np.testing.assert_allclose(LIMITS.travel[:3], [0.524, 0.524, 0.346])


@settings(max_examples=400, deadline=None)
@given(q=finite_q, dq=in_speed_dq, target=any_target, kp=st.floats(0.0, 500.0), kd=st.floats(0.0, 10.0),
       prev=st.one_of(st.none(), any_target))  # fmt: skip
def test_policy_torque_stays_feasible_over_one_period_of_travel(q, dq, target, kp, kd, prev):
    """For any state and request, the PD torque at every position the joint can reach within one period at its
    speed limit stays inside the torque limit (kd dq at the measured speed); target inside the soft limits, gains
    never raised."""
    kp_in, kd_in = np.full(12, kp), np.full(12, kd)
    out, kp_out, kd_out, _ = clip_targets(LIMITS, target, kp_in, kd_in, q, dq, prev, travel=LIMITS.travel)
    worst = worst_torque_over_travel(out, kp_out, kd_out, q, dq, LIMITS.travel)
    assert np.all(worst <= LIMITS.torque), (worst, out, kp_out)
    assert np.all((out >= LIMITS.q_lower) & (out <= LIMITS.q_upper))
    assert np.all(kp_out <= kp_in) and np.all(kd_out <= kd_in) and np.all(kp_out >= 0)


@settings(max_examples=300, deadline=None)
@given(q=st.one_of(in_range_q, q_vec), dq=st.one_of(in_speed_dq, dq_vec), target=st.one_of(any_target, joint_vec),
       kp=gain, kd=gain, prev=st.one_of(st.none(), any_target, joint_vec))  # fmt: skip
def test_policy_mode_guard_is_safe_for_any_input_and_over_the_travel(q, dq, target, kp, kd, prev):
    state = make_state(q, dq)
    result = guard(LIMITS, state, 1.0, target, kp, kd, prev_target=prev, over_travel=True)
    assert_safe(result, state)
    if not result.damping:
        cmd = result.command
        worst = worst_torque_over_travel(cmd.q, cmd.kp, cmd.kd, state.q, state.dq, LIMITS.travel)
        assert np.all(worst <= LIMITS.torque)


def test_stand_up_gains_keep_kp_at_the_sampled_state_and_lose_it_over_the_travel():
    """The stand-up (slow spline) keeps kp 100; the same request under the travel check gets kp <= tau / travel
    (about 46 on the hips), which is why only POLICY mode uses it."""
    state, kp = make_state(), PROFILE.stand.kp
    stand = guard(LIMITS, state, 1.0, STAND, kp, PROFILE.stand.kd, prev_target=STAND)
    assert np.all(stand.command.kp == kp) and stand.clipped_torque == 0
    policy = guard(LIMITS, state, 1.0, STAND, kp, PROFILE.stand.kd, prev_target=STAND, over_travel=True)
    hip = LIMITS.torque[0] / LIMITS.travel[0]
    assert policy.command.kp[0] == pytest.approx(hip, rel=1e-5) and 45 < hip < 47
    assert policy.command.kp[2] == kp  # the knee: 36 Nm / 0.346 rad = 104 > 100


def test_a_walking_request_at_the_policy_gains_passes_the_travel_check_unchanged():
    state = make_state(dq=np.full(12, 3.0))
    target = STAND + np.tile([0.05, -0.15, 0.25], 4)  # hip: |30 * -0.15 - 3| + 30 * 0.524 = 23.2 Nm <= 24
    result = guard(LIMITS, state, 1.0, target, 30.0, 1.0, prev_target=STAND, over_travel=True)
    assert result.ok and (result.clipped_step, result.clipped_torque, result.clipped_limit) == (0, 0, 0)
    np.testing.assert_array_equal(result.command.q, target)


def test_travel_check_moves_a_target_the_sampled_check_lets_through():
    hips = [1, 4, 7]
    target = STAND.copy()
    target[hips] -= 0.25  # HipY at kp 30: 7.5 Nm at rest, 7.5 + 30 * 0.524 = 23.2 Nm over the travel: fine
    assert guard(LIMITS, make_state(), 1.0, target, 30.0, 1.0, STAND, over_travel=True).clipped_torque == 0
    moving = make_state(dq=np.full(12, 3.0))  # 7.5 + 3 (kd dq) = 10.5 Nm here, 26.2 Nm over the travel
    sampled = guard(LIMITS, moving, 1.0, target, 30.0, 1.0, STAND)
    travel = guard(LIMITS, moving, 1.0, target, 30.0, 1.0, STAND, over_travel=True)
    assert sampled.clipped_torque == 0 and travel.clipped_torque == 3
    worst = worst_torque_over_travel(travel.command.q, 30.0, 1.0, moving.q, moving.dq, LIMITS.travel)
    assert np.all(worst[hips] == pytest.approx(LIMITS.torque[hips], rel=1e-5))


@settings(max_examples=100, deadline=None)
@given(q=st.lists(finite_q, min_size=4, max_size=4).map(np.array),
       dq=st.lists(in_speed_dq, min_size=4, max_size=4).map(np.array),
       target=st.lists(any_target, min_size=4, max_size=4).map(np.array))  # fmt: skip
def test_the_training_envs_batched_clip_is_the_guards_policy_mode(q, dq, target):
    """pie_deploy.train.envs.legged clips all robots at once with ``travel=limits.travel``; each row is what the guard
    sends in POLICY mode from that state (one implementation)."""
    kp, kd = np.full(12, 30.0), np.full(12, 1.0)
    prev = np.tile(np.clip(STAND, LIMITS.q_lower, LIMITS.q_upper), (4, 1))
    batch, _, _, _ = clip_targets(LIMITS, target, kp, kd, q, dq, prev, travel=LIMITS.travel)
    for i in range(4):
        result = guard(LIMITS, make_state(q[i], dq[i]), 1.0, target[i], kp, kd, prev[i], over_travel=True)
        if not result.damping:
            np.testing.assert_array_equal(batch[i], result.command.q)


def test_step_limit_is_the_tightest_of_profile_card_and_speed_times_period():
    profile_step = PROFILE.safety.max_target_step
    np.testing.assert_allclose(LIMITS.max_target_step, np.minimum(profile_step, LIMITS.travel))
    assert np.all(GuardLimits.from_profile(PROFILE, PERIOD, 0.1).max_target_step == 0.1)  # the card's, tighter
    assert np.all(GuardLimits.from_profile(PROFILE, PERIOD, 0.4).max_target_step == profile_step)
    fast = GuardLimits.from_profile(PROFILE, 0.005)  # 200 Hz: 26.2 * 0.005 = 0.131 rad, knee 0.0865
    np.testing.assert_allclose(fast.max_target_step, PROFILE.joints.velocity_array * 0.005)
    slow_motor = replace(PROFILE, safety=replace(PROFILE.safety, velocity_limit_factor=0.5))
    np.testing.assert_allclose(GuardLimits.from_profile(slow_motor, PERIOD).max_target_step[2], 17.3 * 0.5 * PERIOD)


def test_the_step_limit_binds_per_joint_at_the_derived_value():
    limits = GuardLimits.from_profile(PROFILE, 0.005)
    result = guard(limits, make_state(), 1.0, STAND + 1.0, 1.0, 0.0, prev_target=STAND)
    np.testing.assert_allclose(result.command.q - STAND, limits.max_target_step)
    assert result.clipped_step == 12
