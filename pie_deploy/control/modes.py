"""The run's vocabulary: the controller's modes and their transitions, the stand-up trajectory, and the record each
control period emits (what observers, the recorder and the trial monitor read).

Arrays are SDK joint order, SI units, radians unless a field says otherwise; stamps are seconds on the
controller's clock.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from hal import geometry
from hal.types import DepthFrame, JointCommand, RobotState
from pie_deploy.config.profile import RobotProfile
from pie_deploy.control.loop import TimingSummary
from pie_deploy.control.safety import Fault, GuardResult, not_following, probe_answered


class Mode(StrEnum):
    CONNECT = "CONNECT"
    WAIT_STATE = "WAIT_STATE"
    STAND_UP = "STAND_UP"
    POLICY = "POLICY"
    DAMP = "DAMP"
    RELEASE = "RELEASE"


@dataclass(frozen=True)
class Transition:
    stamp: float
    previous: Mode
    mode: Mode
    reason: str


@dataclass(frozen=True)
class SafetyEvent:
    """What the guard did in one period: ``kind`` a fault name, ``clipped`` or ``depth_hold``."""

    kind: str
    detail: str


@dataclass
class PeriodTimings:
    """Wall-clock seconds spent in each part of one period (``time.perf_counter``)."""

    read_s: float = 0.0
    depth_s: float = 0.0
    observation_s: float = 0.0
    policy_s: float = 0.0
    guard_s: float = 0.0
    send_s: float = 0.0
    period_error_s: float = 0.0  # wake-up minus deadline on the loop clock

    @property
    def compute_s(self) -> float:
        return self.read_s + self.depth_s + self.observation_s + self.policy_s + self.guard_s + self.send_s


@dataclass
class StepRecord:
    """Everything about one control period (SDK order unless said otherwise). Arrays are copies: keep them."""

    stamp: float  # the period's deadline on the controller clock (s)
    index: int  # period number since connect
    mode: Mode
    mode_reason: str  # why the controller is in this mode
    state: RobotState
    command: JointCommand  # what was sent
    safety: GuardResult
    safety_events: list[SafetyEvent]
    timings: PeriodTimings
    velocity_command: np.ndarray | None = None  # vx, vy, wz given to the policy (clipped to the card's ranges)
    observation: np.ndarray | None = None  # o_t, float32
    action: np.ndarray | None = None  # raw network output, policy order
    estimates: dict[str, np.ndarray] | None = None
    latency_s: float = math.nan  # policy inference wall time
    step: int = 0  # policy steps since the policy phase began
    depth_frame: DepthFrame | None = None  # the camera frame, only in the period it first appeared
    depth_input: np.ndarray | None = None  # network depth input (1, H2, H, W) float32
    depth_changed: bool = False
    depth_age_s: float | None = None
    ground_truth: Any = None
    #: Every mode change during this period, in order (``mode`` is where the period ended up).
    transitions: list[Transition] = field(default_factory=list)


@dataclass(frozen=True)
class RunSummary:
    periods: int
    policy_steps: int
    final_mode: Mode
    transitions: tuple[Transition, ...]
    timing: TimingSummary
    fault: Fault | None  # the fault latched when the run ended
    fault_reason: str
    #: Every loss of control during the run (reasons), even one recovered from: each makes the run a failure.
    control_losses: tuple[str, ...] = ()
    #: The command -> state round trip measured at the stand-up (s), None when not measured.
    round_trip_s: float | None = None

    @property
    def failure(self) -> str | None:
        """Why this run failed, in one line (a fault in force at the end or any loss of control), else None."""
        if self.fault is not None:
            return f"fault: {self.fault.value}: {self.fault_reason}"
        if self.control_losses:
            return f"lost control: {self.control_losses[0]}"
        return None


Observer = Callable[[StepRecord], None]


def crouch_pose(profile: RobotProfile) -> np.ndarray:
    """The stand-up's crouch (SDK order, rad): leg IK for the profile's ``stand.crouch_height``."""
    return geometry.crouch_pose(profile.stand.crouch_height)


def _smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


class StandUpSpline:
    """start -> crouch over ``t1`` s, then crouch -> stand over ``t2`` s (cubic ease, zero speed at the ends)."""

    def __init__(self, start: np.ndarray, crouch: np.ndarray, stand: np.ndarray, t1: float, t2: float) -> None:
        self.start, self.crouch, self.stand = start.copy(), crouch.copy(), stand.copy()
        self.t1, self.t2 = max(t1, 1e-6), max(t2, 1e-6)
        self._out = np.zeros_like(start)

    @property
    def duration_s(self) -> float:
        return self.t1 + self.t2

    def __call__(self, t: float) -> np.ndarray:
        if t < self.t1:
            a, b, x = self.start, self.crouch, _smoothstep(t / self.t1)
        else:
            a, b, x = self.crouch, self.stand, _smoothstep((t - self.t1) / self.t2)
        np.multiply(b - a, x, out=self._out)
        self._out += a
        return self._out


class RoundTripProbe:
    """The stand-up's first move, which also measures the command -> state round trip.

    A step of ``step`` rad from the measured pose toward the crouch (every joint, inside the soft limits) at the
    stand gains; the round trip is the time from the period the step was sent to the period that first reads a
    state answering it (:func:`~pie_deploy.control.safety.probe_answered`: torque or motion), so it is measured
    at the control period's resolution, from above. A one-way delay alone cannot be told from a clock offset; this
    can. :attr:`round_trip_s` is None until answered.
    """

    def __init__(
        self,
        state: RobotState,
        crouch: np.ndarray,
        q_lower: np.ndarray,
        q_upper: np.ndarray,
        step: float,
        kp: float,
        timeout_s: float,
    ) -> None:
        self.start_q = np.clip(state.q, q_lower, q_upper)
        direction = np.where(crouch >= self.start_q, 1.0, -1.0)
        self.target = np.clip(self.start_q + step * direction, q_lower, q_upper)
        self.expected_tau = kp * (self.target - self.start_q)
        self.tau_before = state.tau.copy()
        self.timeout_s = timeout_s
        self.t_sent: float | None = None
        self.round_trip_s: float | None = None

    def sent(self, now: float) -> None:
        """The step goes out in the period at ``now`` (the first call counts)."""
        if self.t_sent is None:
            self.t_sent = now

    def update(self, state: RobotState, now: float) -> bool:
        """Look at the state read at ``now``; True once the step has been answered (:attr:`round_trip_s` set)."""
        if (
            self.round_trip_s is None
            and self.t_sent is not None
            and probe_answered(state, self.start_q, self.target, self.tau_before, self.expected_tau)
        ):
            self.round_trip_s = max(0.0, now - self.t_sent)
        return self.round_trip_s is not None

    def timed_out(self, now: float) -> bool:
        return self.round_trip_s is None and self.t_sent is not None and now - self.t_sent > self.timeout_s


class LinkSupervisor:
    """Watches, every period, that the robot is still under this program's control and the link still timely.

    * the bus's own report (:meth:`hal.base.JointBus.control_lost`: its state stream or its sender paused longer
      than the robot's command timeout);
    * the robot not following: :func:`~pie_deploy.control.safety.not_following` for the command in force
      (``not_following_periods`` periods in a row, only while that command had kp > 0);
    * the state's one-way delay: receive stamp minus the robot's tick (ms), above its minimum so far. A clock
      offset is constant and cancels; a rise beyond ``max_latency_increase_s`` is a slower link. (Devices without
      a tick report 0 and are skipped; a clock drift of d ppm adds d * run length, 3 ms per minute at 50 ppm.)

    :meth:`check` returns ``(fault, reason)`` or ``(None, "")``; the controller latches and damps.
    """

    #: A jump of the delay estimate this large (s) is the robot's tick wrapping or restarting, not latency.
    TICK_RESET_S = 3600.0

    def __init__(self, safety: Any, torque: np.ndarray) -> None:
        self.safety = safety
        self.torque = torque
        self.min_delay_s = math.inf
        self.delay_increase_s = 0.0
        self._last_tick = 0
        self._limp_periods = 0

    def check(
        self, lost: str | None, state: RobotState, in_force: JointCommand | None, watch_delay: bool
    ) -> tuple[Fault | None, str]:
        if lost is not None:
            return Fault.CONTROL_LOST, f"lost control: {lost}"
        if state.tick and state.tick != self._last_tick:
            self._last_tick = state.tick
            delay = state.stamp - state.tick * 1e-3
            if abs(delay - self.min_delay_s) > self.TICK_RESET_S:
                self.min_delay_s = delay
            self.min_delay_s = min(self.min_delay_s, delay)
            self.delay_increase_s = delay - self.min_delay_s
            if watch_delay and self.delay_increase_s > self.safety.max_latency_increase_s:
                return Fault.LATENCY, (
                    f"state delay rose {self.delay_increase_s * 1e3:.0f} ms "
                    f"(limit {self.safety.max_latency_increase_s * 1e3:.0f} ms)"
                )
        if in_force is not None and np.any(in_force.kp > 0):
            limp, why = not_following(
                in_force, state, self.torque, self.safety.follow_min_torque_nm, self.safety.follow_torque_ratio
            )
            self._limp_periods = self._limp_periods + 1 if limp else 0
            if self._limp_periods >= self.safety.not_following_periods:
                self._limp_periods = 0
                return Fault.CONTROL_LOST, f"lost control: {why}"
        else:
            self._limp_periods = 0
        return None, ""
