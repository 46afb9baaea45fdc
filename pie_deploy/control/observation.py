"""The proprioceptive observation o_t, built exactly as the policy's card says.

Data in: a :class:`~hal.types.RobotState` (SDK joint order, SI units, body-frame gyro in rad/s: the drivers apply
the profile's IMU unit, bias and frame), the velocity command (vx m/s, vy m/s, wz rad/s) and the last raw action
(policy order, before the action scale). Data out: ``(card.obs_size,)`` float32, the terms in the card's order,
each multiplied by its scale and clipped to its own clip, then clipped to the card's global clip.

Rotation convention (projected gravity)
---------------------------------------
The IMU reports roll, pitch, yaw as intrinsic Z-Y-X Euler angles: the body-to-world rotation is
``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (x forward, y left, z up). The ``projected_gravity`` term is the unit
gravity direction expressed in the body frame, ``g_b = R.T @ (0, 0, -1)``, which expands to

    g_b = (sin(pitch), -cos(pitch) sin(roll), -cos(pitch) cos(roll))

so it is ``(0, 0, -1)`` when the base is level, whatever the yaw; nose down (pitch > 0) gives ``g_b.x > 0``.
This is legged_gym's ``quat_rotate_inverse(base_quat, gravity_vec)``; MuJoCo's ``mju_quat2Mat`` of the base
quaternion (w, x, y, z) gives the same ``R`` (tests check it against MuJoCo).

Joint order
-----------
Inside the program joints are in SDK order (``profile.joints.names``). :class:`JointMap` maps to and from the
policy's order (``card.joint_names``) by name, never by position (``FL_HipX_joint`` and ``FL_HipX`` are the same).

Hot loop: :meth:`ObservationBuilder.build` and :meth:`ProprioHistory.push` write into preallocated buffers and
return views of them; copy a result you keep beyond the next call.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from hal.joints import normalise_joint_name
from hal.types import RobotState
from pie_deploy.config.profile import RobotProfile
from pie_deploy.errors import ConfigError
from pie_deploy.policy.card import NUM_ACTIONS, PolicyCard


class JointMap:
    """Policy order <-> SDK order, by joint name.

    ``sdk_index[i]`` is the SDK index of policy joint ``i``: ``policy = sdk[sdk_index]``.
    ``policy_index[k]`` is the policy index of SDK joint ``k``: ``sdk = policy[policy_index]``.
    """

    def __init__(self, policy_names: Sequence[str], sdk_names: Sequence[str], source: str = "card") -> None:
        sdk = [normalise_joint_name(n) for n in sdk_names]
        policy = [normalise_joint_name(n) for n in policy_names]
        if len(policy) != len(sdk):
            raise ConfigError(source, "joint_names", f"{len(policy)} names, the robot has {len(sdk)} joints")
        if len(set(policy)) != len(policy):
            raise ConfigError(source, "joint_names", "names must be unique")
        for original, name in zip(policy_names, policy):
            if name not in sdk:
                raise ConfigError(source, "joint_names", f"{original!r} is not a joint of the robot ({', '.join(sdk)})")
        self.policy_names = policy
        self.sdk_names = sdk
        self.sdk_index = np.array([sdk.index(n) for n in policy], dtype=np.intp)
        self.policy_index = np.argsort(self.sdk_index).astype(np.intp)

    @classmethod
    def from_card(cls, card: PolicyCard, profile: RobotProfile) -> JointMap:
        return cls(card.joint_names, profile.joints.names, source=f"card {card.name!r}")

    def to_policy(self, sdk_values: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """SDK-order values (last axis) in policy order."""
        return np.take(sdk_values, self.sdk_index, axis=-1, out=out)

    def to_sdk(self, policy_values: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Policy-order values (last axis) in SDK order."""
        return np.take(policy_values, self.policy_index, axis=-1, out=out)

    @property
    def is_identity(self) -> bool:
        return bool(np.all(self.sdk_index == np.arange(len(self.sdk_index))))


def projected_gravity(rpy: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Unit gravity direction in the body frame from intrinsic Z-Y-X roll/pitch/yaw (rad); see the module doc.

    ``rpy`` may be ``(3,)`` or ``(N, 3)``.
    """
    rpy = np.asarray(rpy, dtype=np.float64)
    roll, pitch = rpy[..., 0], rpy[..., 1]
    if out is None:
        out = np.empty(rpy.shape, dtype=np.float64)
    cp = np.cos(pitch)
    out[..., 0] = np.sin(pitch)
    out[..., 1] = -cp * np.sin(roll)
    out[..., 2] = -cp * np.cos(roll)
    return out


class ObservationBuilder:
    """Builds o_t by the card's term list. One instance per control loop (it owns its output buffer).

    Terms (raw value, before the card's scale): ``base_ang_vel`` body-frame gyro rad/s; ``projected_gravity``
    (see module doc); ``command`` (vx, vy, wz); ``joint_pos`` q - stand pose (policy order, rad); ``joint_vel``
    dq (policy order, rad/s); ``last_action`` the previous raw action (policy order).
    """

    def __init__(self, card: PolicyCard, profile: RobotProfile) -> None:
        self.card = card
        self.joint_map = JointMap.from_card(card, profile)
        spec = card.observation
        self.size = spec.size
        self.slices = spec.slices()
        self._global_clip = float(spec.clip)
        self._stand = card.control.stand_pose_array  # policy order
        self._out = np.zeros(self.size, dtype=np.float32)
        self._raw = np.zeros(self.size, dtype=np.float64)
        self._joint_tmp = np.zeros(NUM_ACTIONS, dtype=np.float64)
        scale = np.empty(self.size)
        lo = np.full(self.size, -self._global_clip)
        hi = np.full(self.size, self._global_clip)
        for term in spec.terms:
            sl = self.slices[term.name]
            scale[sl] = term.scale_array
            if term.clip is not None:
                lo[sl] = max(-term.clip, -self._global_clip)
                hi[sl] = min(term.clip, self._global_clip)
        self._scale, self._lo, self._hi = scale, lo, hi
        self._writers = [(self.slices[t.name], getattr(self, f"_raw_{t.name}")) for t in spec.terms]

    # Raw term writers: each fills ``dst`` (a view into the raw buffer) without allocating.
    def _raw_base_ang_vel(self, dst: np.ndarray, state: RobotState, command: np.ndarray, last: np.ndarray) -> None:
        dst[:] = state.imu.gyro

    def _raw_projected_gravity(self, dst: np.ndarray, state: RobotState, command: np.ndarray, last: np.ndarray) -> None:
        roll, pitch = float(state.imu.rpy[0]), float(state.imu.rpy[1])  # scalar form of projected_gravity()
        cp = math.cos(pitch)
        dst[0] = math.sin(pitch)
        dst[1] = -cp * math.sin(roll)
        dst[2] = -cp * math.cos(roll)

    def _raw_command(self, dst: np.ndarray, state: RobotState, command: np.ndarray, last: np.ndarray) -> None:
        dst[:] = command

    def _raw_joint_pos(self, dst: np.ndarray, state: RobotState, command: np.ndarray, last: np.ndarray) -> None:
        self.joint_map.to_policy(state.q, out=self._joint_tmp)
        np.subtract(self._joint_tmp, self._stand, out=dst)

    def _raw_joint_vel(self, dst: np.ndarray, state: RobotState, command: np.ndarray, last: np.ndarray) -> None:
        self.joint_map.to_policy(state.dq, out=self._joint_tmp)
        dst[:] = self._joint_tmp

    def _raw_last_action(self, dst: np.ndarray, state: RobotState, command: np.ndarray, last: np.ndarray) -> None:
        dst[:] = last

    def raw_terms(self, state: RobotState, command: np.ndarray, last_action: np.ndarray) -> np.ndarray:
        """The unscaled, unclipped terms in o_t layout (float64 view of an internal buffer)."""
        for sl, write in self._writers:
            write(self._raw[sl], state, command, last_action)
        return self._raw

    def _scale_and_clip(self, raw: np.ndarray) -> np.ndarray:
        """Each term times its scale, clipped to its own and the global clip, in place (any leading axes)."""
        np.multiply(raw, self._scale, out=raw)
        np.clip(raw, self._lo, self._hi, out=raw)
        return raw

    def build(self, state: RobotState, command: np.ndarray, last_action: np.ndarray) -> np.ndarray:
        """o_t as ``(obs_size,)`` float32 (a view of an internal buffer, overwritten by the next call)."""
        self._out[:] = self._scale_and_clip(self.raw_terms(state, command, last_action))
        return self._out

    def build_batch(
        self,
        gyro: np.ndarray,
        gravity: np.ndarray,
        command: np.ndarray,
        q_sdk: np.ndarray,
        dq_sdk: np.ndarray,
        last_action: np.ndarray,
    ) -> np.ndarray:
        """o_t for N robots at once, ``(N, obs_size)`` float32 (a new array), for the trainer's environment.

        Inputs are the raw terms of :meth:`build` for N robots: body gyro (N, 3) rad/s, projected gravity (N, 3)
        (:func:`projected_gravity` of the IMU's roll/pitch), command (N, 3), q and dq (N, 12) in SDK order, last
        raw action (N, 12) in policy order. The layout, scales, clips, stand pose and joint map are this builder's,
        so the trainer's observation is the robot's by construction (tests compare the two row by row).
        """
        raw = np.empty((len(gyro), self.size))
        values = {
            "base_ang_vel": gyro,
            "projected_gravity": gravity,
            "command": command,
            "joint_pos": self.joint_map.to_policy(q_sdk) - self._stand,
            "joint_vel": self.joint_map.to_policy(dq_sdk),
            "last_action": last_action,
        }
        for name, sl in self.slices.items():
            raw[:, sl] = values[name]
        return self._scale_and_clip(raw).astype(np.float32)


class ProprioHistory:
    """The last H1 observations in the card's order and layout.

    ``history_order`` oldest_first puts o_t last, newest_first puts it first. After :meth:`reset` the next
    :meth:`push` fills every slot as ``history_reset`` says: zeros (the older slots stay zero) or copies of that
    first observation.
    """

    def __init__(self, card: PolicyCard) -> None:
        spec = card.observation
        self.length = spec.history_length
        self.newest_first = spec.history_order == "newest_first"
        self.fill_first = spec.history_reset == "first_observation"
        self._buf = np.zeros((self.length, spec.size), dtype=np.float32)
        self._view = self._buf.reshape(card.proprio_input_shape)
        self._empty = True

    def reset(self) -> None:
        self._buf[:] = 0.0
        self._empty = True

    def push(self, obs: np.ndarray) -> np.ndarray:
        """Add o_t; returns :meth:`array`."""
        if self._empty:
            self._empty = False
            if self.fill_first:
                self._buf[:] = obs
                return self._view
        if self.length > 1:
            if self.newest_first:
                self._buf[1:] = self._buf[:-1]
            else:
                self._buf[:-1] = self._buf[1:]
        self._buf[0 if self.newest_first else -1] = obs
        return self._view

    def array(self) -> np.ndarray:
        """The history in the runner's input shape (``card.proprio_input_shape``), float32, a live view."""
        return self._view

    @property
    def newest(self) -> np.ndarray:
        return self._buf[0 if self.newest_first else -1]
