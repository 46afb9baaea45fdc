"""The training environment applies the deployment's POLICY-mode guard and feeds last_action as the controller does."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rsl_rl")

import torch

from hal.types import ImuReading, RobotState
from pie_deploy.config.profile import load_profile
from pie_deploy.control.safety import guard
from pie_deploy.policy.card import card_from_dict
from pie_deploy.train.config import EnvConfig, NoiseConfig
from pie_deploy.train.envs.legged import LeggedEnv
from pie_deploy.train.export import blind_card_dict

PROFILE = load_profile()


@pytest.fixture
def env():
    cfg = EnvConfig(num_envs=2, randomise=False, noise=NoiseConfig(0.0, 0.0, 0.0, 0.0), threads=1, action_clip=2.0)
    card = card_from_dict(blind_card_dict(cfg, (32, 32), PROFILE.safety.max_target_step))
    env = LeggedEnv(card, PROFILE, cfg, seed=1)
    yield env
    env.close()


def test_the_sent_target_is_the_deployed_guards_in_policy_mode(env):
    """Far targets (3.0 clipped to 2.0: 0.25-0.5 rad off the stand pose) are moved by the guard exactly as the
    controller's POLICY-mode guard moves them from the same state and previous target."""
    kin, prev = env._kin, env.prev_target.copy()
    env.step(torch.full((2, 12), 3.0))
    card = env.card
    q_des = env.builder.joint_map.to_sdk(card.control.stand_pose_array + 2.0 * card.control.action_scale_array)
    for i in range(2):
        state = RobotState(stamp=1.0, imu=ImuReading(stamp=1.0), q=kin["q"][i], dq=kin["dq"][i])
        result = guard(env._limits, state, 1.0, q_des, 30.0, 1.0, prev[i], over_travel=True)
        assert result.ok and result.clipped_step > 0
        np.testing.assert_array_equal(env.prev_target[i], result.command.q)


def test_last_action_is_the_clipped_action_not_the_guards_target(env):
    obs, _, _, _ = env.step(torch.full((2, 12), 3.0))
    last = obs["policy"][:, env.card.observation.slices()["last_action"]].numpy()
    np.testing.assert_array_equal(last, 2.0)  # the action after the card's clip, though the step limit moved it
    assert env.card.control.max_target_step == PROFILE.safety.max_target_step  # what training allowed
