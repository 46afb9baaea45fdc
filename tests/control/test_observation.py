"""Observation builder, joint map and proprio history against the card and against MuJoCo's rotations."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.geometry import quat_to_rpy, rpy_to_matrix
from hal.types import ImuReading, RobotState
from pie_deploy.config.profile import load_profile
from pie_deploy.control.observation import JointMap, ObservationBuilder, ProprioHistory, projected_gravity
from pie_deploy.errors import UserError
from pie_deploy.policy.card import card_from_dict, pie_reference_card_dict, vendor_blind_card_dict

PROFILE = load_profile()
SDK = PROFILE.joints.names
angles = st.floats(-3.1, 3.1, allow_nan=False)
pitches = st.floats(-1.5, 1.5, allow_nan=False)


def mujoco_quat(rpy: np.ndarray) -> np.ndarray:
    """Body-to-world quaternion (w, x, y, z) of intrinsic Z-Y-X angles, composed with MuJoCo's own quaternion math."""
    out = np.array([1.0, 0, 0, 0])
    for axis, angle in ((2, rpy[2]), (1, rpy[1]), (0, rpy[0])):
        q = np.zeros(4)
        vec = np.zeros(3)
        vec[axis] = 1.0
        mujoco.mju_axisAngle2Quat(q, vec, angle)
        res = np.zeros(4)
        mujoco.mju_mulQuat(res, out, q)
        out = res
    return out


@settings(max_examples=200, deadline=None)
@given(angles, pitches, angles)
def test_projected_gravity_matches_mujoco_rotation(roll: float, pitch: float, yaw: float) -> None:
    rpy = np.array([roll, pitch, yaw])
    quat = mujoco_quat(rpy)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat)
    r = mat.reshape(3, 3)
    expected = r.T @ np.array([0.0, 0.0, -1.0])
    np.testing.assert_allclose(projected_gravity(rpy), expected, atol=1e-12)
    np.testing.assert_allclose(rpy_to_matrix(rpy), r, atol=1e-12)
    # quat_to_rpy inverts it (same rotation, both storage orders)
    np.testing.assert_allclose(rpy_to_matrix(quat_to_rpy(quat)), r, atol=1e-9)
    np.testing.assert_allclose(rpy_to_matrix(quat_to_rpy(np.roll(quat, -1), "xyzw")), r, atol=1e-9)


def test_projected_gravity_level_and_nose_down() -> None:
    np.testing.assert_allclose(projected_gravity(np.array([0.0, 0.0, 1.3])), [0, 0, -1], atol=1e-15)
    g = projected_gravity(np.array([0.0, 0.3, 0.0]))  # nose down: gravity leans forward in the body frame
    assert g[0] > 0.29 and abs(g[1]) < 1e-15
    g = projected_gravity(np.array([0.3, 0.0, 0.0]))  # right side down (roll > 0): gravity towards -y
    assert g[1] < -0.29
    # matches MuJoCo's Euler helper too (lowercase = intrinsic sequence)
    quat = np.zeros(4)
    mujoco.mju_euler2Quat(quat, np.array([0.7, 0.2, -0.4]), "zyx")
    np.testing.assert_allclose(quat_to_rpy(quat), [-0.4, 0.2, 0.7], atol=1e-12)


def test_joint_map_by_name_not_position() -> None:
    policy = ["FR_HipX_joint", "FR_HipY_joint", "FR_Knee_joint", "FL_HipX_joint", "FL_HipY_joint", "FL_Knee_joint"]
    policy += ["HR_HipX_joint", "HR_HipY_joint", "HR_Knee_joint", "HL_HipX_joint", "HL_HipY_joint", "HL_Knee_joint"]
    jm = JointMap(policy, SDK)
    sdk_values = np.arange(12.0)
    pol = jm.to_policy(sdk_values)
    np.testing.assert_array_equal(pol[:3], [3, 4, 5])  # FR first in this policy
    np.testing.assert_array_equal(pol[9:], [6, 7, 8])  # HL last
    np.testing.assert_array_equal(jm.to_sdk(pol), sdk_values)
    assert not jm.is_identity
    assert JointMap([n + "_joint" for n in SDK], SDK).is_identity
    with pytest.raises(UserError, match="FL_Hip_joint"):
        JointMap(["FL_Hip_joint", *SDK[1:]], SDK)


def _state(rng: np.random.Generator) -> RobotState:
    return RobotState(
        imu=ImuReading(rpy=rng.uniform(-0.4, 0.4, 3), gyro=rng.normal(0, 1, 3)),
        q=PROFILE.stand.pose_array + rng.normal(0, 0.2, 12),
        dq=rng.normal(0, 3, 12),
    )


def test_build_terms_scaled_in_card_order() -> None:
    card = card_from_dict(pie_reference_card_dict())
    builder = ObservationBuilder(card, PROFILE)
    rng = np.random.default_rng(1)
    state = _state(rng)
    cmd = np.array([0.8, 0.0, -0.5])
    last = rng.normal(0, 1, 12)
    obs = builder.build(state, cmd, last)
    assert obs.shape == (45,) and obs.dtype == np.float32
    sl = builder.slices
    np.testing.assert_allclose(obs[sl["base_ang_vel"]], 0.25 * state.imu.gyro, rtol=1e-6)
    np.testing.assert_allclose(obs[sl["projected_gravity"]], projected_gravity(state.imu.rpy), rtol=1e-6)
    np.testing.assert_allclose(obs[sl["command"]], cmd * [2.0, 2.0, 0.25], rtol=1e-6)
    np.testing.assert_allclose(obs[sl["joint_pos"]], state.q - card.control.stand_pose_array, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(obs[sl["joint_vel"]], 0.05 * state.dq, rtol=1e-6)
    np.testing.assert_allclose(obs[sl["last_action"]], last, rtol=1e-6)
    assert list(sl) == [t["name"] for t in pie_reference_card_dict()["observation"]["terms"]]


def test_build_maps_joint_order_and_clips() -> None:
    data = vendor_blind_card_dict()
    data["joint_names"] = list(reversed(data["joint_names"]))
    data["control"]["stand_pose"] = [1.6, -0.8, 0.0] * 4  # reversed order: knee first
    data["observation"]["terms"] = [
        {"name": "joint_vel", "scale": 0.05, "clip": 0.5},
        {"name": "base_ang_vel", "scale": 0.25},
        {"name": "last_action"},
    ]
    data["observation"]["clip"] = 3.0
    card = card_from_dict(data)
    builder = ObservationBuilder(card, PROFILE)
    state = RobotState()
    state.dq[:] = np.arange(12.0)  # SDK order
    state.imu.gyro[:] = [100.0, -1.0, 0.0]
    last = np.linspace(-5, 5, 12)
    obs = builder.build(state, np.zeros(3), last)
    assert obs.shape == (27,)
    np.testing.assert_allclose(obs[:12], np.clip(0.05 * np.arange(12.0)[::-1], -0.5, 0.5), rtol=1e-6)
    np.testing.assert_allclose(obs[12:15], [3.0, -0.25, 0.0], rtol=1e-6)  # global clip 3
    np.testing.assert_allclose(obs[15:], np.clip(last, -3, 3), rtol=1e-6)


@pytest.mark.parametrize("reverse_joints", [False, True])
def test_build_batch_equals_build_row_by_row(reverse_joints: bool) -> None:
    """The trainer's batched observation is the robot's: same terms, scales, clips, stand pose and joint map."""
    data = pie_reference_card_dict()
    data["observation"]["terms"][4]["clip"] = 0.3  # joint_vel: a per-term clip that bites
    if reverse_joints:
        data["joint_names"] = list(reversed(data["joint_names"]))
    card = card_from_dict(data)
    builder = ObservationBuilder(card, PROFILE)
    rng = np.random.default_rng(4)
    states = [_state(rng) for _ in range(6)]
    cmds = rng.uniform(-1, 1, (6, 3))
    lasts = rng.normal(0, 30, (6, 12))  # some beyond the global clip
    batch = builder.build_batch(
        np.stack([s.imu.gyro for s in states]),
        projected_gravity(np.stack([s.imu.rpy for s in states])),
        cmds,
        np.stack([s.q for s in states]),
        np.stack([s.dq for s in states]),
        lasts,
    )
    assert batch.shape == (6, card.obs_size) and batch.dtype == np.float32
    for i, state in enumerate(states):
        np.testing.assert_allclose(batch[i], builder.build(state, cmds[i], lasts[i]), rtol=1e-6, atol=1e-7)


def test_build_reuses_its_buffer() -> None:
    card = card_from_dict(vendor_blind_card_dict())
    builder = ObservationBuilder(card, PROFILE)
    rng = np.random.default_rng(2)
    a = builder.build(_state(rng), np.zeros(3), np.zeros(12))
    b = builder.build(_state(rng), np.zeros(3), np.zeros(12))
    assert a is b


def _history_card(order: str, reset: str, h: int = 3):
    data = pie_reference_card_dict()
    data["observation"].update(history_length=h, history_order=order, history_reset=reset)
    return card_from_dict(data)


@pytest.mark.parametrize("order", ["oldest_first", "newest_first"])
@pytest.mark.parametrize("reset", ["zeros", "first_observation"])
def test_history_order_and_reset_fill(order: str, reset: str) -> None:
    card = _history_card(order, reset)
    hist = ProprioHistory(card)
    obs = [np.full(45, float(i + 1), dtype=np.float32) for i in range(4)]
    arr = hist.push(obs[0])
    assert arr.shape == (1, 3, 45)
    first_fill = 1.0 if reset == "first_observation" else 0.0
    expected = [first_fill, first_fill, 1.0]
    for o in obs[1:]:
        arr = hist.push(o)
        expected = [*expected[1:], float(o[0])]
    # after 4 pushes of 3 slots: 2, 3, 4 (oldest first)
    assert expected == [2.0, 3.0, 4.0]
    got = list(arr[0, :, 0])
    assert got == (expected if order == "oldest_first" else expected[::-1])
    hist.reset()
    arr = hist.push(obs[0])
    slots = list(arr[0, :, 0])
    newest = slots[-1] if order == "oldest_first" else slots[0]
    assert newest == 1.0 and sorted(slots) == sorted([first_fill, first_fill, 1.0])


def test_history_flat_layout() -> None:
    data = pie_reference_card_dict()
    data["observation"]["history_length"] = 2
    data["io"]["proprio_layout"] = "flat"
    hist = ProprioHistory(card_from_dict(data))
    hist.push(np.ones(45, dtype=np.float32))
    arr = hist.push(np.full(45, 2.0, dtype=np.float32))
    assert arr.shape == (1, 90)
    assert arr[0, 0] == 1.0 and arr[0, 89] == 2.0
