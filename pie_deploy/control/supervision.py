"""Supervision of the link while the robot is under this program's control (see `LinkSupervisor`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hal.types import JointCommand, RobotState
from pie_deploy.control.safety import Fault, not_following


class LinkSupervisor:
    """Watches, every period, that the robot is still under this program's control and the link still timely.

    * the bus's own report (`hal.base.JointBus.control_lost`: its state stream or its sender paused longer
      than the robot's command timeout);
    * the robot not following: `not_following` for the command in force
      (``not_following_periods`` periods in a row, only while that command had kp > 0);
    * the state's one-way delay: receive stamp minus the robot's tick (ms), above its minimum so far. A clock
      offset is constant and cancels; a rise beyond ``max_latency_increase_s`` is a slower link. (Devices without
      a tick report 0 and are skipped; a clock drift of d ppm adds d * run length, 3 ms per minute at 50 ppm.)

    `check` returns ``(fault, reason)`` or ``(None, "")``; the controller latches and damps.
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
        # count_nonzero is one C call; ndarray.any goes through numpy's Python-level _methods wrapper
        if in_force is not None and np.count_nonzero(in_force.kp > 0):
            limp, why = not_following(
                in_force, state, self.torque, self.safety.follow_min_torque_nm, self.safety.follow_torque_deviation
            )
            self._limp_periods = self._limp_periods + 1 if limp else 0
            if self._limp_periods >= self.safety.not_following_periods:
                self._limp_periods = 0
                return Fault.CONTROL_LOST, f"lost control: {why}"
        else:
            self._limp_periods = 0
        return None, ""
