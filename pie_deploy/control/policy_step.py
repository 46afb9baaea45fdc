"""One POLICY period's arithmetic, from the velocity command to the joint target the guard checks.

    command (vx, vy, wz) -> clip to the card's ranges -> ObservationBuilder.build(state, command, last action)
      -> o_t -> ProprioHistory (H1, 45) -> Policy.step (+ the depth stack) -> action (12,) policy order
      -> clip to the card's action bounds -> q_target = stand + action * action_scale -> SDK order by joint name

Units: rad, rad/s, m/s; arrays in SDK order unless named ``_pol`` (the card's policy order). Nothing here blocks
but the policy's own inference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hal.types import RobotState
from pie_deploy.config.profile import RobotProfile
from pie_deploy.control.observation import JointMap, ObservationBuilder, ProprioHistory
from pie_deploy.control.safety import GuardLimits
from pie_deploy.errors import ConfigError
from pie_deploy.policy.card import PolicyCard
from pie_deploy.policy.protocol import Policy


@dataclass
class PolicyTarget:
    """What one policy step asks of the robot, with what went into it (the controller's record keeps these)."""

    q_sdk: np.ndarray  #: joint targets (rad), SDK order, before the guard
    command: np.ndarray  #: vx, vy, wz given to the policy, clipped to the card's ranges
    observation: np.ndarray  #: o_t, float32
    action: np.ndarray  #: the network's raw output, policy order, float32
    estimates: dict[str, np.ndarray]
    latency_s: float  #: the inference's wall time
    step: int  #: policy steps since `PolicyStep.reset`


class PolicyStep:
    """The card's contract applied every period: observation, history, inference, action to target.

    Raises `ConfigError` at construction when the card's stand pose lies outside the robot's soft joint
    limits (checked before anything can move)."""

    def __init__(self, policy: Policy, card: PolicyCard, profile: RobotProfile, limits: GuardLimits) -> None:
        ctl = card.control
        self.policy = policy
        self.joint_map = JointMap.from_card(card, profile)
        self.stand_sdk = self.joint_map.to_sdk(ctl.stand_pose_array)
        outside = (self.stand_sdk < limits.q_lower) | (self.stand_sdk > limits.q_upper)
        if outside.any():
            i = int(np.argmax(outside))
            raise ConfigError(
                f"card {card.name!r}",
                "control.stand_pose",
                f"joint {profile.joints.names[i]} lies outside the robot's soft joint limits",
            )
        self.kp_sdk = self.joint_map.to_sdk(ctl.kp_array)
        self.kd_sdk = self.joint_map.to_sdk(ctl.kd_array)
        self._builder = ObservationBuilder(card, profile)
        self._history = ProprioHistory(card)
        self._stand_pol = ctl.stand_pose_array
        self._scale_pol = ctl.action_scale_array
        self._clip_lo, self._clip_hi = ctl.action_bounds()
        self._bounded = bool(np.isfinite(self._clip_lo).any() or np.isfinite(self._clip_hi).any())
        self._lo = np.array([r[0] for r in card.command_ranges], dtype=np.float64)
        self._hi = np.array([r[1] for r in card.command_ranges], dtype=np.float64)
        self._last_action = np.zeros(12, dtype=np.float32)
        self._to_sdk = np.asarray(self.joint_map.policy_index)
        self._step = 0

    def reset(self) -> None:
        """Start of a policy phase: empty history, the policy's recurrent state zeroed, no last action."""
        self._history.reset()
        self._builder.reset()
        self.policy.reset()
        self._last_action[:] = 0.0
        self._step = 0

    @property
    def prefetches_depth(self) -> bool:
        """Whether the policy computes depth features ahead (`PolicyRunner.prefetches_depth`)."""
        return bool(getattr(self.policy, "prefetches_depth", False))

    def prefetch_depth(self, depth: np.ndarray) -> bool:
        """Have the policy compute the depth features of ``depth``, the stack a coming step will be given, now
        (`PolicyRunner.prefetch_depth`); False where it does not (`prefetches_depth`)."""
        return self.prefetches_depth and bool(self.policy.prefetch_depth(depth))  # type: ignore[attr-defined]

    def __call__(
        self, state: RobotState, command: np.ndarray, depth: np.ndarray | None = None, depth_changed: bool = True
    ) -> PolicyTarget:
        """One step on ``state`` with velocity ``command``; ``depth`` is the stack's network input when the card
        uses depth."""
        # np.minimum(np.maximum()) is np.clip without its per-call dispatch overhead (the same values, NaN kept)
        cmd = np.minimum(np.maximum(command, self._lo), self._hi)
        obs = self._builder.build(state, cmd, self._last_action)
        history = self._history.push(obs)
        extras = self._history.extras  # further graph inputs (card version 3), fed by name
        if extras:
            out = self.policy.step(history, depth, depth_changed, extras=extras)
        else:
            out = self.policy.step(history, depth, depth_changed) if depth is not None else self.policy.step(history)
        if out.outputs:
            self._builder.feed_back(out.outputs)  # named graph outputs the next observation takes
        action = out.action
        # np.minimum(np.maximum()) is np.clip without its per-call dispatch overhead (the same values, NaN kept)
        clipped = np.minimum(np.maximum(action, self._clip_lo), self._clip_hi) if self._bounded else action
        # The next observation's last action is this action after the card's clip, the way training feeds it
        # (pie_deploy.train.envs.legged): the guard's changes to the target are not folded back in, as they were
        # not there.
        self._last_action[:] = clipped
        self._step += 1
        return PolicyTarget(
            # JointMap.to_sdk's take(), as indexing (the same values, without np.take's dispatch)
            q_sdk=(self._stand_pol + clipped * self._scale_pol)[self._to_sdk],
            command=cmd,
            observation=obs.copy(),  # the builder's buffer, overwritten next period
            # the step's own arrays (`PolicyOutput`: fresh every step), kept without a copy
            action=action if action.dtype == np.float32 else action.astype(np.float32),
            estimates=out.estimates,
            latency_s=out.latency_s,
            step=self._step,
        )
