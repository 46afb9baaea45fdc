"""The URDF generated from the MJCF, read back by an independent URDF parser (yourdfpy), agrees with the MJCF:
tree, joint names, axes, limits, and where the feet are for a given pose."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from hal.geometry import quat_to_matrix
from hal.sim.model import LITE3_XML
from pie_deploy.config.profile import load_profile
from pie_deploy.ros.urdf import BASE_FRAME, robot_frames, urdf_from_mjcf, urdf_joint_name

yourdfpy = pytest.importorskip("yourdfpy")


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(LITE3_XML))


@pytest.fixture(scope="module")
def urdf(tmp_path_factory) -> yourdfpy.URDF:
    path = tmp_path_factory.mktemp("urdf") / "lite3.urdf"
    path.write_text(urdf_from_mjcf(load_profile().joints))
    return yourdfpy.URDF.load(str(path), load_meshes=False, build_scene_graph=True)


def _body(model: mujoco.MjModel, i: int) -> str:
    return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, i)


def test_tree_is_the_mjcf_body_tree(model, urdf) -> None:
    assert urdf.base_link == BASE_FRAME
    mjcf_edges = {(_body(model, model.body_parentid[b]), _body(model, b)) for b in range(2, model.nbody)}
    urdf_edges = {(j.parent, j.child) for j in urdf.robot.joints}
    assert urdf_edges == mjcf_edges
    assert {link.name for link in urdf.robot.links} == {_body(model, b) for b in range(1, model.nbody)}


def test_joint_names_axes_and_limits_match_the_mjcf_and_profile(model, urdf) -> None:
    limits = load_profile().joints
    assert urdf.actuated_joint_names == [urdf_joint_name(n) for n in limits.names]
    assert urdf.actuated_joint_names[0] == "FL_HipX_joint"
    for i, sdk in enumerate(limits.names):
        j = urdf.joint_map[urdf_joint_name(sdk)]
        mj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, sdk)
        assert j.type == "revolute"
        assert np.allclose(j.axis, model.jnt_axis[mj])
        assert (j.limit.lower, j.limit.upper) == pytest.approx(tuple(model.jnt_range[mj]))
        assert (j.limit.effort, j.limit.velocity) == pytest.approx((limits.torque_limit[i], limits.velocity_limit[i]))


def test_links_carry_the_mjcf_inertials_and_primitive_shapes(model, urdf) -> None:
    for b in range(1, model.nbody):
        link = urdf.link_map[_body(model, b)]
        assert link.inertial.mass == pytest.approx(model.body_mass[b])
        geoms = int(np.sum(model.geom_bodyid == b))
        assert len(link.visuals) == len(link.collisions) == geoms


def test_forward_kinematics_agree_with_mujoco(model, urdf) -> None:
    """At a random pose, every link's position from the URDF (yourdfpy) equals MuJoCo's (torso at the origin)."""
    limits = load_profile().joints
    rng = np.random.default_rng(3)
    q = rng.uniform(limits.lower_array, limits.upper_array)
    data = mujoco.MjData(model)
    data.qpos[:7] = (0, 0, 0, 1, 0, 0, 0)
    for sdk, value in zip(limits.names, q):
        data.qpos[model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, sdk)]] = value
    mujoco.mj_kinematics(model, data)
    urdf.update_cfg(dict(zip(urdf.actuated_joint_names, q)))
    for b in range(2, model.nbody):
        pose = urdf.get_transform(_body(model, b), BASE_FRAME)
        assert pose[:3, 3] == pytest.approx(data.xpos[b], abs=1e-9)
        assert pose[:3, :3] == pytest.approx(data.xmat[b].reshape(3, 3), abs=1e-9)


def test_joint_transforms_are_what_the_urdf_says(urdf) -> None:
    """The /tf the bag carries for the legs is the URDF's forward kinematics, joint by joint."""
    profile = load_profile()
    frames = robot_frames(profile.joints, profile.camera.mount)
    q = profile.stand.pose_array
    urdf.update_cfg(dict(zip(urdf.actuated_joint_names, q)))
    transforms = frames.joint_transforms(q)
    assert len(transforms) == 12
    for tr in transforms:
        expected = urdf.get_transform(tr.child, tr.parent)
        x, y, z, w = tr.quat_xyzw
        assert np.array(tr.xyz) == pytest.approx(expected[:3, 3], abs=1e-12)
        assert quat_to_matrix(np.array([w, x, y, z])) == pytest.approx(expected[:3, :3], abs=1e-12)


def test_static_frames_put_the_camera_where_the_profile_mounts_it() -> None:
    profile = load_profile()
    frames = robot_frames(profile.joints, profile.camera.mount)
    by_child = {t.child: t for t in frames.static}
    assert by_child["camera_link"].parent == BASE_FRAME
    assert by_child["camera_link"].xyz == pytest.approx(tuple(profile.camera.mount.position))
    x, y, z, w = by_child["camera_link"].quat_xyzw
    forward = quat_to_matrix(np.array([w, x, y, z]))[:, 0]
    pitch = np.degrees(np.arctan2(-forward[2], forward[0]))
    assert pitch == pytest.approx(profile.camera.mount.pitch_deg)  # positive pitch looks down
    assert by_child["camera_depth_optical_frame"].parent == "camera_link"
    assert by_child["imu_link"].parent == BASE_FRAME
    assert {"FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT"} <= set(by_child)
