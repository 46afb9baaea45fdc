"""`hal.geometry.torso_line_xy`: the points a fall by height is judged under (hypothesis)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.geometry import TORSO_HALF_LENGTH, torso_line_xy

_xy = st.floats(-50.0, 50.0, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(x=_xy, y=_xy, yaw=st.floats(-10.0, 10.0, allow_nan=False))
def test_the_torso_line_is_its_rear_centre_and_front_along_the_heading(x, y, yaw):
    rear, centre, front = torso_line_xy(np.array([x, y]), yaw)
    np.testing.assert_array_equal(centre, [x, y])  # exactly the base's own point
    heading = np.array([math.cos(yaw), math.sin(yaw)])
    np.testing.assert_allclose(front - centre, TORSO_HALF_LENGTH * heading, atol=1e-9)
    np.testing.assert_allclose(rear - centre, -TORSO_HALF_LENGTH * heading, atol=1e-9)


def test_the_torso_line_takes_any_leading_axes():
    base = np.arange(24.0).reshape(3, 4, 2)
    yaw = np.linspace(-3.0, 3.0, 12).reshape(3, 4)
    lines = torso_line_xy(base, yaw)
    assert lines.shape == (3, 4, 3, 2)
    np.testing.assert_array_equal(lines[2, 1], torso_line_xy(base[2, 1], yaw[2, 1]))
