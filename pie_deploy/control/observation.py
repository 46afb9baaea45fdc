"""The proprioceptive observation o_t, built exactly as the policy's card says.

Data in: a `RobotState` (SDK joint order, SI units, body-frame gyro in rad/s: the drivers apply
the profile's IMU unit, bias and frame), the velocity command (vx m/s, vy m/s, wz rad/s) and the last action
(policy order, after the card's action clip, before the action scale). Data out: ``(card.obs_size,)`` float32, the
terms in the card's order, each multiplied by its scale and clipped to its own clip, then clipped to the card's
global clip. Every term's definition is data (`pie_deploy.policy.terms.TERMS`); each is implemented once here
by a writer chosen at load, so a card's terms cost nothing per step beyond their own arithmetic.

History (`ProprioHistory`): the last F observations in a ring, newest first; each graph input the card
describes (``card.inputs``: an index list of frames, time- or term-major, per-term lengths) is compiled at load to
one flat index array, so building it is one ``np.take`` into a preallocated buffer per step.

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
Inside the program joints are in SDK order (``profile.joints.names``). `JointMap` maps to and from the
policy's order (``card.joint_names``) by name, never by position (``FL_HipX_joint`` and ``FL_HipX`` are the same).

Hot loop: `ObservationBuilder.build` and `ProprioHistory.push` write into preallocated buffers and
return views of them; copy a result you keep beyond the next call.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from hal import geometry
from hal.joints import normalise_joint_name
from hal.types import RobotState
from pie_deploy.config.profile import RobotProfile
from pie_deploy.errors import ConfigError
from pie_deploy.policy.card import NUM_ACTIONS, ObsTerm, PolicyCard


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
        if isinstance(sdk_values, np.ndarray):  # the array's method: np.take without its dispatch (every period)
            return sdk_values.take(self.sdk_index, axis=-1, out=out)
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
    """Builds o_t by the card's term list. One instance per control loop (it owns its output buffer and the
    state some terms keep: the past actions, the fed-back policy outputs, the gait clock's step count).

    Term definitions: `pie_deploy.policy.terms.TERMS` (``docs/card-schema.md``). Call `reset` at an
    episode start and `feed_back` with each step's graph outputs when the card feeds outputs back
    (`feedback_sources`).
    """

    def __init__(self, card: PolicyCard, profile: RobotProfile) -> None:
        self.card = card
        self.joint_map = JointMap.from_card(card, profile)
        spec = card.observation
        self.size = spec.size
        self.slices = spec.slices()
        self._global_clip = float(spec.clip)
        self._stand = card.control.stand_pose_array  # policy order
        self._period = card.control.period_s
        self._out = np.zeros(self.size, dtype=np.float32)
        self._raw = np.zeros(self.size, dtype=np.float64)
        self._joint_tmp = np.zeros(NUM_ACTIONS, dtype=np.float64)
        scale = np.empty(self.size)
        lo = np.full(self.size, -self._global_clip)
        hi = np.full(self.size, self._global_clip)
        for term in spec.terms:
            sl = self.slices[term.key]
            scale[sl] = term.scale_array
            if term.clip is not None:
                lo[sl] = max(-term.clip, -self._global_clip)
                hi[sl] = min(term.clip, self._global_clip)
        self._scale, self._lo, self._hi = scale, lo, hi
        back = [t.steps_back or 1 for t in spec.terms if t.name in ("action", "last_action")]
        self._actions = np.zeros((max(back, default=1), NUM_ACTIONS))  # row k - 1: the action k steps back
        #: Graph outputs fed back as inputs (name -> previous step's values, flattened; zeros at the start).
        self.fed: dict[str, np.ndarray] = {
            t.source: np.zeros(t.size_) for t in spec.terms if t.source is not None
        }
        legs = [normalise_joint_name(n).split("_")[0] for n in card.joint_names[::3]]
        self._leg_order = np.array([("FL", "FR", "HL", "HR").index(leg) if leg in ("FL", "FR", "HL", "HR") else i
                                    for i, leg in enumerate(legs)])  # fmt: skip
        self._step = 0
        self._writers = [(self.slices[t.key], self._writer(t)) for t in spec.terms]

    @property
    def feedback_sources(self) -> list[str]:
        return list(self.fed)

    def reset(self) -> None:
        """Episode start: no past actions, fed-back outputs zero, the gait clock at 0."""
        self._actions[:] = 0.0
        for values in self.fed.values():
            values[:] = 0.0
        self._step = 0

    def feed_back(self, outputs: dict[str, np.ndarray]) -> None:
        """This step's graph outputs (name -> array) that the next observation feeds back."""
        for name, values in self.fed.items():
            values[:] = outputs[name].reshape(-1)

    # Term writers: each fills ``dst`` (a view into the raw buffer) without allocating (foot_pos excepted).
    def _writer(self, term: ObsTerm):
        name = term.name
        if name == "base_ang_vel" and term.frame == "world":
            return self._raw_base_ang_vel_world
        if name in ("action", "last_action"):
            row = (term.steps_back or 1) - 1

            def past_action(dst: np.ndarray, state: RobotState, command: np.ndarray) -> None:
                dst[:] = self._actions[row]

            return past_action
        if name == "gait_phase":
            omega = 2 * math.pi * float(term.frequency_hz or 0.0)

            def gait_phase(dst: np.ndarray, state: RobotState, command: np.ndarray) -> None:
                phase = omega * self._step * self._period
                dst[0], dst[1] = math.sin(phase), math.cos(phase)

            return gait_phase
        if name in ("constant", "zeros"):
            value = float(term.value or 0.0) if name == "constant" else 0.0

            def constant(dst: np.ndarray, state: RobotState, command: np.ndarray) -> None:
                dst[:] = value

            return constant
        if term.source is not None:
            fed = self.fed[term.source]

            def fed_back(dst: np.ndarray, state: RobotState, command: np.ndarray) -> None:
                dst[:] = fed

            return fed_back
        return getattr(self, f"_raw_{name}")

    def _raw_base_ang_vel(self, dst: np.ndarray, state: RobotState, command: np.ndarray) -> None:
        dst[:] = state.imu.gyro

    def _raw_base_ang_vel_world(self, dst: np.ndarray, state: RobotState, command: np.ndarray) -> None:
        dst[:] = rotation_zyx(state.imu.rpy) @ state.imu.gyro

    def _raw_projected_gravity(self, dst: np.ndarray, state: RobotState, command: np.ndarray) -> None:
        roll, pitch = float(state.imu.rpy[0]), float(state.imu.rpy[1])  # scalar form of projected_gravity()
        cp = math.cos(pitch)
        dst[0] = math.sin(pitch)
        dst[1] = -cp * math.sin(roll)
        dst[2] = -cp * math.cos(roll)

    def _raw_roll_pitch(self, dst: np.ndarray, state: RobotState, command: np.ndarray) -> None:
        dst[:] = state.imu.rpy[:2]

    def _raw_roll_pitch_yaw(self, dst: np.ndarray, state: RobotState, command: np.ndarray) -> None:
        dst[:] = state.imu.rpy

    def _raw_yaw(self, dst: np.ndarray, state: RobotState, command: np.ndarray) -> None:
        dst[0] = state.imu.rpy[2]

    def _raw_accelerometer(self, dst: np.ndarray, state: RobotState, command: np.ndarray) -> None:
        dst[:] = state.imu.acc

    def _raw_command(self, dst: np.ndarray, state: RobotState, command: np.ndarray) -> None:
        dst[:] = command

    def _raw_joint_pos(self, dst: np.ndarray, state: RobotState, command: np.ndarray) -> None:
        self.joint_map.to_policy(state.q, out=self._joint_tmp)
        np.subtract(self._joint_tmp, self._stand, out=dst)

    def _raw_joint_vel(self, dst: np.ndarray, state: RobotState, command: np.ndarray) -> None:
        self.joint_map.to_policy(state.dq, out=self._joint_tmp)
        dst[:] = self._joint_tmp

    def _raw_foot_pos(self, dst: np.ndarray, state: RobotState, command: np.ndarray) -> None:
        dst[:] = geometry.foot_positions(state.q)[self._leg_order].reshape(-1)

    def raw_terms(self, state: RobotState, command: np.ndarray, last_action: np.ndarray) -> np.ndarray:
        """The unscaled, unclipped terms in o_t layout (float64 view of an internal buffer). Advances the
        builder's own state (past actions, gait clock) by one step."""
        actions = self._actions
        if len(actions) > 1:
            actions[1:] = actions[:-1]
        actions[0] = last_action
        for sl, write in self._writers:
            write(self._raw[sl], state, command)
        self._step += 1
        return self._raw

    def _scale_and_clip(self, raw: np.ndarray) -> np.ndarray:
        """Each term times its scale, clipped to its own and the global clip, in place (any leading axes)."""
        np.multiply(raw, self._scale, out=raw)
        # np.minimum(np.maximum()) is np.clip without its per-call dispatch overhead (the same values, NaN kept)
        np.maximum(raw, self._lo, out=raw)
        np.minimum(raw, self._hi, out=raw)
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

        Inputs are the raw terms of `build` for N robots: body gyro (N, 3) rad/s, projected gravity (N, 3)
        (`projected_gravity` of the IMU's roll/pitch), command (N, 3), q and dq (N, 12) in SDK order, last
        action (N, 12) in policy order. The layout, scales, clips, stand pose and joint map are this builder's,
        so the trainer's observation is the robot's by construction (tests compare the two row by row). Only the
        six terms of card version 2 (body-frame angular velocity) are built here.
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
        for term in self.card.observation.terms:
            if term.name not in values or term.frame == "world":
                raise ValueError(f"build_batch builds the six version-2 terms only, not {term.key!r}")
            raw[:, self.slices[term.key]] = values[term.name]
        return self._scale_and_clip(raw).astype(np.float32)


def rotation_zyx(rpy: np.ndarray) -> np.ndarray:
    """Body-to-world rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (3, 3) from intrinsic Z-Y-X angles (rad)."""
    cr, sr = math.cos(rpy[0]), math.sin(rpy[0])
    cp, sp = math.cos(rpy[1]), math.sin(rpy[1])
    cy, sy = math.cos(rpy[2]), math.sin(rpy[2])
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])  # fmt: skip


class ProprioHistory:
    """The last F observations, newest first, and every observation graph input the card describes.

    Each input (``card.inputs``: the main one ``io.proprio``, then ``observation.extra_inputs``) is an index list
    of frames (0 = o_t), time- or term-major, compiled at load to flat indices into the ring; `push` shifts
    the ring (F x obs_size floats) and gathers each input with one ``np.take`` into its preallocated buffer.
    After `reset` the next `push` fills every frame as ``history_reset`` says: zeros (the older
    frames stay zero) or copies of that first observation.
    """

    def __init__(self, card: PolicyCard) -> None:
        spec = card.observation
        self.fill_first = spec.history_reset == "first_observation"
        inputs = card.inputs
        gathers = [spec.gather(i) for i in inputs]
        self.length = 1 + max(f for pairs in gathers for f, _ in pairs)  # frames kept (F)
        n = spec.size
        self._buf = np.zeros((self.length, n), dtype=np.float32)
        self._flat = self._buf.reshape(-1)
        self._index = [np.array([f * n + i for f, i in pairs], dtype=np.intp) for pairs in gathers]
        self._outs = [np.zeros(card.input_shape(i), dtype=np.float32) for i in inputs]
        self._outs_flat = [o.reshape(-1) for o in self._outs]
        self._view = self._outs[0]
        #: The further graph inputs by name (live views, refreshed by `push`).
        self.extras: dict[str, np.ndarray] = {i.name: o for i, o in zip(inputs[1:], self._outs[1:])}
        self._empty = True
        # Fast path (every history of card versions 1-2): one input that is the whole ring in order, oldest or
        # newest first. The ring is then kept in the input's own order and handed over as a view, no gather.
        frames, f = inputs[0].frames, self.length
        whole = len(inputs) == 1 and gathers[0] == [(k, i) for k in frames for i in range(n)]
        self._plain = None
        if whole and frames in (list(range(f - 1, -1, -1)), list(range(f))):
            self._plain = "oldest_first" if frames[0] == f - 1 else "newest_first"
            self._view = self._buf.reshape(self._outs[0].shape)

    def reset(self) -> None:
        self._buf[:] = 0.0
        for out in self._outs:
            out[:] = 0.0
        self._empty = True

    def push(self, obs: np.ndarray) -> np.ndarray:
        """Add o_t; returns `array` (the main input)."""
        if self._plain is not None:
            return self._push_plain(obs)
        if self._empty and self.fill_first:
            self._buf[:] = obs
        else:
            if self.length > 1:
                self._buf[1:] = self._buf[:-1]
            self._buf[0] = obs
        self._empty = False
        for index, out in zip(self._index, self._outs_flat):
            np.take(self._flat, index, out=out)
        return self._view

    def _push_plain(self, obs: np.ndarray) -> np.ndarray:
        buf = self._buf
        if self._empty:
            self._empty = False
            if self.fill_first:
                buf[:] = obs
                return self._view
        if self.length > 1:
            if self._plain == "newest_first":
                buf[1:] = buf[:-1]
            else:
                buf[:-1] = buf[1:]
        buf[0 if self._plain == "newest_first" else -1] = obs
        return self._view

    def array(self) -> np.ndarray:
        """The main input in the runner's input shape (``card.proprio_input_shape``), float32, a live view."""
        return self._view

    @property
    def newest(self) -> np.ndarray:
        return self._buf[-1 if self._plain == "oldest_first" else 0]
