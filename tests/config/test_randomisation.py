"""Table II randomisation: draws, nominal dynamics and range files."""

from __future__ import annotations

import pytest

from hal.sim.randomisation import RandomisationRanges, draw
from pie_deploy.config.randomisation import randomisation_from_dict
from pie_deploy.errors import ConfigError


def test_draw_is_deterministic_and_inside_table_ii():
    ranges = RandomisationRanges()
    draws = [draw(seed) for seed in range(200)]
    assert draws[:5] == [draw(seed) for seed in range(5)]
    assert len({d.friction for d in draws}) == 200  # different seeds, different draws
    for d in draws:
        assert -1.0 <= d.payload_kg <= 2.0
        assert 0.9 <= d.kp_factor <= 1.1 and 0.9 <= d.kd_factor <= 1.1 and 0.9 <= d.motor_strength <= 1.1
        assert all(-0.05 <= c <= 0.05 for c in d.com_shift_m)
        assert 0.2 <= d.friction <= 1.2
        assert 0.5 <= d.initial_joint_factor <= 1.5
        assert 0.0 <= d.system_delay_s <= 0.015
        assert all(-0.01 <= c <= 0.01 for c in d.camera_position_offset_m)
        assert -1.0 <= d.camera_pitch_offset_deg <= 1.0
        assert 86.0 <= d.camera_hfov_deg <= 88.0
    # The draws cover the ranges (not stuck at one end).
    delays = [d.system_delay_s for d in draws]
    assert min(delays) < 0.002 and max(delays) > 0.013
    assert ranges.friction == (0.2, 1.2)


def test_no_randomisation_is_nominal():
    d = draw(7, RandomisationRanges.none())
    assert d == randomisation_from_dict({})
    half = RandomisationRanges().scaled(0.5)
    assert half.friction == pytest.approx((0.6, 1.1)) and half.system_delay_s == pytest.approx((0.0, 0.0075))


def test_bad_ranges_name_the_field():
    from pie_deploy.config.randomisation import ranges_from_dict

    with pytest.raises(ConfigError, match="friction"):
        ranges_from_dict({"friction": [1.2, 0.2]}, "suite.yaml")
