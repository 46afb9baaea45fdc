"""Build the MuJoCo Lite3 model: ``hal/sim/lite3.xml`` (or a user's MJCF of the Lite3, adapted) plus the profile's
camera frame, limits, drive parameters and the terrain.

`build_model` is called once per trial, so it parses the XML once per process (a cached `mujoco.MjSpec`)
and only copies and edits that spec. Names the rest of ``hal.sim`` relies on are module constants here.

Other MJCF models of the Lite3 (`ModelSource`) are brought to the same conventions by `adapt_spec`:
joints matched by SDK name with or without a ``_joint`` suffix and renamed to it, the model's actuators and sensors
replaced by the project's PD drive and IMU sensors, the base, IMU and feet found by name (or named by the user),
the free joint, hang weld and collision groups set as in ``lite3.xml``; the model's own joint properties (armature,
damping, friction loss), masses, geometry and solver options are kept. Applied to ``lite3.xml`` it changes nothing
(the compiled model is identical), which is why ``sim-check --model hal/sim/lite3.xml`` reproduces the default run.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from hal import geometry
from hal.description import RobotDescription
from hal.realsense.configuration import CameraMount
from hal.types import NUM_JOINTS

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
#: MuJoCo's ``mjMINVAL`` (double precision build): its ray tests' threshold on a ray's component along an axis.
MJ_MINVAL = 1e-15
_IDENTITY_MAT = np.eye(3).reshape(-1)


def geom_visible(model: mujoco.MjModel, g: int) -> bool:
    """What ``mj_ray`` and ``mj_multiRay`` see of geom ``g``: its alpha (its material's where it has one) not 0."""
    mat = model.geom_matid[g]
    alpha = model.geom_rgba[g, 3] if mat < 0 else model.mat_rgba[mat, 3]
    return bool(alpha != 0)


def infinite_level_visible_plane(model: mujoco.MjModel, data: mujoco.MjData, g: int) -> bool:
    """Geom ``g`` (a plane) is infinite (size 0 x 0), visible and unrotated in ``data`` (``mj_kinematics``'s)."""
    if model.geom_size[g, 0] > 0 or model.geom_size[g, 1] > 0:
        return False
    return geom_visible(model, g) and bool(np.array_equal(data.geom_xmat[g], _IDENTITY_MAT))


LEGS = ("FL", "FR", "HL", "HR")
#: Names a base body goes by in public quadruped models (compared without case), after the project's own.
BASE_NAMES = (BASE_BODY, "trunk", "base", "base_link", "torso", "body")
IMU_NAMES = (IMU_SITE, "imu_link", "imu_site", "imu_frame")
#: Torque limit (N m) of an adapted model's actuator where the model gave none (the profile's replaces it).
UNLIMITED_TORQUE = 1e4
#: Actuator settings of the PD drive (SimRobot rewrites gainprm/biasprm/ctrl per command; see lite3.xml).
_DRIVE = {"gaintype": mujoco.mjtGain.mjGAIN_FIXED, "biastype": mujoco.mjtBias.mjBIAS_AFFINE}


@dataclass(frozen=True)
class ModelNames:
    """Where a user's MJCF keeps the parts SimRobot needs; None: found by name (see `adapt_spec`).
    ``imu`` is a site or a body; each foot a geom or a body (its first colliding geom), in FL, FR, HL, HR order."""

    base: str | None = None
    imu: str | None = None
    feet: tuple[str, str, str, str] | None = None

    def __post_init__(self) -> None:
        if self.feet is not None and len(self.feet) != len(LEGS):
            raise ValueError(f"feet: expected {len(LEGS)} names (FL, FR, HL, HR), got {len(self.feet)}")


@dataclass(frozen=True)
class ModelSource:
    """An MJCF model of the Lite3 to simulate instead of ``lite3.xml`` (meshes allowed, relative to the file)."""

    path: str
    names: ModelNames = field(default_factory=ModelNames)

    @property
    def label(self) -> str:
        return Path(self.path).name


@dataclass
class Adaptation:
    """What `adapt_spec` found and changed in a model, for the user to read."""

    path: str
    joints: dict[str, str]  #: SDK name -> the model's joint name
    base: str
    imu: str
    feet: list[str]
    camera: str  #: "model" (the model's own ``depth_camera``) or "profile" (placed from the profile)
    replaced_actuators: list[str]
    removed_sensors: int
    removed_world_geoms: list[str]
    other_joints: list[str]
    notes: list[str] = field(default_factory=list)


class ModelError(ValueError):
    """A model that cannot be brought to the project's conventions; the message names the file and the part."""


@functools.cache
def _base_spec() -> mujoco.MjSpec:
    return mujoco.MjSpec.from_file(str(LITE3_XML))


@functools.cache
def _adapted(source: ModelSource, joint_names: tuple[str, ...]) -> tuple[mujoco.MjSpec, Adaptation]:
    return adapt_spec(source, joint_names)


def _find(items: Any, wanted: tuple[str, ...]) -> Any:
    """The first of ``items`` whose name equals one of ``wanted`` (case-insensitive, in ``wanted`` order)."""
    by_name = {it.name.lower(): it for it in items if it.name}
    return next((by_name[w.lower()] for w in wanted if w.lower() in by_name), None)


def _subtree(body: mujoco.MjsBody) -> list[mujoco.MjsBody]:
    out, stack = [], [body]
    while stack:
        b = stack.pop()
        out.append(b)
        stack.extend(b.bodies)
    return out


def _colliding(geom: mujoco.MjsGeom) -> bool:
    return bool(geom.contype or geom.conaffinity)


def adapt_spec(source: ModelSource, joint_names: tuple[str, ...]) -> tuple[mujoco.MjSpec, Adaptation]:
    """Load ``source`` and bring it to ``lite3.xml``'s conventions (module docstring); raises `ModelError`.

    ``joint_names`` are the SDK names in SDK order (the profile's); the model's joints are renamed to them and the
    drive's actuators are added in that order.
    """
    where = source.path
    try:
        spec = mujoco.MjSpec.from_file(str(source.path))
    except Exception as exc:
        raise ModelError(f"{where}: not a loadable MJCF model ({str(exc).strip().splitlines()[0]})") from None
    names = source.names

    renamed: dict[mujoco.mjtObj, dict[str, str]] = {}

    def rename(elem: Any, kind: mujoco.mjtObj, new: str) -> None:
        if elem.name and elem.name != new:
            renamed.setdefault(kind, {})[elem.name] = new
        elem.name = new

    # joints: SDK name, or SDK name + "_joint"
    joints: dict[str, str] = {}
    for sdk in joint_names:
        joint = _find(spec.joints, (sdk, f"{sdk}_joint"))
        if joint is None:
            raise ModelError(f"{where}: no joint named {sdk!r} or {sdk + '_joint'!r}")
        joints[sdk] = joint.name
        rename(joint, mujoco.mjtObj.mjOBJ_JOINT, sdk)
    # base: the named body, a usual name, or the body holding the free joint
    if names.base is not None:
        base = spec.body(names.base)
        if base is None:
            raise ModelError(f"{where}: no body named {names.base!r} (--base-body)")
    else:
        free = [j for j in spec.joints if j.type == mujoco.mjtJoint.mjJNT_FREE]
        base = _find(spec.bodies, BASE_NAMES) or (free[0].parent if free else None)
        if base is None:
            raise ModelError(f"{where}: no base body found (named {', '.join(BASE_NAMES)}): give --base-body")
    base_name = base.name
    rename(base, mujoco.mjtObj.mjOBJ_BODY, BASE_BODY)
    free = [j for j in base.joints if j.type == mujoco.mjtJoint.mjJNT_FREE]
    if free:
        rename(free[0], mujoco.mjtObj.mjOBJ_JOINT, ROOT_JOINT)
    else:
        base.add_freejoint(name=ROOT_JOINT)
    robot = _subtree(base)
    in_robot = {b.name for b in robot}
    sdk_joints = set(joint_names) | {ROOT_JOINT}
    other_joints = [j.name or "<unnamed>" for b in robot for j in b.joints if j.name not in sdk_joints]
    # feet: geoms (renamed to FL_foot, ...) in the base's subtree
    feet: list[str] = []
    for i, (leg, foot_name) in enumerate(zip(LEGS, FOOT_GEOMS)):
        given = names.feet[i] if names.feet is not None else None
        geom = _foot_geom(spec, robot, leg, given)
        if geom is None:
            what = f"{given!r} (--foot {leg}=...)" if given else f"{foot_name!r}"
            raise ModelError(f"{where}: no foot geom or body {what} with a colliding geom: give --foot {leg}=NAME")
        feet.append(geom.name or f"<{geom.parent.name} geom>")
        rename(geom, mujoco.mjtObj.mjOBJ_GEOM, foot_name)
    # IMU: a site, a body (a site is added at its origin), or the base origin
    imu_site, imu_name = _imu_site(spec, robot, names.imu, where)
    rename(imu_site, mujoco.mjtObj.mjOBJ_SITE, IMU_SITE)
    # collision groups as in lite3.xml: robot geoms contype 2 / conaffinity 1 in group ROBOT_GROUP
    for body in robot:
        for geom in body.geoms:
            if _colliding(geom):
                geom.contype, geom.conaffinity, geom.group = 2, 1, ROBOT_GROUP
            elif geom.group == TERRAIN_GROUP:
                geom.group = 2  # visual only: out of the terrain group
    removed_world = [g.name or f"<{g.type.name}>" for g in spec.worldbody.geoms]
    for geom in list(spec.worldbody.geoms):
        spec.delete(geom)  # the model's floor: the terrain is the project's
    # drive and sensors: the project's, in SDK order
    replaced = [a.name or "<unnamed>" for a in spec.actuators]
    own_limit: dict[str, float] = {}  # the model's torque limit per SDK joint, where its actuator had one
    for actuator in list(spec.actuators):
        target = renamed.get(mujoco.mjtObj.mjOBJ_JOINT, {}).get(actuator.target, actuator.target)
        if actuator.trntype == mujoco.mjtTrn.mjTRN_JOINT and actuator.forcerange[1] > 0:
            own_limit[target] = float(actuator.forcerange[1])
        spec.delete(actuator)
    removed_sensors = 0
    for sensor in list(spec.sensors):
        refers_to_actuator = mujoco.mjtObj.mjOBJ_ACTUATOR in (sensor.objtype, sensor.reftype)
        if refers_to_actuator or (sensor.name in _IMU_SENSORS and not _is_imu_sensor(sensor)):
            spec.delete(sensor)
            removed_sensors += 1
    for key in list(spec.keys):
        spec.delete(key)  # keyframes sized for the model's own joints and actuators
    for sdk in joint_names:
        limit = own_limit.get(sdk, UNLIMITED_TORQUE)  # build_model sets the profile's
        spec.add_actuator(
            name=sdk, target=sdk, trntype=mujoco.mjtTrn.mjTRN_JOINT, forcelimited=mujoco.mjtLimited.mjLIMITED_TRUE,
            forcerange=[-limit, limit], gainprm=[0.0] * 10, biasprm=[0.0] * 10, **_DRIVE,
        )  # fmt: skip
    _fix_references(spec, renamed)
    present = {s.name for s in spec.sensors}
    for name, kind in _IMU_SENSORS.items():
        if name not in present:
            spec.add_sensor(name=name, type=kind, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=IMU_SITE)
    if spec.equality(HANG_EQUALITY) is None:
        spec.add_equality(name=HANG_EQUALITY, type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                          name1=BASE_BODY, active=False)  # fmt: skip
    camera = "model" if spec.camera(CAMERA_NAME) is not None else "profile"
    notes = [] if in_robot >= {BASE_BODY} else ["base outside the robot tree"]
    adaptation = Adaptation(
        path=str(source.path), joints=joints, base=base_name, imu=imu_name, feet=feet, camera=camera,
        replaced_actuators=replaced, removed_sensors=removed_sensors, removed_world_geoms=removed_world,
        other_joints=other_joints, notes=notes,
    )  # fmt: skip
    return spec, adaptation


#: The IMU sensors SimRobot reads, on the site IMU_SITE.
_IMU_SENSORS = {
    "imu_gyro": mujoco.mjtSensor.mjSENS_GYRO,
    "imu_acc": mujoco.mjtSensor.mjSENS_ACCELEROMETER,
    "imu_quat": mujoco.mjtSensor.mjSENS_FRAMEQUAT,
}


def _is_imu_sensor(sensor: Any) -> bool:
    return sensor.type == _IMU_SENSORS.get(sensor.name) and sensor.objname == IMU_SITE


def _fix_references(spec: mujoco.MjSpec, renamed: dict[mujoco.mjtObj, dict[str, str]]) -> None:
    """Point sensors, equalities, contact pairs and exclusions at the renamed bodies, joints, geoms and sites
    (an MjSpec keeps references as names)."""

    def new(kind: Any, name: str) -> str:
        return renamed.get(kind, {}).get(name, name)

    obj = mujoco.mjtObj
    for sensor in spec.sensors:
        sensor.objname = new(sensor.objtype, sensor.objname)
        sensor.refname = new(sensor.reftype, sensor.refname)
    for eq in spec.equalities:
        eq.name1, eq.name2 = new(eq.objtype, eq.name1), new(eq.objtype, eq.name2)
    for pair in spec.pairs:
        pair.geomname1, pair.geomname2 = new(obj.mjOBJ_GEOM, pair.geomname1), new(obj.mjOBJ_GEOM, pair.geomname2)
    for ex in spec.excludes:
        ex.bodyname1, ex.bodyname2 = new(obj.mjOBJ_BODY, ex.bodyname1), new(obj.mjOBJ_BODY, ex.bodyname2)


def _foot_geom(spec: mujoco.MjSpec, robot: list[mujoco.MjsBody], leg: str, given: str | None) -> Any:
    """A leg's foot: the geom named ``given`` or ``<leg>_foot``, else the first colliding geom of the body of that
    name (case-insensitive), searched in the robot's bodies."""
    wanted = (given,) if given else (f"{leg}_foot",)
    geoms = [g for b in robot for g in b.geoms]
    geom = _find(geoms, wanted)
    if geom is not None:
        return geom
    body = _find(robot, wanted)
    if body is None:
        return None
    return next((g for g in body.geoms if _colliding(g)), None)


def _imu_site(spec: mujoco.MjSpec, robot: list[mujoco.MjsBody], given: str | None, where: str) -> tuple[Any, str]:
    wanted = (given,) if given else IMU_NAMES
    site = _find([s for b in robot for s in b.sites], wanted)
    if site is not None:
        return site, site.name
    body = _find(robot, wanted)
    if body is not None:
        return body.add_site(pos=[0.0, 0.0, 0.0], group=ROBOT_GROUP), f"{body.name} (body)"
    if given:
        raise ModelError(f"{where}: no site or body named {given!r} (--imu)")
    base = spec.body(BASE_BODY)
    return base.add_site(pos=[0.0, 0.0, 0.0], group=ROBOT_GROUP), f"{BASE_BODY} origin (no IMU frame in the model)"


def model_spec(profile: RobotDescription, source: ModelSource | None = None) -> mujoco.MjSpec:
    """A private copy of the robot's spec before the profile's edits: ``lite3.xml`` or ``source`` adapted."""
    if source is None:
        return _base_spec().copy()
    return _adapted(source, tuple(profile.joints.names))[0].copy()


def adaptation(profile: RobotDescription, source: ModelSource) -> Adaptation:
    """What adapting ``source`` found and changed (cached with the spec)."""
    return _adapted(source, tuple(profile.joints.names))[1]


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
    return _optical_rotation(float(mount.roll_deg), float(mount.pitch_deg), float(mount.yaw_deg)).copy()


@functools.lru_cache(maxsize=64)
def _optical_rotation(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    # Cached: the simulated camera asks for its mount's rotation every frame, and building it from three
    # elementary rotations costs a quarter of a frame's ray casting (a pitch-noise camera draws a new one a frame).
    mount = CameraMount(position=[0.0, 0.0, 0.0], pitch_deg=pitch_deg, roll_deg=roll_deg, yaw_deg=yaw_deg)
    return mount_rotation(mount) @ OPTICAL_FROM_BODY




def build_model(
    profile: RobotDescription,
    terrain: Terrain | None = None,
    *,
    camera_mount: CameraMount | None = None,
    foot_friction: float | None = None,
    source: ModelSource | None = None,
) -> mujoco.MjModel:
    """`build_spec` compiled."""
    return build_spec(profile, terrain, camera_mount=camera_mount, foot_friction=foot_friction, source=source).compile()


def build_spec(
    profile: RobotDescription,
    terrain: Terrain | None = None,
    *,
    camera_mount: CameraMount | None = None,
    foot_friction: float | None = None,
    source: ModelSource | None = None,
) -> mujoco.MjSpec:
    """The spec of the Lite3 (``lite3.xml``, or ``source`` adapted by `adapt_spec`) on ``terrain`` (flat ground
    at z = 0 when None), before compiling (training edits its terrain geoms and compiles it again).

    Takes from ``profile``: physics step (``sim.physics_dt``), joint ranges and torque limits (SDK order, matched
    by joint name), the drive's joint properties where the profile sets them (``sim.joint_armature``,
    ``joint_damping``, ``joint_frictionloss``; otherwise the model's own), foot friction (``sim.foot_friction``
    unless ``foot_friction`` is given) and the camera mount (``camera.mount`` unless ``camera_mount`` is given),
    which becomes the MuJoCo camera ``depth_camera`` on the torso unless the model has its own. Terrain geoms go in
    geom group 0 and collide with the robot only.
    """
    spec = model_spec(profile, source)
    spec.option.timestep = profile.sim.physics_dt
    properties = profile.sim.joint_properties
    for i, name in enumerate(profile.joints.names):
        joint = spec.joint(name)
        actuator = spec.actuator(name)
        if joint is None or actuator is None:
            raise ValueError(f"the model has no joint/actuator named {name!r} (profile joints.names[{i}])")
        joint.range = [profile.joints.lower[i], profile.joints.upper[i]]
        actuator.forcerange = [-profile.joints.torque_limit[i], profile.joints.torque_limit[i]]
        for attr, values in properties.items():
            if attr == "damping":  # MuJoCo 4: [linear, and higher-order terms the model keeps]
                joint.damping = [values[i], *list(joint.damping)[1:]]
            else:
                setattr(joint, attr, values[i])
    friction = profile.sim.foot_friction if foot_friction is None else foot_friction
    for name in FOOT_GEOMS:  # the sliding coefficient only: torsional and rolling stay as lite3.xml gives them
        geom = spec.geom(name)
        geom.friction = [friction, geom.friction[1], geom.friction[2]]

    mount = camera_mount or profile.camera.mount
    if spec.camera(CAMERA_NAME) is None:
        spec.body(BASE_BODY).add_camera(
            name=CAMERA_NAME,
            pos=list(mount.position),
            quat=list(geometry.matrix_to_quat(mount_rotation(mount) @ MJCAMERA_FROM_BODY)),
            fovy=_fovy_deg(profile),
        )

    _add_terrain(spec.worldbody, terrain, friction)
    spec.worldbody.add_light(pos=[0.0, 0.0, 3.0], dir=[0.0, 0.0, -1.0], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    return spec


def build_terrain_model(terrain: Terrain | None, friction: float = 1.0) -> mujoco.MjModel:
    """The terrain alone (the same geoms `build_model` adds): what the depth camera casts its rays against.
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


def model_facts(profile: RobotDescription, source: ModelSource | None = None) -> dict[str, Any]:
    """The physical facts of a model as its file gives them (adapted, before the profile's edits), for comparing
    models: masses (kg), per joint (SDK order) armature (kg m^2), damping (N m s/rad), friction loss (N m) and range
    (rad), thigh and shank lengths (m, mean over legs), foot shape, size and friction, integrator and time step."""
    m = model_spec(profile, source).compile()
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in profile.joints.names]
    dof = [int(m.jnt_dofadr[j]) for j in jid]
    anchors = d.xanchor[jid].reshape(len(LEGS), 3, 3)  # leg, (hip x, hip y, knee), xyz
    foot_ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in FOOT_GEOMS]
    feet = d.geom_xpos[foot_ids]
    foot = foot_ids[0]
    return {
        "mass_kg": round(float(m.body_mass.sum()), 6),
        "base_mass_kg": round(float(m.body_mass[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, BASE_BODY)]), 6),
        "armature": [round(float(m.dof_armature[i]), 6) for i in dof],
        "damping": [round(float(m.dof_damping[i]), 6) for i in dof],
        "frictionloss": [round(float(m.dof_frictionloss[i]), 6) for i in dof],
        "range": [[round(float(lo), 6), round(float(hi), 6)] for lo, hi in m.jnt_range[jid]],
        "torque_limit": [round(float(hi), 6) for hi in m.actuator_forcerange[:NUM_JOINTS, 1]],
        "thigh_length_m": round(float(np.linalg.norm(anchors[:, 2] - anchors[:, 1], axis=1).mean()), 6),
        "shank_length_m": round(float(np.linalg.norm(feet - anchors[:, 2], axis=1).mean()), 6),
        "foot_shape": mujoco.mjtGeom(int(m.geom_type[foot])).name.removeprefix("mjGEOM_").lower(),
        "foot_size_m": round(foot_bottom_offset(m, foot), 6),
        "foot_friction": round(float(m.geom_friction[foot, 0]), 6),
        "integrator": mujoco.mjtIntegrator(int(m.opt.integrator)).name.removeprefix("mjINT_").lower(),
        "timestep_s": float(m.opt.timestep),
    }


def foot_bottom_offset(model: mujoco.MjModel, geom_id: int) -> float:
    """How far below its centre a foot geom reaches (m): the radius of a sphere or capsule, a box's half height,
    otherwise the half height of the geom's bounding box (a mesh foot)."""
    kind = int(model.geom_type[geom_id])
    if kind in (int(mujoco.mjtGeom.mjGEOM_SPHERE), int(mujoco.mjtGeom.mjGEOM_CAPSULE)):
        return float(model.geom_size[geom_id, 0])
    if kind == int(mujoco.mjtGeom.mjGEOM_BOX):
        return float(model.geom_size[geom_id, 2])
    return float(model.geom_aabb[geom_id, 5])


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
