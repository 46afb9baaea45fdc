"""PolicyStep: the card's contract applied to one period (command clip, last action, targets in SDK order)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from hal.types import RobotState
from pie_deploy.config.profile import load_profile
from pie_deploy.control.policy_step import PolicyStep
from pie_deploy.control.safety import GuardLimits
from pie_deploy.policy.runner import PolicyRunner
from tests.support.policies import make_constant_policy

PROFILE = load_profile()
LIMITS = GuardLimits.from_profile(PROFILE, 0.02)


def _step(tmp_path, value: float, action_clip: float | None) -> PolicyStep:
    path, card_path = make_constant_policy(tmp_path, value=value, name="const")
    card = yaml.safe_load(card_path.read_text())
    card["control"]["action_clip"] = action_clip
    card_path.write_text(yaml.safe_dump(card))
    policy = PolicyRunner.load(path, card_yaml=card_path, profile=PROFILE)
    return PolicyStep(policy, policy.card, PROFILE, LIMITS)


def _standing(step: PolicyStep) -> RobotState:
    state = RobotState()
    state.q[:] = step.stand_sdk
    state.imu.acc[:] = (0.0, 0.0, 9.81)  # level, at rest
    return state


def test_command_is_clipped_to_the_card_ranges_and_the_target_is_stand_plus_scaled_clipped_action(tmp_path):
    step = _step(tmp_path, value=3.0, action_clip=2.0)
    card = step.policy.card
    out = step(_standing(step), np.array([9.0, -9.0, 0.2]))
    lo, hi = zip(*card.command_ranges)
    np.testing.assert_allclose(out.command, np.clip([9.0, -9.0, 0.2], lo, hi))
    np.testing.assert_allclose(out.action, 3.0)  # the raw network output is kept as it came
    pol = card.control.stand_pose_array + 2.0 * card.control.action_scale_array
    np.testing.assert_allclose(out.q_sdk, step.joint_map.to_sdk(pol), rtol=1e-6)
    assert out.step == 1


def test_the_next_observation_carries_the_clipped_action_until_reset(tmp_path):
    step = _step(tmp_path, value=3.0, action_clip=2.0)
    last = step.policy.card.observation.slices()["last_action"]
    state = _standing(step)
    first = step(state, np.zeros(3))
    second = step(state, np.zeros(3))
    np.testing.assert_array_equal(first.observation[last], 0.0)
    np.testing.assert_array_equal(second.observation[last], 2.0)
    assert second.step == 2
    step.reset()
    again = step(state, np.zeros(3))
    np.testing.assert_array_equal(again.observation[last], 0.0)
    assert again.step == 1


@pytest.mark.parametrize("value", [0.0, 0.5])
def test_without_an_action_clip_the_action_goes_through_unclipped(tmp_path, value):
    step = _step(tmp_path, value=value, action_clip=None)
    out = step(_standing(step), np.zeros(3))
    card = step.policy.card
    pol = card.control.stand_pose_array + value * card.control.action_scale_array
    np.testing.assert_allclose(out.q_sdk, step.joint_map.to_sdk(pol), rtol=1e-6)
