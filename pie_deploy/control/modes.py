"""The run's vocabulary: the controller's modes and their transitions, and the record each control period emits
(what observers, the recorder and the trial monitor read), and the run's summary.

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

from hal.types import DepthFrame, JointCommand, RobotState
from pie_deploy.control.loop import TimingSummary
from pie_deploy.control.safety import Fault, GuardResult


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
    #: after the send: the depth features of the stack the next frame will present, computed ahead (a period
    #: after a frame was taken; 0 in the others)
    prefetch_s: float = 0.0
    period_error_s: float = 0.0  # wake-up minus deadline on the loop clock

    @property
    def compute_s(self) -> float:
        return (self.read_s + self.depth_s + self.observation_s + self.policy_s + self.guard_s + self.send_s
                + self.prefetch_s)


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
    #: Hiccups before the stand-up (state gaps, stalls of our sender while only damping was sent): warnings.
    warnings: tuple[str, ...] = ()

    @property
    def failure(self) -> str | None:
        """Why this run failed, in one line (a fault in force at the end or any loss of control), else None."""
        if self.fault is not None:
            return f"fault: {self.fault.value}: {self.fault_reason}"
        if self.control_losses:
            return f"lost control: {self.control_losses[0]}"
        return None


Observer = Callable[[StepRecord], None]
