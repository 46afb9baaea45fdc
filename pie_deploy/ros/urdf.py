"""The robot as ROS tools see it: a URDF generated from the project's MJCF, the frames it lives in, and the joint
transforms robot_state_publisher would send.

The URDF is written from the compiled MuJoCo model (``hal/sim/lite3.xml``, defaults resolved), so it cannot drift
from what the simulator runs: links are the MJCF bodies with the vendor's names (``TORSO``, ``FL_HIP``,
``FL_THIGH``, ``FL_SHANK``, ``FL_FOOT``, ...), revolute joints are ``<SDK name>_joint`` (``FL_HipX_joint``, the
vendor URDF's names) with the MJCF's axes and ranges and the profile's torque and speed limits, the feet hang on
fixed joints, and every MuJoCo geom becomes a primitive visual and collision (a capsule as a cylinder of its
length). Inertials are the MJCF's (principal axes as the origin's rotation).

Frames (ROS REP 103/105): ``world`` (simulation), ``TORSO`` (the base: x forward, y left, z up), ``imu_link`` (the
MJCF's IMU site), ``camera_link`` (the profile's camera mount) and ``camera_depth_optical_frame`` (x right, y down,
z forward, the depth images' frame).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import numpy as np

from hal import geometry
from hal.joints import JointLimits
from hal.realsense.configuration import CameraMount

WORLD_FRAME = "world"
BASE_FRAME = "TORSO"
IMU_FRAME = "imu_link"
CAMERA_FRAME = "camera_link"
OPTICAL_FRAME = "camera_depth_optical_frame"


def urdf_joint_name(sdk_name: str) -> str:
    """``FL_HipX`` -> ``FL_HipX_joint`` (the vendor URDF's joint names; ``/joint_states`` uses them)."""
    return f"{sdk_name}_joint"


@dataclass(frozen=True)
class Transform:
    """``child`` in ``parent``: translation (m) and rotation quaternion (x, y, z, w), as geometry_msgs wants."""

    parent: str
    child: str
    xyz: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float]


@dataclass(frozen=True)
class MovingJoint:
    """One revolute joint for robot_state_publisher-style transforms: ``child`` in ``parent`` at angle q is
    ``origin`` followed by a rotation of q about ``axis`` (unit, child frame). ``index`` is its SDK index."""

    parent: str
    child: str
    index: int
    origin_xyz: np.ndarray
    origin_rot: np.ndarray
    axis: np.ndarray


@dataclass(frozen=True)
class RobotFrames:
    """Everything the bag and the live view need to draw the robot: the URDF text, the ``/joint_states`` names
    (SDK order), the fixed transforms (``/tf_static``: IMU and camera mounts, feet) and the moving joints."""

    urdf: str
    joint_names: list[str]
    static: list[Transform]
    moving: list[MovingJoint] = field(default_factory=list)

    def joint_transforms(self, q: np.ndarray) -> list[Transform]:
        """Each moving joint's child link in its parent at joint angles ``q`` (rad, SDK order)."""
        out = []
        for j in self.moving:
            rot = j.origin_rot @ _axis_angle(j.axis, float(q[j.index]))
            out.append(Transform(j.parent, j.child, _xyz(j.origin_xyz), _quat_xyzw(rot)))
        return out


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    x, y, z = axis
    c, s = math.cos(angle), math.sin(angle)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def _xyz(v: Any) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _quat_xyzw(rot: np.ndarray) -> tuple[float, float, float, float]:
    w, x, y, z = geometry.matrix_to_quat(rot)
    return (float(x), float(y), float(z), float(w))


def _rpy(rot: np.ndarray) -> tuple[float, float, float]:
    """URDF rpy (fixed axes x, y, z: R = Rz(yaw) Ry(pitch) Rx(roll)) of a rotation matrix."""
    pitch = math.asin(max(-1.0, min(1.0, -rot[2, 0])))
    if abs(rot[2, 0]) < 1 - 1e-9:
        roll = math.atan2(rot[2, 1], rot[2, 2])
        yaw = math.atan2(rot[1, 0], rot[0, 0])
    else:  # gimbal lock: put everything in yaw
        roll, yaw = 0.0, math.atan2(-rot[0, 1], rot[1, 1])
    return (roll, pitch, yaw)


def _fmt(values: Any) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)


def _origin(xyz: Any, rot: np.ndarray) -> str:
    return f'<origin xyz="{_fmt(xyz)}" rpy="{_fmt(_rpy(rot))}"/>'


def _geometry(kind: int, size: np.ndarray) -> str | None:
    import mujoco

    t = mujoco.mjtGeom
    if kind == t.mjGEOM_BOX:
        return f'<box size="{_fmt(2 * size[:3])}"/>'
    if kind == t.mjGEOM_SPHERE:
        return f'<sphere radius="{size[0]:.9g}"/>'
    if kind in (t.mjGEOM_CYLINDER, t.mjGEOM_CAPSULE):
        return f'<cylinder radius="{size[0]:.9g}" length="{2 * size[1]:.9g}"/>'
    return None


def urdf_from_mjcf(joints: JointLimits, xml: Path | None = None) -> str:
    """The URDF text of the Lite3 MJCF (default ``hal/sim/lite3.xml``), with ``joints``' torque and speed limits."""
    return _build(joints, xml)[0]


def _build(joints: JointLimits, xml: Path | None = None) -> tuple[str, list[MovingJoint], list[Transform]]:
    import mujoco

    from hal.sim.model import BASE_BODY, LITE3_XML

    model = mujoco.MjModel.from_xml_path(str(xml or LITE3_XML))
    name = lambda kind, i: mujoco.mj_id2name(model, kind, i)  # noqa: E731
    body_name = functools.partial(name, mujoco.mjtObj.mjOBJ_BODY)
    sdk_index = {n: i for i, n in enumerate(joints.names)}
    lines = ['<?xml version="1.0"?>', '<robot name="lite3">']
    moving: list[MovingJoint] = []
    fixed: list[Transform] = []
    base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, BASE_BODY)
    for b in range(base, model.nbody):
        link = body_name(b)
        lines.append(f"  <link name={quoteattr(link)}>")
        irot = geometry.quat_to_matrix(model.body_iquat[b])
        ixx, iyy, izz = model.body_inertia[b]
        lines += [
            "    <inertial>",
            f"      {_origin(model.body_ipos[b], irot)}",
            f'      <mass value="{model.body_mass[b]:.9g}"/>',
            f'      <inertia ixx="{ixx:.9g}" ixy="0" ixz="0" iyy="{iyy:.9g}" iyz="0" izz="{izz:.9g}"/>',
            "    </inertial>",
        ]
        for g in range(model.ngeom):
            if model.geom_bodyid[g] != b:
                continue
            shape = _geometry(int(model.geom_type[g]), model.geom_size[g])
            if shape is None:
                continue
            origin = _origin(model.geom_pos[g], geometry.quat_to_matrix(model.geom_quat[g]))
            rgba = _fmt(model.geom_rgba[g])
            gname = quoteattr(name(mujoco.mjtObj.mjOBJ_GEOM, g) or f"{link}_{g}")
            lines += [
                f"    <visual name={gname}>{origin}<geometry>{shape}</geometry>"
                f'<material name="{link}_{g}"><color rgba="{rgba}"/></material></visual>',
                f"    <collision name={gname}>{origin}<geometry>{shape}</geometry></collision>",
            ]
        lines.append("  </link>")
    for b in range(base + 1, model.nbody):
        parent, child = body_name(model.body_parentid[b]), body_name(b)
        rot = geometry.quat_to_matrix(model.body_quat[b])
        xyz = model.body_pos[b].copy()
        if model.body_jntnum[b] == 1:
            j = model.body_jntadr[b]
            sdk = name(mujoco.mjtObj.mjOBJ_JOINT, j)
            i = sdk_index[sdk]
            lo, hi = model.jnt_range[j]
            axis = model.jnt_axis[j] / np.linalg.norm(model.jnt_axis[j])
            lines += [
                f'  <joint name="{urdf_joint_name(sdk)}" type="revolute">',
                f'    <parent link="{parent}"/><child link="{child}"/>',
                f"    {_origin(xyz, rot)}",
                f'    <axis xyz="{_fmt(axis)}"/>',
                f'    <limit lower="{lo:.9g}" upper="{hi:.9g}" effort="{joints.torque_limit[i]:.9g}" '
                f'velocity="{joints.velocity_limit[i]:.9g}"/>',
                "  </joint>",
            ]
            moving.append(MovingJoint(parent, child, i, xyz, rot, axis))
        else:
            lines += [
                f'  <joint name="{child}_fixed" type="fixed">',
                f'    <parent link="{parent}"/><child link="{child}"/>',
                f"    {_origin(xyz, rot)}",
                "  </joint>",
            ]
            fixed.append(Transform(parent, child, _xyz(xyz), _quat_xyzw(rot)))
    lines.append("</robot>")
    return "\n".join(lines) + "\n", moving, fixed


def robot_frames(joints: JointLimits, mount: CameraMount) -> RobotFrames:
    """The URDF, the ``/joint_states`` names and the transforms for a profile's joints and camera mount (the
    calibrated mount when the profile layers one). The IMU frame is the MJCF's IMU site on the base."""
    key = repr((joints, mount))
    frames = _FRAMES.get(key)
    if frames is None:
        frames = _FRAMES[key] = _robot_frames(joints, mount)
    return frames


_FRAMES: dict[str, RobotFrames] = {}


def _robot_frames(joints: JointLimits, mount: CameraMount) -> RobotFrames:
    import mujoco

    from hal.sim.model import IMU_SITE, LITE3_XML, OPTICAL_FROM_BODY, mount_rotation

    urdf, moving, fixed = _build(joints, None)
    model = mujoco.MjModel.from_xml_path(str(LITE3_XML))
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, IMU_SITE)
    imu_rot = geometry.quat_to_matrix(model.site_quat[site])
    static = [
        Transform(BASE_FRAME, IMU_FRAME, _xyz(model.site_pos[site]), _quat_xyzw(imu_rot)),
        Transform(BASE_FRAME, CAMERA_FRAME, _xyz(mount.position), _quat_xyzw(mount_rotation(mount))),
        Transform(CAMERA_FRAME, OPTICAL_FRAME, (0.0, 0.0, 0.0), _quat_xyzw(OPTICAL_FROM_BODY)),
        *fixed,
    ]
    return RobotFrames(urdf, [urdf_joint_name(n) for n in joints.names], static, moving)
