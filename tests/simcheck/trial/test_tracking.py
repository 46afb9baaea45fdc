"""Tracking and intervention figures from hand-made periods: each rule on its own, then in a real trial's result,
summary, thresholds and reports."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pie_deploy.simcheck.trial.tracking import CONTACT_CLEARANCE_M, FIGURES, TrackingStats

FEET = np.array([[0.2, 0.1, 0.02], [0.2, -0.1, 0.02], [-0.2, 0.1, 0.02], [-0.2, -0.1, 0.02]])
LIMIT = np.full(12, 24.0)


def _period(stats: TrackingStats, k: int, **changes) -> None:
    args = dict(
        dt=0.02, command=np.array([0.5, 0.0, 0.0]), lin_vel_body=np.array([0.4, 0.1, 0.0]), yaw_rate=0.0,
        yaw=0.0, base_height=0.3, foot_pos=FEET, foot_clearance=np.zeros(4), clipped=(0, 0, 0),
        tau=np.zeros(12), tau_limit=LIMIT,
    )  # fmt: skip
    args.update(changes)
    stats.add(**args)


def test_velocity_errors_mean_and_p95_per_axis():
    stats = TrackingStats()
    for k in range(100):
        _period(stats, k, lin_vel_body=np.array([0.5 - (0.5 if k >= 95 else 0.1), 0.0, 0.0]))
    f = stats.figures()
    assert f["vx_err_mean"] == pytest.approx(0.95 * 0.1 + 0.05 * 0.5)
    assert 0.1 <= f["vx_err_p95"] <= 0.5 and f["vy_err_mean"] == 0.0
    assert set(f) == set(FIGURES)


def test_yaw_drift_is_the_uncommanded_heading_change_per_second_across_the_wrap():
    stats = TrackingStats()
    for k in range(51):  # 1 s commanded 0.1 rad/s, turned 0.3 rad/s, starting near +pi
        _period(stats, k, command=np.array([0.0, 0.0, 0.1]), yaw=math.remainder(3.1 + 0.3 * 0.02 * k, 2 * math.pi))
    assert stats.figures()["yaw_drift_rad_s"] == pytest.approx(0.2, abs=1e-9)


def test_foot_slip_counts_only_feet_on_the_ground_at_both_ends():
    stats = TrackingStats()
    _period(stats, 0)
    moved = FEET + np.array([0.03, 0.04, 0.0])  # 5 cm each
    lifted = np.array([0.0, 0.0, 0.0, 2 * CONTACT_CLEARANCE_M])
    _period(stats, 1, foot_pos=moved, foot_clearance=lifted)
    assert stats.figures()["foot_slip_m"] == pytest.approx(3 * 0.05)


def test_guard_and_torque_shares_per_reason():
    stats = TrackingStats()
    _period(stats, 0, clipped=(2, 0, 0))
    _period(stats, 1, clipped=(1, 1, 0))
    _period(stats, 2, clipped=(0, 0, 3), tau=np.r_[np.full(3, 24.0), np.full(3, -23.9), np.zeros(6)])
    _period(stats, 3)
    f = stats.figures()
    assert (f["guard_step_share"], f["guard_soft_limit_share"], f["guard_torque_share"]) == (0.5, 0.25, 0.25)
    assert f["guard_any_share"] == 0.75
    assert f["torque_saturation_share"] == pytest.approx(6 / 48)


def test_no_periods_gives_nan_not_zero():
    assert all(math.isnan(v) for v in TrackingStats().figures().values())
