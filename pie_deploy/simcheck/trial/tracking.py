"""Tracking and intervention figures of one trial, accumulated per control period during the policy's phases.

How well the policy tracks its command, where the robot goes without being told, and how often something other
than the policy decided the joint targets:

* ``v{x,y}_err_mean`` / ``_p95`` (m/s) and ``wz_err_mean`` / ``_p95`` (rad/s): |true body velocity - command| per
  axis, mean and 95th percentile over the periods;
* ``yaw_drift_rad_s``: heading change not commanded, per second (true yaw change minus the integral of the
  commanded yaw rate, over the time; signed, positive = left);
* ``mean_base_height_m``: base height above the terrain below it, mean;
* ``foot_slip_m``: horizontal distance the feet moved while on the ground (clearance at most
  `CONTACT_CLEARANCE_M` at both ends of a period), summed over the four feet;
* ``guard_step_share``, ``guard_soft_limit_share``, ``guard_torque_share``, ``guard_any_share``: share of periods in
  which the safety guard changed the policy's targets by the per-period step limit, the soft joint limits, the
  torque-feasibility clip, or any of them;
* ``torque_saturation_share``: share of joint-periods with the drive's torque at its limit (within
  `SATURATION_FRACTION`).

Pure bookkeeping over numbers handed in (no simulator here), so each rule is testable on its own.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

#: A foot counts as on the ground when its clearance is at most this (m).
CONTACT_CLEARANCE_M = 0.005
#: A joint counts as torque-saturated at this fraction of its limit or more.
SATURATION_FRACTION = 0.99
#: The figures, in the order tables show them, with their units.
FIGURES: dict[str, str] = {
    "vx_err_mean": "m/s",
    "vx_err_p95": "m/s",
    "vy_err_mean": "m/s",
    "vy_err_p95": "m/s",
    "wz_err_mean": "rad/s",
    "wz_err_p95": "rad/s",
    "yaw_drift_rad_s": "rad/s",
    "mean_base_height_m": "m",
    "foot_slip_m": "m",
    "guard_step_share": "",
    "guard_soft_limit_share": "",
    "guard_torque_share": "",
    "guard_any_share": "",
    "torque_saturation_share": "",
}
#: The figures in the terminal's per-trial tables (name -> column header); every figure is in the JSON and reports.
COLUMNS: dict[str, str] = {
    "vx_err_mean": "|vx err|",
    "wz_err_mean": "|wz err|",
    "yaw_drift_rad_s": "yaw drift",
    "mean_base_height_m": "height (m)",
    "foot_slip_m": "slip (m)",
    "guard_any_share": "guard",
    "torque_saturation_share": "tau sat",
}


@dataclass
class TrackingStats:
    """Per-period accumulator; `figures` gives the trial's figures (NaN where no period counted)."""

    errors: list[tuple[float, float, float]] = field(default_factory=list)
    heights: list[float] = field(default_factory=list)
    periods: int = 0
    step: int = 0
    soft_limit: int = 0
    torque: int = 0
    any_clip: int = 0
    joint_periods: int = 0
    saturated: int = 0
    slip_m: float = 0.0
    time_s: float = 0.0
    yaw_change: float = 0.0
    commanded_yaw: float = 0.0
    _feet: np.ndarray | None = None
    _grounded: np.ndarray | None = None
    _yaw: float | None = None
    _tau_limit: np.ndarray | None = None
    _saturation: np.ndarray | None = None
    #: Per period since the last `_settle`: (tau, saturation threshold), foot positions, foot clearances.
    _kept_tau: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    _kept_feet: list[np.ndarray] = field(default_factory=list)
    _kept_clearance: list[np.ndarray] = field(default_factory=list)

    def add(
        self,
        *,
        dt: float,
        command: Sequence[float],
        lin_vel_body: Sequence[float],
        yaw_rate: float,
        yaw: float,
        base_height: float,
        foot_pos: np.ndarray,
        foot_clearance: np.ndarray,
        clipped: tuple[int, int, int],
        tau: np.ndarray,
        tau_limit: np.ndarray,
    ) -> None:
        """One period: the command (vx, vy, wz) in force, the truth after it (body velocity m/s, yaw rate rad/s,
        yaw rad, base height m, foot positions (4, 3) m and clearances (4,) m, torques and limits (12,) N m) and
        the guard's counts of joints moved by (step limit, soft limit, torque clip). The arrays are kept, not
        copied, until `figures` (their arithmetic is done many periods at once): hand in arrays nothing
        overwrites later."""
        self.periods += 1
        self.errors.append(
            (abs(lin_vel_body[0] - command[0]), abs(lin_vel_body[1] - command[1]), abs(yaw_rate - command[2]))
        )
        self.heights.append(base_height)
        n_step, n_limit, n_torque = clipped
        self.step += n_step > 0
        self.soft_limit += n_limit > 0
        self.torque += n_torque > 0
        self.any_clip += (n_step + n_limit + n_torque) > 0
        self.joint_periods += len(tau)
        if tau_limit is not self._tau_limit:  # the same limits every period of a trial: their threshold once
            self._tau_limit, self._saturation = tau_limit, SATURATION_FRACTION * tau_limit
        self._kept_tau.append((tau, self._saturation))  # type: ignore[arg-type]
        self._kept_feet.append(foot_pos)
        self._kept_clearance.append(foot_clearance)
        if self._yaw is not None:
            self.yaw_change += math.remainder(yaw - self._yaw, 2 * math.pi)  # unwrapped, period by period
            self.commanded_yaw += command[2] * dt
            self.time_s += dt
        self._yaw = yaw

    def _settle(self) -> None:
        """The kept periods' torque saturation and foot slip, added. Element by element the arithmetic of one
        period at a time, and each period's slip summed over its feet on its own, in order, so the figures are the
        same to the bit as if every period had been added as it came."""
        if self._kept_tau:
            tau = np.array([t for t, _ in self._kept_tau])
            threshold = np.array([limit for _, limit in self._kept_tau])
            self.saturated += int(np.count_nonzero(np.abs(tau) >= threshold))
            self._kept_tau.clear()
        if not self._kept_feet:
            return
        feet = np.array(self._kept_feet)  # (periods, 4, 3)
        grounded = np.array(self._kept_clearance) <= CONTACT_CLEARANCE_M  # (periods, 4)
        self._kept_feet.clear()
        self._kept_clearance.clear()
        if self._feet is not None and self._grounded is not None:  # the last period before these
            feet = np.concatenate([self._feet[None], feet])
            grounded = np.concatenate([self._grounded[None], grounded])
        self._feet, self._grounded = feet[-1], grounded[-1]
        both = grounded[1:] & grounded[:-1]  # on the ground at both ends of the period
        moving = np.flatnonzero(both.any(axis=1)).tolist()  # a period with no such foot adds nothing
        if not moving:
            return
        step = (feet[1:] - feet[:-1])[..., :2]
        # np.linalg.norm(axis=-1) is sqrt(add.reduce(x * x, axis=-1)) for real x: the same, without its checks
        distance = np.sqrt(np.add.reduce(step * step, axis=-1))  # (periods - 1, 4)
        slip = self.slip_m
        for i in moving:
            slip += float(distance[i][both[i]].sum())
        self.slip_m = slip

    def figures(self) -> dict[str, float]:
        self._settle()
        nan = float("nan")
        out = dict.fromkeys(FIGURES, nan)
        if not self.periods:
            return out
        err = np.asarray(self.errors)
        for i, axis in enumerate(("vx", "vy", "wz")):
            out[f"{axis}_err_mean"] = round(float(err[:, i].mean()), 6)
            out[f"{axis}_err_p95"] = round(float(np.percentile(err[:, i], 95)), 6)
        if self.time_s > 0:
            out["yaw_drift_rad_s"] = round((self.yaw_change - self.commanded_yaw) / self.time_s, 6)
        out["mean_base_height_m"] = round(float(np.mean(self.heights)), 6)
        out["foot_slip_m"] = round(self.slip_m, 6)
        n = self.periods
        out["guard_step_share"] = round(self.step / n, 6)
        out["guard_soft_limit_share"] = round(self.soft_limit / n, 6)
        out["guard_torque_share"] = round(self.torque / n, 6)
        out["guard_any_share"] = round(self.any_clip / n, 6)
        out["torque_saturation_share"] = round(self.saturated / max(self.joint_periods, 1), 6)
        return out
