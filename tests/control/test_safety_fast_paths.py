"""The guard's fast paths give exactly what its general code gives: check_faults with its vector screen against
the same checks run one by one, and clip_targets with the limits' precomputed constants against the general path
(the same torque and travel as fresh arrays, which the fast path does not recognise)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.types import ImuReading, RobotState
from pie_deploy.config.profile import load_profile
from pie_deploy.control import safety
from pie_deploy.control.safety import GuardLimits, check_faults, clip_targets, overspeed_counts

PROFILE = load_profile()
LIMITS = GuardLimits.from_profile(PROFILE, 0.02)
LO, HI = LIMITS.hard_lower, LIMITS.hard_upper


def near(centre: np.ndarray, spread: float):
    """12 values around ``centre`` (per joint), including exact limits and the tolerance's edge."""
    tol = LIMITS.joint_range_tolerance
    picks = st.sampled_from([-1.0, 1.0, 0.0, 0.5, -0.5, 1.0 + 1e-12, -1.0 - 1e-12])
    return st.lists(st.floats(-spread, spread) | picks, min_size=12, max_size=12).map(
        lambda xs: np.array([c + x * tol if abs(x) <= 1.0 + 1e-9 else c + x for c, x in zip(centre, xs)])
    )


joint_q = st.one_of(near(LO, 0.5), near(HI, 0.5), near(0.5 * (LO + HI), 1.0))
joint_dq = st.lists(st.floats(-40.0, 40.0), min_size=12, max_size=12).map(np.array)
gyro = st.lists(st.floats(-30.0, 30.0), min_size=3, max_size=3).map(np.array)
temps = st.lists(st.floats(-50.0, 150.0) | st.just(math.nan), min_size=12, max_size=12).map(np.array)


def _state(q, dq, g, t):
    return RobotState(stamp=1.0, imu=ImuReading(1.0, np.zeros(3), g, np.array([0.0, 0.0, 9.81])), q=q, dq=dq,
                      temperature=t)  # fmt: skip


@settings(max_examples=400, deadline=None)
@given(joint_q, joint_dq, gyro, temps, st.booleans())
def test_the_screen_never_changes_what_check_faults_finds(q, dq, g, t, with_counts):
    state = _state(q, dq, g, t)
    counts = overspeed_counts(LIMITS, dq, np.full(12, 3)) if with_counts else None
    fast = check_faults(LIMITS, state, 1.0, overspeed=counts)
    original = safety._maybe_joint_fault
    safety._maybe_joint_fault = lambda *args: True  # every check, one by one
    try:
        exact = check_faults(LIMITS, state, 1.0, overspeed=counts)
    finally:
        safety._maybe_joint_fault = original
    assert fast == exact


@settings(max_examples=300, deadline=None)
@given(joint_q, joint_dq, st.lists(st.floats(-3.0, 3.0), min_size=12, max_size=12).map(np.array),
       st.floats(0.0, 200.0), st.floats(0.0, 10.0), st.booleans())  # fmt: skip
def test_precomputed_constants_give_the_general_paths_floats(q, dq, step, kp, kd, travel):
    q = np.clip(q, LIMITS.q_lower - 0.2, LIMITS.q_upper + 0.2)
    target = q + 0.1 * step
    kp_arr, kd_arr = np.full(12, kp), np.full(12, kd)
    prev = np.clip(q, LIMITS.q_lower, LIMITS.q_upper)
    fast = clip_targets(LIMITS, target, kp_arr, kd_arr, q, dq, prev, LIMITS.torque,
                        LIMITS.travel if travel else None)  # fmt: skip
    general = clip_targets(LIMITS, target, kp_arr, kd_arr, q, dq, prev, LIMITS.torque.copy(),
                           LIMITS.travel.copy() if travel else None)  # fmt: skip
    for a, b in zip(fast[:3], general[:3]):
        assert a.tobytes() == b.tobytes()
    assert fast[3] == general[3]


@settings(max_examples=300, deadline=None)
@given(joint_q, st.lists(st.floats(-40.0, 40.0) | st.just(0.0), min_size=12, max_size=12).map(np.array),
       st.lists(st.floats(-3.0, 3.0), min_size=12, max_size=12).map(np.array),
       st.lists(st.floats(0.0, 200.0) | st.just(0.0), min_size=12, max_size=12).map(np.array),
       st.lists(st.floats(0.0, 10.0) | st.just(0.0), min_size=12, max_size=12).map(np.array),
       st.lists(st.floats(-0.05, 0.05), min_size=12, max_size=12).map(np.array), st.booleans())  # fmt: skip
def test_the_float_path_gives_the_array_paths_floats(q, dq, step, kp, kd, prev_offset, travel):
    """Per-joint gains (zeros included), joints at rest and previous targets off the measured position: the usual
    period's float path (which hands every unusual joint to the array path) against the array path itself."""
    q = np.clip(q, LIMITS.q_lower - 0.2, LIMITS.q_upper + 0.2)
    target = q + 0.1 * step
    prev = np.clip(q + prev_offset, LIMITS.q_lower, LIMITS.q_upper)
    fast = clip_targets(LIMITS, target, kp, kd, q, dq, prev, LIMITS.torque, LIMITS.travel if travel else None)
    original = safety._clip_targets_floats
    safety._clip_targets_floats = lambda *args: None  # the array path alone
    try:
        general = clip_targets(LIMITS, target, kp, kd, q, dq, prev, LIMITS.torque, LIMITS.travel if travel else None)
    finally:
        safety._clip_targets_floats = original
    for a, b in zip(fast[:3], general[:3]):
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
    assert fast[3] == general[3]


def _same_result(a, b) -> None:
    for name in ("q", "dq", "tau_ff", "kp", "kd"):
        x, y = getattr(a.command, name), getattr(b.command, name)
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), name
    assert a.command.stamp == b.command.stamp
    assert (a.fault, a.reason, a.damping, a.clipped_limit, a.clipped_step, a.clipped_torque, a.depth_fallback) == (
        b.fault, b.reason, b.damping, b.clipped_limit, b.clipped_step, b.clipped_torque, b.depth_fallback)  # fmt: skip


depth_status = st.none() | st.builds(
    safety.DepthStatus, st.sampled_from([0.0, 0.05, 0.2, 0.5, math.inf]), st.just(0.2),
    st.sampled_from(["damp", "hold_last"]), st.sampled_from([0.3, math.inf]),
)  # fmt: skip
SPEED = np.minimum(LIMITS.velocity, LIMITS.derived.hard_speed)
EDGE = [-1.0, 1.0, 1.0 + 1e-12, -1.0 - 1e-12, 0.0]  # fractions of a limit: on it, a hair past it, zero


def fractions(size: int, usual: bool):
    """``size`` fractions of a limit: inside it (usual), or inside with its edges and a hair past it."""
    inside = st.floats(-0.9, 0.9)
    return st.lists(inside if usual else inside | st.sampled_from(EDGE), min_size=size, max_size=size).map(np.array)


@st.composite
def periods(draw):
    """A state and request: half of them the usual period (every value inside its limit, a fresh finite state, kp
    > 0, a previous target near the measured position), the rest with each limit's edges, values past them, kp 0,
    stale or non-finite stamps, previous targets far off and arbitrary over-speed counts."""
    usual = draw(st.booleans())
    mid = 0.5 * (LO + HI)
    q = draw(near(mid, 0.3) if usual else joint_q)
    dq = draw(fractions(12, usual)) * SPEED * (0.2 if usual else 1.0) if usual or draw(st.booleans()) else \
        draw(joint_dq)
    g = draw(fractions(3, usual)) * LIMITS.max_angular_rate
    r = draw(fractions(2, usual))
    rpy = np.array([r[0] * LIMITS.max_roll, r[1] * LIMITS.max_pitch, draw(st.floats(-3.0, 3.0))])
    cool = st.floats(0.0, LIMITS.temp_warn_c - 1.0)
    hot = st.sampled_from([LIMITS.temp_warn_c, np.nextafter(LIMITS.temp_warn_c, math.inf), LIMITS.temp_max_c + 1.0])
    t = np.array(draw(st.lists(cool | st.just(math.nan) if usual else cool | hot, min_size=12, max_size=12)))
    kp = np.array(draw(st.lists(st.floats(1.0, 200.0) if usual else st.floats(1.0, 200.0) | st.just(0.0),
                                min_size=12, max_size=12)))  # fmt: skip
    kd = np.array(draw(st.lists(st.floats(0.1 if usual else 0.0, 10.0), min_size=12, max_size=12)))
    step = np.array(draw(st.lists(st.floats(-1.0 if usual else -3.0, 1.0 if usual else 3.0), min_size=12,
                                  max_size=12)))  # fmt: skip
    offset = np.array(draw(st.lists(st.floats(-0.05, 0.05) if usual else st.floats(-0.5, 0.5), min_size=12,
                                    max_size=12)))  # fmt: skip
    stamp = 1.0 if usual else draw(st.sampled_from([1.0, 0.99, 1.0 - LIMITS.state_max_age_s, math.nan]))
    counts = None if usual else draw(st.sampled_from([None, "counted", "own"]))
    over = {"counted": overspeed_counts(LIMITS, dq, np.full(12, 1)), "own": np.zeros(12, np.int64)}.get(counts)
    state = RobotState(stamp=stamp, imu=ImuReading(stamp, rpy, g, np.array([0.0, 0.0, 9.81])), q=q, dq=dq,
                       temperature=t)  # fmt: skip
    return state, q + 0.1 * step, kp, kd, q + offset, over


@settings(max_examples=600, deadline=None)
@given(periods(), depth_status, st.booleans(), st.booleans())
def test_the_usual_period_path_gives_the_general_guards_result(period, depth, travel, dry_run):
    """The whole guard on Python floats (states inside and outside every limit, stale and non-finite ones, gains 0,
    previous targets past the soft limits, every depth rule) against its general code, field by field, bit by
    bit."""
    state, target, kp, kd, prev, over = period
    args = (LIMITS, state, 1.0, target, kp, kd, prev)
    kwargs = dict(depth=depth, dry_run=dry_run, overspeed=over, over_travel=travel)
    fast = safety.guard(*args, **kwargs)
    original = safety._usual_period
    safety._usual_period = lambda *a: None  # the general code alone
    try:
        general = safety.guard(*args, **kwargs)
    finally:
        safety._usual_period = original
    _same_result(fast, general)


def test_the_usual_period_path_judges_the_usual_period():
    """The property test above compares results; this one makes sure the fast path is the one that answered a
    plain walking period (so the comparison is not between the general code and itself)."""
    q = 0.5 * (LIMITS.q_lower + LIMITS.q_upper)
    state = RobotState(stamp=1.0, imu=ImuReading(1.0, np.zeros(3), np.zeros(3), np.array([0.0, 0.0, 9.81])), q=q,
                       dq=np.full(12, 0.5), temperature=np.full(12, 40.0))  # fmt: skip
    counts = overspeed_counts(LIMITS, state.dq, None)
    assert counts is safety.NO_OVERSPEED and not counts.flags.writeable
    result = safety._usual_period(LIMITS, state, 1.0, q + 0.01, np.full(12, 30.0), np.full(12, 1.0), q, None, counts,
                                  True)  # fmt: skip
    assert result is not None and result.ok and not result.damping
    assert result.command.q.tobytes() == (q + 0.01).tobytes()
    hot = RobotState(stamp=1.0, imu=state.imu, q=q, dq=state.dq, temperature=np.full(12, 80.0))  # derating
    assert safety._usual_period(LIMITS, hot, 1.0, q, np.full(12, 30.0), np.full(12, 1.0), q, None, counts,
                                True) is None  # fmt: skip


torques = st.lists(st.floats(-60.0, 60.0) | st.sampled_from([0.0, -0.0, math.nan, math.inf, -math.inf]), min_size=12,
                   max_size=12).map(np.array)  # fmt: skip


@settings(max_examples=400, deadline=None)
@given(joint_q, joint_dq, torques, st.lists(st.floats(0.0, 200.0), min_size=12, max_size=12).map(np.array),
       st.lists(st.floats(0.0, 10.0), min_size=12, max_size=12).map(np.array),
       st.lists(st.floats(-0.5, 0.5) | st.just(math.nan), min_size=12, max_size=12).map(np.array),
       st.sampled_from([0.0, 1.0, 5.0]), st.sampled_from([0.0, 0.5, 1.0]))  # fmt: skip
def test_the_float_path_counts_the_loaded_joints_as_the_array_path(q, dq, tau, kp, kd, offset, min_torque,
                                                                   deviation):  # fmt: skip
    """`not_following` on Python floats against its array code (NaN and infinite readings, zero torques)."""
    from hal.types import JointCommand

    cmd = JointCommand(stamp=1.0, q=q + offset, kp=kp, kd=kd)
    state = RobotState(stamp=1.0, imu=ImuReading(1.0, np.zeros(3), np.zeros(3), np.zeros(3)), q=q, dq=dq, tau=tau)
    fast = safety.not_following(cmd, state, LIMITS.torque, min_torque, deviation)
    original = safety._following_floats
    safety._following_floats = lambda *a: None
    try:
        general = safety.not_following(cmd, state, LIMITS.torque, min_torque, deviation)
    finally:
        safety._following_floats = original
    assert fast == general
    assert safety._following_floats(cmd, state, LIMITS.torque, min_torque, deviation) is not None  # it answered


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True) | st.floats(-20.0, 20.0), min_size=0, max_size=12),
       st.sampled_from([np.float32, np.float64]), st.sampled_from([5.0, 100.0]))  # fmt: skip
def test_check_action_judges_as_the_arrays_maximum(values, dtype, max_abs):
    """check_action's float path (finite actions) against max |a| by numpy, for any entries and both widths."""
    with np.errstate(over="ignore"):
        a = np.array(values, dtype=dtype)
    worst = float(np.abs(a).max()) if a.size else 0.0
    fault, why = safety.check_action(a, max_abs)
    if not math.isfinite(worst):
        assert fault is safety.Fault.NONFINITE_REQUEST
    elif worst > max_abs:
        assert fault is safety.Fault.ABSURD_ACTION and f"{worst:.3g}" in why
    else:
        assert (fault, why) == (None, "ok")
