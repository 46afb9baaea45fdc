"""Build the MuJoCo Lite3 model: ``hal/sim/lite3.xml`` plus the profile's camera frame, limits and the terrain.

:func:`build_model` is called once per trial, so it parses the XML once per process (a cached :class:`mujoco.MjSpec`)
and only copies and edits that spec. Names the rest of ``hal.sim`` relies on are module constants here.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from hal import geometry
from hal.description import RobotDescription
from hal.realsense.configuration import CameraMount

if TYPE_CHECKING:
    from hal.sim.terrain import Terrain

LITE3_XML = Path(__file__).resolve().with_name("lite3.xml")
BASE_BODY = "TORSO"
ROOT_JOINT = "root"
IMU_SITE = "imu"
CAMERA_NAME = "depth_camera"
HANG_EQUALITY = "hang"
FOOT_GEOMS = ("FL_foot", "FR_foot", "HL_foot", "HR_foot")
#: Geom groups: ray casting (the depth camera) sees only the terrain group.
TERRAIN_GROUP = 0
ROBOT_GROUP = 1
TERRAIN_CONTYPE, TERRAIN_CONAFFINITY = 1, 2
TERRAIN_RGBA = (0.55, 0.6, 0.65, 1.0)


@functools.cache
def _base_spec() -> mujoco.MjSpec:
    return mujoco.MjSpec.from_file(str(LITE3_XML))


def mount_rotation(mount: CameraMount) -> np.ndarray:
    """Rotation (3, 3) of the camera body frame (x forward, y left, z up) in the base frame:
    Rz(yaw) Ry(pitch) Rx(roll), with positive pitch tilting the view down."""
    r, p, y = (math.radians(a) for a in (mount.roll_deg, mount.pitch_deg, mount.yaw_deg))
    return geometry.rot_z(y) @ geometry.rot_y(p) @ geometry.rot_x(r)


#: Columns: the optical frame's axes (x right, y down, z forward; RealSense/OpenCV) in the camera body frame.
OPTICAL_FROM_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
#: Columns: a MuJoCo camera's axes (x right, y up, looking along -z) in the camera body frame.
MJCAMERA_FROM_BODY = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def optical_rotation(mount: CameraMount) -> np.ndarray:
    """Rotation (3, 3) whose columns are the optical axes (right, down, forward) in the base frame."""
    return mount_rotation(mount) @ OPTICAL_FROM_BODY




def build_model(
    profile: RobotDescription,
    terrain: Terrain | None = None,
    *,
    camera_mount: CameraMount | None = None,
    foot_friction: float | None = None,
) -> mujoco.MjModel:
    """The Lite3 on ``terrain`` (flat ground at z = 0 when None).

    Takes from ``profile``: physics step (``sim.physics_dt``), joint ranges and torque limits (SDK order, matched
    by joint name), foot friction (``sim.foot_friction`` unless ``foot_friction`` is given) and the camera mount
    (``camera.mount`` unless ``camera_mount`` is given), which becomes the MuJoCo camera ``depth_camera`` on the
    torso. Terrain geoms go in geom group 0 and collide with the robot only.
    """
    spec = _base_spec().copy()
    spec.option.timestep = profile.sim.physics_dt
    for i, name in enumerate(profile.joints.names):
        joint = spec.joint(name)
        actuator = spec.actuator(name)
        if joint is None or actuator is None:
            raise ValueError(f"lite3.xml has no joint/actuator named {name!r} (profile joints.names[{i}])")
        joint.range = [profile.joints.lower[i], profile.joints.upper[i]]
        actuator.forcerange = [-profile.joints.torque_limit[i], profile.joints.torque_limit[i]]
    friction = profile.sim.foot_friction if foot_friction is None else foot_friction
    for name in FOOT_GEOMS:  # the sliding coefficient only: torsional and rolling stay as lite3.xml gives them
        geom = spec.geom(name)
        geom.friction = [friction, geom.friction[1], geom.friction[2]]

    mount = camera_mount or profile.camera.mount
    spec.body(BASE_BODY).add_camera(
        name=CAMERA_NAME,
        pos=list(mount.position),
        quat=list(geometry.matrix_to_quat(mount_rotation(mount) @ MJCAMERA_FROM_BODY)),
        fovy=_fovy_deg(profile),
    )

    _add_terrain(spec.worldbody, terrain, friction)
    spec.worldbody.add_light(pos=[0.0, 0.0, 3.0], dir=[0.0, 0.0, -1.0], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    return spec.compile()


def build_terrain_model(terrain: Terrain | None, friction: float = 1.0) -> mujoco.MjModel:
    """The terrain alone (the same geoms :func:`build_model` adds): what the depth camera casts its rays against.
    Terrain is static, so this model needs no stepping; leaving the robot's geoms out halves the ray-casting cost."""
    spec = mujoco.MjSpec()
    _add_terrain(spec.worldbody, terrain, friction)
    return spec.compile()


def _add_terrain(world: mujoco.MjsBody, terrain: Terrain | None, friction: float) -> None:
    """Ground plane at ``terrain.ground_z`` (z = 0 without terrain) and the terrain's boxes, in geom group 0."""
    common = {
        "friction": [friction, 0.005, 0.0001],
        "contype": TERRAIN_CONTYPE,
        "conaffinity": TERRAIN_CONAFFINITY,
        "group": TERRAIN_GROUP,
        "rgba": list(TERRAIN_RGBA),
    }
    ground_z = 0.0 if terrain is None else terrain.ground_z
    world.add_geom(name="ground", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 0.05], pos=[0.0, 0.0, ground_z],
                   **common)  # fmt: skip
    for i, box in enumerate(terrain.boxes if terrain is not None else ()):
        world.add_geom(
            name=f"terrain_{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(box.half_size),
            pos=list(box.center),
            quat=[math.cos(box.pitch / 2), 0.0, math.sin(box.pitch / 2), 0.0],
            **common,
        )


def _fovy_deg(profile: RobotDescription) -> float:
    intr = profile.camera.intrinsics
    return math.degrees(2 * math.atan(intr.height / (2 * intr.fy)))


def joint_ids(model: mujoco.MjModel, names: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(qpos addresses, dof addresses, actuator ids) for joints ``names`` in the given (SDK) order, by name."""
    qadr, vadr, act = [], [], []
    for name in names:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        aid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
        if jid < 0 or aid < 0:
            raise ValueError(f"model has no joint/actuator named {name!r}")
        if model.actuator_trnid[aid, 0] != jid:
            raise ValueError(f"actuator {name!r} does not drive joint {name!r}")
        qadr.append(model.jnt_qposadr[jid])
        vadr.append(model.jnt_dofadr[jid])
        act.append(aid)
    return np.array(qadr), np.array(vadr), np.array(act)
