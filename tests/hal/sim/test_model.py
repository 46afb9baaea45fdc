"""The MuJoCo Lite3 matches the URDF facts and the profile: units, mass, names and order, geometry, camera frame."""

from __future__ import annotations

import math
import re

import mujoco
import numpy as np
import pytest

from hal import geometry
from hal.realsense.configuration import CameraMount
from hal.sim.model import (
    CAMERA_NAME,
    FOOT_GEOMS,
    LITE3_XML,
    build_model,
    joint_ids,
    mount_rotation,
    optical_rotation,
)
from pie_deploy.config.profile import load_profile, profile_from_dict
from pie_deploy.config.schema import read_yaml, to_dict


@pytest.fixture(scope="module")
def profile():
    return load_profile()


@pytest.fixture(scope="module")
def raw_model():
    """The XML as written, without build_model's edits (so the test sees the file's own numbers)."""
    return mujoco.MjModel.from_xml_path(str(LITE3_XML))


def test_xml_declares_radians_and_ranges_are_the_profile_radians(raw_model, profile):
    text = LITE3_XML.read_text()
    assert re.search(r'<compiler[^>]*angle="radian"', text)
    for i, name in enumerate(profile.joints.names):
        jid = mujoco.mj_name2id(raw_model, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert raw_model.jnt_limited[jid]
        np.testing.assert_allclose(raw_model.jnt_range[jid], [profile.joints.lower[i], profile.joints.upper[i]])
    # Had the file been read in degrees, 2.792 would have become 0.0487 rad.
    assert raw_model.jnt_range[:, 1].max() == pytest.approx(2.792)


def test_total_mass(raw_model):
    assert float(raw_model.body_mass.sum()) == pytest.approx(11.94, abs=0.05)


def test_joints_and_actuators_in_sdk_order_by_name(raw_model, profile):
    hinge = [
        raw_model.joint(i).name for i in range(raw_model.njnt) if raw_model.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE
    ]
    assert hinge == profile.joints.names
    assert [raw_model.actuator(i).name for i in range(raw_model.nu)] == profile.joints.names
    qadr, vadr, act = joint_ids(raw_model, profile.joints.names)
    assert list(act) == list(range(12))
    assert np.all(np.diff(qadr) == 1) and np.all(np.diff(vadr) == 1)
    for i, name in enumerate(profile.joints.names):  # each actuator drives the joint of the same name
        assert raw_model.joint(raw_model.actuator_trnid[i, 0]).name == name


def test_axes_match_the_urdf(raw_model, profile):
    for name in profile.joints.names:
        axis = raw_model.jnt_axis[mujoco.mj_name2id(raw_model, mujoco.mjtObj.mjOBJ_JOINT, name)]
        expected = [-1, 0, 0] if name.endswith("HipX") else [0, -1, 0]
        np.testing.assert_allclose(axis, expected)


def test_imu_sensors_and_feet(raw_model):
    for sensor, kind in (("imu_gyro", "GYRO"), ("imu_acc", "ACCELEROMETER"), ("imu_quat", "FRAMEQUAT")):
        sid = mujoco.mj_name2id(raw_model, mujoco.mjtObj.mjOBJ_SENSOR, sensor)
        assert sid >= 0 and raw_model.sensor_type[sid] == getattr(mujoco.mjtSensor, f"mjSENS_{kind}")
    for name in FOOT_GEOMS:
        gid = mujoco.mj_name2id(raw_model, mujoco.mjtObj.mjOBJ_GEOM, name)
        assert raw_model.geom_type[gid] == mujoco.mjtGeom.mjGEOM_SPHERE
        assert raw_model.geom_size[gid, 0] == pytest.approx(0.022)
        assert raw_model.geom_friction[gid, 0] == pytest.approx(1.0)


def test_gyro_sensor_is_the_body_angular_velocity(profile):
    m = build_model(profile)
    d = mujoco.MjData(m)
    d.qpos[3:7] = [math.cos(0.4), 0.2, 0.3, math.sin(0.4)]
    mujoco.mju_normalize4(d.qpos[3:7])
    d.qvel[3:6] = [0.3, -0.7, 1.1]
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.sensordata[:3], [0.3, -0.7, 1.1], atol=1e-9)


def test_build_model_takes_limits_friction_step_and_camera_from_the_profile(profile):
    data = to_dict(profile)
    data.pop("sources")
    data["joints"]["torque_limit"] = [20.0] * 12
    data["sim"]["foot_friction"] = 0.7
    data["sim"]["physics_dt"] = 0.0005
    data["camera"]["mount"] = {"position": [0.2, 0.01, 0.05], "pitch_deg": 30.0, "roll_deg": 0.0, "yaw_deg": 0.0}
    m = build_model(profile_from_dict(data))
    assert m.opt.timestep == 0.0005
    np.testing.assert_allclose(m.actuator_forcerange, [[-20.0, 20.0]] * 12)
    assert m.geom_friction[m.geom("FL_foot").id, 0] == pytest.approx(0.7)
    cam = m.camera(CAMERA_NAME)
    np.testing.assert_allclose(cam.pos, [0.2, 0.01, 0.05])
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)  # torso at identity orientation: the camera's -z is the optical axis
    forward = -d.cam_xmat[cam.id].reshape(3, 3)[:, 2]
    np.testing.assert_allclose(forward, [math.cos(math.radians(30)), 0, -math.sin(math.radians(30))], atol=1e-9)
    assert m.cam_fovy[cam.id] == pytest.approx(math.degrees(2 * math.atan(240 / 446.8)), abs=1e-6)


def test_mount_rotation_conventions():
    r = optical_rotation(CameraMount(position=[0, 0, 0], pitch_deg=20.0))
    np.testing.assert_allclose(r[:, 2], [math.cos(math.radians(20)), 0, -math.sin(math.radians(20))], atol=1e-12)
    np.testing.assert_allclose(r[:, 0], [0, -1, 0], atol=1e-12)  # image right = robot's right
    yawed = mount_rotation(CameraMount(position=[0, 0, 0], pitch_deg=0.0, yaw_deg=90.0))
    np.testing.assert_allclose(yawed[:, 0], [0, 1, 0], atol=1e-12)  # positive yaw looks left


def test_profile_file_round_trips_into_the_model(profile):
    # the shipped profile's mount is what the model carries
    m = build_model(profile)
    mount = read_yaml(profile.sources[0])["camera"]["mount"]
    np.testing.assert_allclose(m.camera(CAMERA_NAME).pos, mount["position"])


@pytest.mark.parametrize(
    ("pose", "height"), [((0, -0.65, 1.30), 0.349), ((0, -0.8, 1.6), 0.308), ((0, -1.0, 1.8), 0.277)]
)
def test_stand_heights_from_forward_kinematics(pose, height):
    assert geometry.stand_height(np.tile(pose, 4)) == pytest.approx(height, abs=0.002)


def test_forward_kinematics_matches_mujoco(raw_model):
    d = mujoco.MjData(raw_model)
    rng = np.random.default_rng(3)
    lo, hi = raw_model.jnt_range[1:, 0], raw_model.jnt_range[1:, 1]
    for _ in range(5):
        q = rng.uniform(lo, hi)
        d.qpos[:7] = [0, 0, 0, 1, 0, 0, 0]
        d.qpos[7:] = q
        mujoco.mj_kinematics(raw_model, d)
        feet = np.array([d.geom_xpos[raw_model.geom(g).id] for g in FOOT_GEOMS])
        np.testing.assert_allclose(geometry.foot_positions(q), feet, atol=1e-9)
        knees = np.array([d.xpos[raw_model.body(f"{leg}_SHANK").id] for leg in geometry.LEGS])
        np.testing.assert_allclose(geometry.knee_positions(q), knees, atol=1e-9)


def test_crouch_ik_puts_the_feet_below_the_thigh_joints():
    pose = geometry.crouch_pose(0.12)
    feet = geometry.foot_positions(pose)
    thigh_joints = geometry.HIP_OFFSETS + np.c_[np.zeros(4), geometry.THIGH_OFFSET_Y, np.zeros(4)]
    np.testing.assert_allclose(feet[:, 0], thigh_joints[:, 0], atol=1e-9)
    np.testing.assert_allclose(thigh_joints[:, 2] - feet[:, 2], 0.12, atol=1e-9)
    with pytest.raises(ValueError, match="reachable"):
        geometry.sagittal_leg_ik(0.5)
