"""The safety guard: the last word on every joint command before it leaves the program.

`guard` is a pure function of (limits, state, time, requested targets and gains, previous target, depth
status). It returns a `GuardResult` whose command is, by construction, either

* a position command with every target inside the soft joint limits, finite non-negative gains, zero feed-forward
  torque and zero velocity target, whose PD torque ``kp (q_target - q) - kd dq`` is inside the torque limit on
  every joint: at the state the guard saw, and with ``over_travel`` (POLICY mode) at every position the joint
  can reach within one control period at its speed limit (``q +- velocity * period``, the damping part at the
  measured ``dq``), or
* damping: kp 0, the profile's damping kd (lowered per joint where ``kd |dq|`` alone would exceed the torque
  limit), targets inside the soft limits,

together with the fault (if any) and a one-line reason. Everything is SDK joint order, SI units, radians.

Faults (all lead to damping): non-finite state, non-finite request, state older than the profile's
``safety.state_stale_periods`` control periods, |roll| or |pitch| over the cutoff, a joint faster than its speed
limit, a joint position far outside its range (encoder error), and depth older than the card's ``max_age_s`` when
the card's fallback is ``damp`` (with ``hold_last`` the command goes through and ``depth_fallback`` is set).

Latching (a fault keeps the robot in damping until an operator reset) is state, so it lives in the small
`SafetyLatch` beside the pure function.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from functools import cached_property
from typing import Literal

import numpy as np

from hal.types import NUM_JOINTS, JointCommand, RobotState
from pie_deploy.config.profile import RobotProfile

#: Torques are kept this fraction inside the limit so float rounding (and float32 on the wire) cannot cross it.
TORQUE_MARGIN = 1e-6


class Fault(StrEnum):
    NONFINITE_STATE = "nonfinite_state"
    NONFINITE_REQUEST = "nonfinite_request"
    STALE_STATE = "stale_state"
    ATTITUDE = "attitude"
    JOINT_SPEED = "joint_speed"
    JOINT_RANGE = "joint_range"
    STALE_DEPTH = "stale_depth"
    OPERATOR_ESTOP = "operator_estop"
    ABSURD_ACTION = "absurd_action"  # a finite network output far beyond anything a working policy produces
    ANGULAR_RATE = "angular_rate"
    MOTOR_TEMPERATURE = "motor_temperature"
    CONTROL_LOST = "control_lost"  # the robot left SDK control (link gap, robot not following)
    LATENCY = "latency"  # round trip above the bound, or the state's delay grew


@dataclass(frozen=True)
class GuardLimits:
    """Every number the guard uses, in SDK order and SI units (build with `from_profile`)."""

    q_lower: np.ndarray  # soft lower limit, rad
    q_upper: np.ndarray  # soft upper limit, rad
    hard_lower: np.ndarray
    hard_upper: np.ndarray
    torque: np.ndarray  # Nm, > 0
    velocity: np.ndarray  # rad/s, > 0 (already multiplied by the profile's velocity_limit_factor)
    max_target_step: np.ndarray  # rad per control period, per joint (see from_profile)
    max_roll: float  # rad
    max_pitch: float  # rad
    state_max_age_s: float
    damping_kd: float
    joint_range_tolerance: float  # rad outside the hard range that counts as an encoder/state error
    max_angular_rate: float = math.inf  # rad/s
    joint_speed_samples: int = 1  # consecutive over-limit samples that fault
    joint_speed_hard_factor: float = 1.0  # one sample beyond this times the limit faults at once
    temp_warn_c: float = math.inf  # torque derating starts here
    temp_max_c: float = math.inf  # fault above
    #: rad: how far each joint can travel in one control period at its speed limit (velocity * period).
    travel: np.ndarray = field(default_factory=lambda: np.zeros(NUM_JOINTS))
    #: Whether POLICY mode holds the torque over ``travel`` (the policy's card names the travel check: training
    #: applied it). False: the sampled-state clip, never a reshaping the policy was not trained under.
    travel_check: bool = True

    @classmethod
    def from_profile(
        cls, profile: RobotProfile, period_s: float, card_step: float | None = None, travel_check: bool = True
    ) -> GuardLimits:
        """The limits at control period ``period_s``. The per-step target limit is the tightest of the profile's
        ``safety.max_target_step``, ``card_step`` (what the policy's training allowed, when its card says) and the
        joint's travel in one period at its speed limit (a target further than that cannot be followed anyway)."""
        j, s = profile.joints, profile.safety
        velocity = j.velocity_array * s.velocity_limit_factor
        travel = velocity * period_s
        step = np.minimum(travel, min(s.max_target_step, math.inf if card_step is None else card_step))
        return cls(
            q_lower=j.soft_lower,
            q_upper=j.soft_upper,
            hard_lower=j.lower_array,
            hard_upper=j.upper_array,
            torque=j.torque_array,
            velocity=velocity,
            max_target_step=step,
            max_roll=math.radians(s.max_roll_deg),
            max_pitch=math.radians(s.max_pitch_deg),
            state_max_age_s=s.state_stale_periods * period_s,
            damping_kd=profile.damping.kd,
            joint_range_tolerance=s.joint_range_tolerance,
            max_angular_rate=s.max_angular_rate,
            joint_speed_samples=s.joint_speed_samples,
            joint_speed_hard_factor=s.joint_speed_hard_factor,
            temp_warn_c=s.motor_temp_warn_c,
            temp_max_c=s.motor_temp_max_c,
            travel=travel,
            travel_check=travel_check,
        )

    @cached_property
    def derived(self) -> _Derived:
        """Per-period constants computed once (the guard runs every period; these never change)."""
        return _Derived.of(self)


@dataclass(frozen=True)
class _Derived:
    """What `clip_targets` and `check_faults` would otherwise recompute from the limits every period,
    computed by the same expressions (so every result is bit-identical to computing it in place)."""

    tau: np.ndarray  #: torque * (1 - TORQUE_MARGIN), Nm
    tau_positive: bool  #: every tau > 0 (then tau / 0 is +inf: no ``where`` needed for the kd cap)
    kp_travel_cap: np.ndarray  #: tau * (1 - TORQUE_MARGIN) / travel, the kp bound of the travel check
    travel_positive: bool  #: every travel > 0 (the torque interval needs no widening to contain err = 0)
    hard_speed: np.ndarray  #: joint_speed_hard_factor * velocity, rad/s
    range_lower: np.ndarray  #: hard_lower - joint_range_tolerance, rad
    range_upper: np.ndarray  #: hard_upper + joint_range_tolerance, rad
    range_centre: np.ndarray  #: mid-point of [range_lower, range_upper], rad
    #: Thresholds of |gyro| (3), |dq| (12), |q - range_centre| (12, a hair inside the range), |temperature| (12)
    screen: np.ndarray
    #: Python float lists of tau, kp_travel_cap and the limits' travel, max_target_step, q_lower and q_upper (the
    #: float path of `clip_targets`), and of `_usual_period`'s per-joint thresholds: ``speed`` (the lower of the
    #: speed limit and the one-sample hard limit), ``range_lower``, ``range_upper``
    floats: dict[str, list[float]] = field(default_factory=dict)
    #: `_usual_period` may judge a period at all: a previous sample can never fault alone
    #: (``joint_speed_samples`` >= 1), every tau and travel > 0
    usual: bool = False
    #: deg C: a motor above this is derated or faults (the lower of the warning and the maximum temperature)
    temp_screen: float = math.inf

    @classmethod
    def of(cls, limits: GuardLimits) -> _Derived:
        tau = limits.torque * (1 - TORQUE_MARGIN)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            kp_travel_cap = tau * (1 - TORQUE_MARGIN) / limits.travel
        slack = limits.joint_range_tolerance
        lower, upper = limits.hard_lower - slack, limits.hard_upper + slack
        finite = np.isfinite(lower) & np.isfinite(upper)
        centre = np.where(finite, 0.5 * (lower + upper), 0.0)
        half = np.where(finite, 0.5 * (upper - lower) * (1.0 - 1e-9), -1.0)  # an open range: always the exact test
        hard_speed = limits.joint_speed_hard_factor * limits.velocity
        tau_positive, travel_positive = bool(np.all(tau > 0)), bool(np.all(limits.travel > 0))
        screen = np.concatenate(
            (np.full(3, limits.max_angular_rate), hard_speed, half, np.full(NUM_JOINTS, limits.temp_max_c))
        )
        return cls(
            tau=tau,
            tau_positive=tau_positive,
            kp_travel_cap=kp_travel_cap,
            travel_positive=travel_positive,
            hard_speed=hard_speed,
            range_lower=lower,
            range_upper=upper,
            range_centre=centre,
            screen=screen,
            floats={
                "tau": np.broadcast_to(tau, (NUM_JOINTS,)).tolist(),
                "kp_travel_cap": np.broadcast_to(kp_travel_cap, (NUM_JOINTS,)).tolist(),
                **{
                    name: np.broadcast_to(np.asarray(getattr(limits, name), dtype=np.float64), (NUM_JOINTS,)).tolist()
                    for name in ("travel", "max_target_step", "q_lower", "q_upper")
                },
                "speed": np.broadcast_to(np.minimum(limits.velocity, hard_speed), (NUM_JOINTS,)).tolist(),
                "range_lower": np.broadcast_to(lower, (NUM_JOINTS,)).tolist(),
                "range_upper": np.broadcast_to(upper, (NUM_JOINTS,)).tolist(),
            },
            usual=limits.joint_speed_samples >= 1 and tau_positive and travel_positive,
            temp_screen=min(limits.temp_warn_c, limits.temp_max_c),
        )


@dataclass(frozen=True)
class DepthStatus:
    """Age of the depth the policy is using (s; ``math.inf`` before the first frame) and the card's rule."""

    age_s: float
    max_age_s: float
    fallback: Literal["damp", "hold_last"] = "damp"
    hold_max_age_s: float = math.inf  # with hold_last: the held depth may be this old at most


@dataclass(frozen=True)
class GuardResult:
    command: JointCommand
    fault: Fault | None
    reason: str
    damping: bool
    clipped_limit: int = 0  # joints whose target the soft limits moved
    clipped_step: int = 0  # joints whose target the per-step limit moved
    clipped_torque: int = 0  # joints whose target (or kp) the torque limit moved
    depth_fallback: bool = False  # stale depth with the ``hold_last`` rule

    @property
    def ok(self) -> bool:
        return self.fault is None


#: `overspeed_counts`' answer when no joint is over its speed limit: one read-only array for every such period (the
#: guard's usual-period path recognises it by identity).
NO_OVERSPEED = np.zeros(NUM_JOINTS, dtype=np.int64)
NO_OVERSPEED.flags.writeable = False


def overspeed_counts(limits: GuardLimits, dq: np.ndarray, previous: np.ndarray | None) -> np.ndarray:
    """Per joint, how many consecutive samples (this one included) were over the speed limit (read-only
    `NO_OVERSPEED` when none is)."""
    fast = ~(np.abs(dq) <= limits.velocity)  # NaN counts as fast (the non-finite fault comes first anyway)
    if not np.count_nonzero(fast):  # the usual period: every count back to 0 (what the where() below gives)
        return NO_OVERSPEED
    prev = np.zeros(NUM_JOINTS, dtype=np.int64) if previous is None else previous
    return np.where(fast, prev + 1, 0)


def derated_torque(limits: GuardLimits, temperature: np.ndarray) -> np.ndarray:
    """The torque limit at these motor temperatures (deg C): full up to ``temp_warn_c``, falling linearly to zero
    at ``temp_max_c``. Non-finite readings leave the limit as it is (a missing sensor is not a hot motor).
    Returns ``limits.torque`` itself when no motor is above ``temp_warn_c`` (the factor is exactly 1 then)."""
    temperature = np.asarray(temperature, dtype=np.float64)
    if not np.count_nonzero(temperature > limits.temp_warn_c):  # NaN compares False: a missing sensor is not hot
        return limits.torque
    with np.errstate(all="ignore"):
        span = limits.temp_max_c - limits.temp_warn_c
        hot = (np.asarray(temperature, dtype=np.float64) - limits.temp_warn_c) / span
        factor = np.where(np.isfinite(hot), 1.0 - np.clip(hot, 0.0, 1.0), 1.0)
    return limits.torque * factor


def check_action(action: np.ndarray, max_abs: float) -> tuple[Fault | None, str]:
    """A finite but absurd network output (beyond ``max_abs``) is a broken policy: a fault, never a clip."""
    a = np.asarray(action)
    values = a.tolist() if a.ndim == 1 else None
    if values is not None and math.isfinite(sum(values)):  # the usual action: twelve finite floats
        worst = max(map(abs, values), default=0.0)  # (no NaN, so the maximum is the array's, in any order)
    else:  # max |a| is NaN when any entry is NaN and inf when any is infinite: one reduction checks both
        worst = float(np.abs(a).max()) if a.size else 0.0
    if not math.isfinite(worst):
        return Fault.NONFINITE_REQUEST, "the policy's action contains NaN or inf"
    if worst > max_abs:
        return Fault.ABSURD_ACTION, f"the policy's action reaches {worst:.3g} (limit {max_abs:g})"
    return None, "ok"


def check_faults(
    limits: GuardLimits,
    state: RobotState,
    now: float,
    depth: DepthStatus | None = None,
    overspeed: np.ndarray | None = None,
) -> tuple[Fault | None, str, bool]:
    """The first fault in ``state`` at time ``now`` as ``(fault, reason, depth_fallback)``; ``(None, "ok", ...)``
    when there is none. ``overspeed`` is `overspeed_counts` including this state (None: this sample
    alone)."""
    derived = limits.derived
    if not (math.isfinite(state.stamp) and _all_finite(state.q, state.dq, state.imu.rpy, state.imu.gyro)):
        return Fault.NONFINITE_STATE, "state contains NaN or inf", False
    age = now - state.stamp
    if age >= limits.state_max_age_s - 1e-9:
        return (
            Fault.STALE_STATE,
            f"state is {age * 1e3:.0f} ms old (limit {limits.state_max_age_s * 1e3:.0f} ms)",
            False,
        )
    roll, pitch = float(state.imu.rpy[0]), float(state.imu.rpy[1])
    if abs(roll) > limits.max_roll:
        return Fault.ATTITUDE, f"roll {math.degrees(roll):.1f} deg beyond {math.degrees(limits.max_roll):.0f}", False
    if abs(pitch) > limits.max_pitch:
        return (
            Fault.ATTITUDE,
            f"pitch {math.degrees(pitch):.1f} deg beyond {math.degrees(limits.max_pitch):.0f}",
            False,
        )
    if _maybe_joint_fault(limits, state, overspeed):  # else none of these can fault (one vector test said so)
        rate = float(np.abs(state.imu.gyro).max())
        if rate > limits.max_angular_rate:
            return Fault.ANGULAR_RATE, f"body turning at {rate:.1f} rad/s (limit {limits.max_angular_rate:g})", False
        counts = overspeed_counts(limits, state.dq, None) if overspeed is None else overspeed
        # One noisy velocity sample is not an overspeed; a run of them, or one far beyond the limit, is.
        hard = np.abs(state.dq) > derived.hard_speed
        fast = (counts >= limits.joint_speed_samples) | hard
        if fast.any():
            i = int(np.argmax(fast))
            return Fault.JOINT_SPEED, f"joint {i} at {state.dq[i]:.1f} rad/s beyond {limits.velocity[i]:.1f}", False
        temp = np.asarray(state.temperature, dtype=np.float64)
        hot = temp > limits.temp_max_c
        if hot.any():
            i = int(np.argmax(hot))
            return Fault.MOTOR_TEMPERATURE, f"joint {i} motor at {temp[i]:.0f} C (limit {limits.temp_max_c:g})", False
        out = (state.q < derived.range_lower) | (state.q > derived.range_upper)
        if out.any():
            i = int(np.argmax(out))
            return Fault.JOINT_RANGE, f"joint {i} reads {state.q[i]:.2f} rad, outside its range", False
    return depth_check(depth)


def depth_check(depth: DepthStatus | None) -> tuple[Fault | None, str, bool]:
    """`check_faults`' last check, the depth's age against the card's rule: ``(fault, reason, depth_fallback)``."""
    if depth is not None and not depth.age_s <= depth.max_age_s:
        what = "no depth yet" if math.isinf(depth.age_s) else f"depth is {depth.age_s * 1e3:.0f} ms old"
        if depth.fallback == "damp":
            return Fault.STALE_DEPTH, f"{what} (limit {depth.max_age_s * 1e3:.0f} ms)", False
        if not depth.age_s <= depth.hold_max_age_s:
            return Fault.STALE_DEPTH, f"{what}: too old to hold (limit {depth.hold_max_age_s * 1e3:.0f} ms)", False
        return None, f"{what}: holding the last depth", True
    return None, "ok", False


def _maybe_joint_fault(limits: GuardLimits, state: RobotState, overspeed: np.ndarray | None) -> bool:
    """False only when none of check_faults' rate, joint-speed, temperature and joint-range checks can fault on
    this (finite) state: one comparison of |gyro, dq, q - range centre, temperature| against their thresholds,
    conservative by construction (the range test's half-width is a hair narrower than the range, so rounding
    can only send a borderline joint to the exact checks, never past them; |temperature| > limit includes
    temperature > limit). True sends the caller through the exact checks in their order."""
    derived = limits.derived
    values = np.concatenate((state.imu.gyro, state.dq, state.q - derived.range_centre, state.temperature))
    if values.shape != derived.screen.shape:  # not the usual shapes: let the exact checks judge
        return True
    np.abs(values, out=values)
    if np.count_nonzero(values > derived.screen):
        return True
    counts = overspeed_counts(limits, state.dq, None) if overspeed is None else overspeed
    return int(counts.max()) >= limits.joint_speed_samples


def _all_finite(*arrays: np.ndarray) -> bool:
    """Every entry of every array finite. One product with zeros: inf * 0 and NaN * 0 are NaN, finite * 0 is 0, and
    a sum of zeros cannot overflow, so the dot product is finite exactly when every entry is."""
    values = np.concatenate(arrays)
    return math.isfinite(values @ np.zeros(values.shape[0]))


def damping_command(limits: GuardLimits, state: RobotState, stamp: float, kd: float | None = None) -> JointCommand:
    """kp 0 and ``kd`` (the profile's damping kd by default), lowered per joint so ``kd |dq|`` stays inside the
    torque limit. Targets are the measured positions clipped into the soft limits (irrelevant at kp 0, but
    never outside the limits); joints without a finite reading get mid-range."""
    kd_value = limits.damping_kd if kd is None else float(kd)
    mid = 0.5 * (limits.q_lower + limits.q_upper)
    with np.errstate(all="ignore"):
        q = np.where(np.isfinite(state.q), state.q, mid)
        q = np.clip(q, limits.q_lower, limits.q_upper)
        kd_arr = _feasible_kd(np.full(NUM_JOINTS, kd_value), state.dq, limits.torque)
    cmd = JointCommand(stamp=stamp, q=q, kd=kd_arr)
    return cmd


def _feasible_kd(kd: np.ndarray, dq: np.ndarray, torque: np.ndarray) -> np.ndarray:
    """Lower kd where ``kd |dq|`` alone would exceed the torque limit (non-finite dq leaves kd as it is)."""
    with np.errstate(all="ignore"):
        speed = np.abs(dq)
        cap = np.where((speed > 0) & np.isfinite(speed), torque * (1 - TORQUE_MARGIN) / speed, np.inf)
        return np.minimum(kd, cap)


def _per_joint(value: np.ndarray | float) -> np.ndarray:
    """One gain per joint from a scalar or a (12,) array (anything else raises)."""
    arr = np.asarray(value, dtype=np.float64)
    return arr if arr.shape == (NUM_JOINTS,) else np.broadcast_to(arr, (NUM_JOINTS,))


def _clip(x: np.ndarray, lo: np.ndarray | float, hi: np.ndarray | float) -> np.ndarray:
    """``np.clip`` without its per-call overhead (NaN bounds are never passed)."""
    return np.minimum(np.maximum(x, lo), hi)


def clip_targets(
    limits: GuardLimits,
    q_target: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    q: np.ndarray,
    dq: np.ndarray,
    prev_target: np.ndarray | None,
    torque: np.ndarray | None = None,
    travel: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int, int]]:
    """Apply, in order: the per-step limit around ``prev_target``, the torque-feasibility interval, the soft
    limits; then lower kp wherever the soft limits left the PD torque over the limit. Inputs must be finite
    (the guard checks first). ``torque`` overrides the limits' torque (temperature derating).

    ``travel`` (rad per joint, ``limits.travel`` in POLICY mode; None: 0) makes the torque check hold at every
    position ``q +- travel`` the joint may reach before the next command, not only at the sampled ``q``:
    ``|kp (target - q') - kd dq| <= tau`` for all those ``q'`` (kd dq at the measured speed). That needs
    ``kp * travel < tau``, so kp is lowered where it is not. Returns ``(q_target, kp, kd, (n_step, n_torque,
    n_limit))``; n_torque counts joints whose target or kp the torque limit moved."""
    # The per-period constants come precomputed from the limits when the torque limit and travel are the limits'
    # own (no derating, POLICY mode's travel); every branch below computes the same floats as the general path.
    derived = limits.derived
    own_torque = torque is None or torque is limits.torque
    if (
        own_torque
        and prev_target is not None
        and derived.tau_positive
        and (travel is None or (travel is limits.travel and derived.travel_positive))
    ):
        fast = _clip_targets_floats(limits, q_target, kp, kd, q, dq, prev_target, travel is not None)
        if fast is not None:
            return fast
    tau = derived.tau if own_torque else torque * (1 - TORQUE_MARGIN)
    d = 0.0 if travel is None else travel
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        speed = np.abs(dq)
        # |kd dq| <= tau; dq 0 -> no cap (also where a motor at its maximum temperature leaves tau 0: 0 / 0)
        cap = tau / speed if own_torque and derived.tau_positive else np.where(speed > 0, tau / speed, np.inf)
        kd = np.minimum(np.maximum(kd, 0.0), cap)
        kp = np.maximum(kp, 0.0)
        if travel is not None:
            # The travel alone moves the torque by kp * d: keep that below tau so some target stays feasible.
            own_travel = own_torque and travel is limits.travel
            kp_travel = np.minimum(kp, derived.kp_travel_cap if own_travel else tau * (1 - TORQUE_MARGIN) / d)
            torque_moved = kp_travel != kp
            if torque_moved.shape != np.shape(q):
                torque_moved = np.broadcast_to(torque_moved, np.shape(q))
            kp = kp_travel
        else:
            own_travel = False
            torque_moved = np.zeros(np.shape(q), dtype=bool)
        target = np.asarray(q_target, dtype=np.float64)  # never changed in place: each step below makes a new one

        n_step = 0
        if prev_target is not None:
            step = limits.max_target_step
            stepped = _clip(target, prev_target - step, prev_target + step)
            n_step = int(np.count_nonzero(stepped != target))
            target = stepped

        # Torque interval for the error at q: kp err - c in [-tau + kp d, tau - kp d], c = kd dq the damping part
        # (|c| <= tau and kp d < tau, so it is not empty; with d = 0, err = 0 is always inside). kp 0 leaves the
        # error free.
        c = kd * dq
        positive = kp > 0
        if np.count_nonzero(positive) == positive.size:  # POLICY and stand-up gains: the where()s would pick these
            e_lo = (c - tau) / kp + d
            e_hi = (c + tau) / kp - d
        else:
            safe_kp = np.where(positive, kp, 1.0)
            e_lo = np.where(positive, (c - tau) / safe_kp + d, -np.inf)
            e_hi = np.where(positive, (c + tau) / safe_kp - d, np.inf)
        if travel is None:  # without travel, rounding may not leave err = 0 outside
            e_lo, e_hi = np.minimum(e_lo, 0.0), np.maximum(e_hi, 0.0)
        elif not (own_travel and derived.travel_positive):
            still = np.asarray(d) == 0
            e_lo, e_hi = np.where(still, np.minimum(e_lo, 0.0), e_lo), np.where(still, np.maximum(e_hi, 0.0), e_hi)
        err = target - q
        err_ok = _clip(err, e_lo, e_hi)
        moved = err_ok != err
        if np.count_nonzero(moved):
            target = np.where(moved, q + err_ok, target)  # untouched targets stay bit-exact
            torque_moved = torque_moved | moved

        limited = _clip(target, limits.q_lower, limits.q_upper)
        n_limit = int(np.count_nonzero(limited != target))
        target = limited

        # Where the soft limits pulled the target outside the torque interval (the joint is far past a limit),
        # lower kp: the worst torque over q +- d is |kp err - c| + kp d.
        if n_limit:
            err = target - q
            over = ~(np.abs(kp * err - c) + kp * d <= tau)
            if over.any():
                s = np.sign(err)
                kp_max = (tau + s * c) / (np.abs(err) + d)
                # Travel toward the target lowers the torque's magnitude past zero: bound that side as well.
                kp_back = np.where(np.abs(err) < d, (tau - s * c) / (d - np.abs(err)), np.inf)
                kp_max = np.minimum(kp_max, kp_back)
                kp = np.where(over, _clip(kp_max * (1 - TORQUE_MARGIN), 0.0, kp), kp)
                kp = np.where(np.abs(kp * err - c) + kp * d <= tau, kp, 0.0)
                torque_moved = torque_moved | over
    return target, kp, kd, (n_step, int(np.count_nonzero(torque_moved)), n_limit)


class _Tie(Exception):
    """Two operands of a min/max that compare equal without being the same float (+0.0 and -0.0), or a NaN: which
    one numpy's minimum/maximum returns is its own business, so the float path hands the call to the array path."""


def _fclip(x: float, lo: float, hi: float) -> float:
    """``np.minimum(np.maximum(x, lo), hi)`` of Python floats where its answer is unambiguous (raises
    `_Tie` otherwise). Callers test ``lo < x < hi`` first: the usual case, where the answer is ``x``."""
    m = x if x > lo else lo if lo > x else x if x == lo and x != 0.0 else _tie()
    return m if m < hi else hi if hi < m else m if m == hi and m != 0.0 else _tie()


def _tie() -> float:
    raise _Tie


def _is_joint_vector(x: object) -> bool:
    return _is_vector(x, NUM_JOINTS)


def _clip_targets_floats(
    limits: GuardLimits,
    q_target: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    q: np.ndarray,
    dq: np.ndarray,
    prev_target: np.ndarray,
    with_travel: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int, int]] | None:
    """`clip_targets`' usual period (the limits' own torque and travel, a previous target, every kp > 0,
    no joint past a soft limit) on Python floats, joint by joint: the same IEEE operations in the same order as
    the array path, without the per-call cost of some thirty numpy calls on twelve numbers. None where the period
    is not the usual one (kp 0, a soft limit reached, a +-0 or NaN tie): the array path then computes it. A
    property test checks the two paths against each other."""
    arrays = (q_target, kp, kd, q, dq, prev_target)
    if not all(_is_joint_vector(a) for a in arrays):
        return None
    return _clip_joints(limits.derived.floats, *(a.tolist() for a in arrays), with_travel=with_travel)


def _clip_joints(
    floats: dict[str, list[float]],
    targets: list[float],
    kps: list[float],
    kds: list[float],
    qs: list[float],
    dqs: list[float],
    prevs: list[float],
    with_travel: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int, int]] | None:
    """`_clip_targets_floats` on the twelve joints' values as Python floats (``floats``: `_Derived.floats`)."""
    tau_l, cap_l = floats["tau"], floats["kp_travel_cap"]
    travel_l = floats["travel"] if with_travel else None
    step_l, lo_l, hi_l = floats["max_target_step"], floats["q_lower"], floats["q_upper"]
    out_t, out_kp, out_kd = [], [], []
    n_step = n_torque = 0
    # Each min/max as its usual case first (strictly inside: the value itself), _fclip for the rest.
    try:
        for i, (t, kp_i, kd_i, q_i, dq_i, p) in enumerate(zip(targets, kps, kds, qs, dqs, prevs)):
            tau = tau_l[i]
            speed = abs(dq_i)
            cap = tau / speed if speed > 0.0 else math.inf  # tau > 0: the array path's tau / 0 is +inf
            if not 0.0 < kd_i < cap:
                kd_i = _fclip(kd_i, 0.0, cap)
            if not kp_i > 0.0:  # kp 0 (or below, which the array path raises to 0): the where() path
                return None
            torque_moved = False
            if travel_l is not None:
                if kp_i > cap_l[i]:  # (equal: the same float, nothing moved)
                    kp_i, torque_moved = cap_l[i], True
                d = travel_l[i]
            else:
                d = 0.0
            lo, hi = p - step_l[i], p + step_l[i]
            if not lo < t < hi:
                stepped = _fclip(t, lo, hi)
                if stepped != t:
                    n_step += 1
                    t = stepped
            c = kd_i * dq_i
            e_lo = (c - tau) / kp_i + d
            e_hi = (c + tau) / kp_i - d
            if travel_l is None:  # np.minimum(e_lo, 0.0), np.maximum(e_hi, 0.0)
                e_lo = 0.0 if e_lo > 0.0 else e_lo if e_lo < 0.0 else _tie()
                e_hi = 0.0 if e_hi < 0.0 else e_hi if e_hi > 0.0 else _tie()
            err = t - q_i
            if not e_lo < err < e_hi:
                err_ok = _fclip(err, e_lo, e_hi)
                if err_ok != err:
                    t = q_i + err_ok
                    torque_moved = True
            if not lo_l[i] < t < hi_l[i] and _fclip(t, lo_l[i], hi_l[i]) != t:
                return None  # a soft limit moved the target: kp may need lowering (the array path)
            n_torque += torque_moved
            out_t.append(t)
            out_kp.append(kp_i)
            out_kd.append(kd_i)
    except (_Tie, ZeroDivisionError):
        return None
    return np.array(out_t), np.array(out_kp), np.array(out_kd), (n_step, n_torque, 0)


def guard(
    limits: GuardLimits,
    state: RobotState,
    now: float,
    q_target: np.ndarray,
    kp: np.ndarray | float,
    kd: np.ndarray | float,
    prev_target: np.ndarray | None = None,
    depth: DepthStatus | None = None,
    dry_run: bool = False,
    overspeed: np.ndarray | None = None,
    over_travel: bool = False,
) -> GuardResult:
    """Turn a requested PD target into a command that is safe to send (see the module docstring).

    ``prev_target`` is the target sent in the previous period (None after damping: the step limit then applies
    around the measured position). ``dry_run`` checks everything and returns damping with the check's reason.
    ``overspeed``: `overspeed_counts` for this state (None: judge this sample alone).
    ``over_travel``: the torque limit must hold over the joint travel of one period at the speed limit (POLICY
    mode: the policy's targets are fast), when ``limits.travel_check`` (the card says training applied it). The
    stand-up keeps the check at the sampled state: its spline is slow by construction, and the travel check would
    cap its kp 100 on the hips at tau / (velocity * period) = 46.
    """
    with_travel = over_travel and limits.travel_check
    if not dry_run:
        usual = _usual_period(limits, state, now, q_target, kp, kd, prev_target, depth, overspeed, with_travel)
        if usual is not None:
            return usual
    fault, reason, depth_fallback = check_faults(limits, state, now, depth, overspeed)
    kp_arr, kd_arr = _per_joint(kp), _per_joint(kd)
    q_req = np.asarray(q_target, dtype=np.float64)
    if fault is None and not (
        q_req.shape == (NUM_JOINTS,)
        and _all_finite(q_req, kp_arr, kd_arr, *(() if prev_target is None else (np.ravel(prev_target),)))
    ):
        fault, reason = Fault.NONFINITE_REQUEST, "requested target or gains contain NaN or inf"
    if fault is not None:
        return GuardResult(damping_command(limits, state, now), fault, reason, damping=True)

    prev = state.q if prev_target is None else prev_target
    prev = _clip(prev, limits.q_lower, limits.q_upper)
    target, kp_out, kd_out, (n_step, n_torque, n_limit) = clip_targets(
        limits, q_req, kp_arr, kd_arr, state.q, state.dq, prev, derated_torque(limits, state.temperature),
        limits.travel if with_travel else None,
    )
    if dry_run:
        return GuardResult(
            damping_command(limits, state, now),
            None,
            "dry run: damping only",
            damping=True,
            clipped_limit=n_limit,
            clipped_step=n_step,
            clipped_torque=n_torque,
            depth_fallback=depth_fallback,
        )
    cmd = JointCommand(stamp=now, q=target, kp=kp_out, kd=kd_out)
    return GuardResult(cmd, None, reason, False, n_limit, n_step, n_torque, depth_fallback)


def _usual_period(
    limits: GuardLimits,
    state: RobotState,
    now: float,
    q_target: np.ndarray,
    kp: np.ndarray | float,
    kd: np.ndarray | float,
    prev_target: np.ndarray | None,
    depth: DepthStatus | None,
    overspeed: np.ndarray | None,
    with_travel: bool,
) -> GuardResult | None:
    """`guard` on the usual period, in one pass on Python floats: a finite, fresh state inside every limit (attitude,
    body rate, each joint's speed under both its speed limits, its position inside its range, its motor below the
    derating temperature), the caller's over-speed counts `NO_OVERSPEED` or None, finite float64 (12,) targets,
    gains and previous target, no depth fault. There `check_faults` finds no fault and `derated_torque` leaves the
    torque as it is, by the same comparisons on the same floats, and the clip is `_clip_joints`, the float path
    `clip_targets` takes: the result is the general code's. None for any other period (the general code then
    judges it). Why: some forty numpy calls on twelve values each cost more than the work, most of all right
    after the policy's inference has taken the caches. A property test checks this path against the general one."""
    derived = limits.derived
    if not derived.usual or prev_target is None or (overspeed is not None and overspeed is not NO_OVERSPEED):
        return None
    imu = state.imu
    joints = (state.dq, state.q, q_target, kp, kd, prev_target, state.temperature)
    if not (_is_vector(imu.gyro, 3) and _is_vector(imu.rpy, 3) and all(_is_joint_vector(a) for a in joints)):
        return None
    values = np.concatenate((imu.gyro, imu.rpy, *joints)).tolist()
    n = NUM_JOINTS
    # Everything but the temperatures finite (a sum of finite values that overflows goes to the general code too).
    if not (math.isfinite(state.stamp) and math.isfinite(sum(values[: 6 + 6 * n]))):
        return None
    if now - state.stamp >= limits.state_max_age_s - 1e-9:
        return None
    g0, g1, g2, roll, pitch = values[:5]
    rate = limits.max_angular_rate
    if abs(roll) > limits.max_roll or abs(pitch) > limits.max_pitch or max(abs(g0), abs(g1), abs(g2)) > rate:
        return None
    dq, q = values[6 : 6 + n], values[6 + n : 6 + 2 * n]
    f, hot = derived.floats, derived.temp_screen
    speed, lower, upper, q_lo, q_hi = f["speed"], f["range_lower"], f["range_upper"], f["q_lower"], f["q_upper"]
    prev = values[6 + 5 * n : 6 + 6 * n]
    try:
        for i, temperature in enumerate(values[6 + 6 * n :]):
            if not (abs(dq[i]) <= speed[i] and lower[i] <= q[i] <= upper[i]) or temperature > hot:
                return None  # NaN temperature compares False: a missing sensor, as derated_torque and check_faults
            if not q_lo[i] < prev[i] < q_hi[i]:
                prev[i] = _fclip(prev[i], q_lo[i], q_hi[i])  # guard's clip of the previous target into the limits
    except _Tie:
        return None
    fault, reason, depth_fallback = depth_check(depth)
    if fault is not None:
        return None
    clipped = _clip_joints(f, values[6 + 2 * n : 6 + 3 * n], values[6 + 3 * n : 6 + 4 * n],
                           values[6 + 4 * n : 6 + 5 * n], q, dq, prev, with_travel)  # fmt: skip
    if clipped is None:
        return None
    target, kp_out, kd_out, (n_step, n_torque, n_limit) = clipped
    cmd = JointCommand(stamp=now, q=target, kp=kp_out, kd=kd_out)
    return GuardResult(cmd, None, reason, False, n_limit, n_step, n_torque, depth_fallback)


def _is_vector(x: object, size: int) -> bool:
    return isinstance(x, np.ndarray) and x.dtype == np.float64 and x.shape == (size,)


def not_following(
    cmd: JointCommand, state: RobotState, torque: np.ndarray, min_torque: float, deviation: float
) -> tuple[bool, str]:
    """Whether ``state`` shows the robot ignoring ``cmd`` (the command in force while the state was measured).

    The drive's torque for ``cmd`` at the measured state, ``kp (q_t - q) - kd dq`` clipped to ``torque``, is what
    the joint should report. Joints where its magnitude exceeds ``min_torque`` Nm are loaded; a loaded joint whose
    measured ``tau`` is further than ``deviation`` times that magnitude from it is not following (a limp robot
    reports only its own damping, ``-kd dq``). The robot is not following when at least two joints are loaded
    and half of them do not follow (one noisy torque reading is not enough). Non-finite readings count as
    following (the non-finite state fault covers them). Returns ``(not_following, reason)``.
    """
    counts = _following_floats(cmd, state, torque, min_torque, deviation)
    if counts is None:
        with np.errstate(all="ignore"):
            expected = _clip(pd_torque(cmd, state.q, state.dq), -torque, torque)
            magnitude = np.abs(expected)
            loaded = magnitude > min_torque
            off = loaded & (np.abs(state.tau - expected) > deviation * magnitude)
        counts = int(np.count_nonzero(loaded)), int(np.count_nonzero(off))
    n_loaded, n_off = counts
    if n_loaded >= 2 and 2 * n_off >= n_loaded:
        return True, f"robot not following: {n_off} of {n_loaded} loaded joints report a torque more than " \
                     f"{deviation:.0%} off the commanded"  # fmt: skip
    return False, "ok"


def _following_floats(
    cmd: JointCommand, state: RobotState, torque: np.ndarray, min_torque: float, deviation: float
) -> tuple[int, int] | None:
    """`not_following`'s counts ``(loaded, off)`` on Python floats, joint by joint: the same IEEE operations in
    the same order as its array code (which runs every period of a walking robot: a dozen numpy calls on twelve
    values cost more than the work). None unless every array is float64 (12,) and the torque limits finite (the
    array code then counts); a property test checks the two against each other."""
    arrays = (cmd.kp, cmd.q, state.q, cmd.kd, cmd.dq, state.dq, cmd.tau_ff, state.tau, torque)
    if not all(_is_joint_vector(a) for a in arrays):
        return None
    values = np.concatenate(arrays).tolist()
    n = NUM_JOINTS
    limit = values[8 * n :]
    if not math.isfinite(sum(limit)):
        return None
    loaded = off = 0
    for kp, q_t, q, kd, dq_t, dq, tau_ff, tau, t in zip(*(values[k * n : (k + 1) * n] for k in range(9))):
        e = kp * (q_t - q) + kd * (dq_t - dq) + tau_ff  # pd_torque's order
        if e != e:
            continue  # NaN: the clip keeps it, and NaN is never loaded
        e = e if e > -t else -t
        e = e if e < t else t
        magnitude = abs(e)
        if magnitude > min_torque:
            loaded += 1
            if abs(tau - e) > deviation * magnitude:
                off += 1
    return loaded, off


def not_at_rest(dq: np.ndarray, rest_speed: float, names: tuple[str, ...] | list[str]) -> str | None:
    """None when every joint speed in ``dq`` (rad/s) is finite and at most ``rest_speed``; otherwise which joint
    moves and how fast (the stand-up's round-trip probe must start from rest: a settling robot answers it alone)."""
    with np.errstate(all="ignore"):
        fast = ~(np.abs(dq) <= rest_speed)
    if not fast.any():
        return None
    i = int(np.argmax(fast))
    return f"robot not at rest: joint {names[i]} moves at {float(dq[i]):.2f} rad/s (limit {rest_speed:g})"


def probe_answered(
    state: RobotState, start_q: np.ndarray, target: np.ndarray, tau_before: np.ndarray, expected_tau: np.ndarray
) -> bool:
    """Whether ``state`` answers a step from ``start_q`` to ``target``: on at least half the joints, the joint
    moved half the step toward the target, or its measured torque changed by half of ``expected_tau``
    (``kp`` times the step; a joint held by the ground answers with torque, a free one with motion)."""
    with np.errstate(all="ignore"):
        step = target - start_q
        moved = (state.q - start_q) * np.sign(step) >= 0.5 * np.abs(step)
        pushed = np.abs(state.tau - tau_before) >= 0.5 * np.abs(expected_tau)
        answered = (moved | pushed) & (np.abs(step) > 0)
    return 2 * int(np.count_nonzero(answered)) >= int(np.count_nonzero(np.abs(step) > 0)) > 0


def pd_torque(cmd: JointCommand, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """The drive's torque for ``cmd`` at measured ``q``, ``dq``: kp (q_t - q) + kd (dq_t - dq) + tau_ff (Nm)."""
    return cmd.kp * (cmd.q - q) + cmd.kd * (cmd.dq - dq) + cmd.tau_ff


def command_within_limits(cmd: JointCommand, limits: GuardLimits, atol: float = 1e-6) -> str | None:
    """None when ``cmd`` is finite, has non-negative gains, no feed-forward torque and every target inside the
    soft limits (``atol`` slack for float32 on the wire); otherwise what is wrong (for checks on the receiver)."""
    arrays = (cmd.q, cmd.dq, cmd.tau_ff, cmd.kp, cmd.kd)
    if not all(np.all(np.isfinite(a)) for a in arrays):
        return "non-finite value"
    if np.any(cmd.kp < 0) or np.any(cmd.kd < 0):
        return "negative gain"
    if np.any(cmd.tau_ff != 0) or np.any(cmd.dq != 0):
        return "non-zero feed-forward torque or velocity target"
    if np.any(cmd.q < limits.q_lower - atol) or np.any(cmd.q > limits.q_upper + atol):
        i = int(np.argmax((cmd.q < limits.q_lower - atol) | (cmd.q > limits.q_upper + atol)))
        return f"joint {i} target {cmd.q[i]:.4f} outside [{limits.q_lower[i]:.3f}, {limits.q_upper[i]:.3f}]"
    return None


class SafetyLatch:
    """Keeps a fault until an operator reset. ``update(result)`` returns the fault in force (the first one seen
    since the last reset) or None."""

    def __init__(self) -> None:
        self.fault: Fault | None = None
        self.reason = ""

    def trip(self, fault: Fault, reason: str) -> None:
        if self.fault is None:
            self.fault, self.reason = fault, reason

    def update(self, result: GuardResult) -> Fault | None:
        if result.fault is not None:
            self.trip(result.fault, result.reason)
        return self.fault

    @property
    def latched(self) -> bool:
        return self.fault is not None

    def reset(self) -> None:
        self.fault, self.reason = None, ""
