"""Geometry, written once for the whole program: rotations (matrices, roll/pitch/yaw, quaternions) and the Lite3's
leg kinematics (forward kinematics for stand heights, the vendor's sagittal crouch IK).

Rotation conventions: roll, pitch, yaw are intrinsic Z-Y-X angles in rad (``R = Rz(yaw) Ry(pitch) Rx(roll)``,
body to world); quaternions are unit, body to world, stored ``wxyz`` (MuJoCo) unless an ``order`` says ``xyzw``.
Every function takes arrays with any leading axes.

Frames: base frame x forward, y left, z up, origin at the torso centre (the URDF TORSO link). Joint angles are
radians in SDK order (per leg HipX, HipY, Knee; legs FL, FR, HL, HR). Geometry from the vendor URDF as written in
``hal/sim/lite3.xml``: hip joints at (+-0.1745, +-0.062, 0); thigh joint (0, +-0.09735, 0) from the hip; knee
(0, 0, -0.20) from the thigh joint; foot sphere centre (0, 0, -0.21012) from the knee, radius 0.022. HipX turns
about (-1, 0, 0), HipY and Knee about (0, -1, 0).
"""

from __future__ import annotations

import math

import numpy as np

LEGS = ("FL", "FR", "HL", "HR")
#: Hip joint origins in the base frame, SDK leg order.
HIP_OFFSETS = np.array([[0.1745, 0.062, 0.0], [0.1745, -0.062, 0.0], [-0.1745, 0.062, 0.0], [-0.1745, -0.062, 0.0]])
#: Thigh joint origin in the hip frame (y sign per leg).
THIGH_OFFSET_Y = np.array([0.09735, -0.09735, 0.09735, -0.09735])
THIGH_LENGTH = 0.20
SHANK_LENGTH = 0.21012
FOOT_RADIUS = 0.022
#: Half the length of the torso's collision box (0.5 m long in the vendor URDF), m.
TORSO_HALF_LENGTH = 0.25


def torso_line_xy(base_xy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """World x-y (..., 3, 2) of the torso's rear end, centre and front end along its heading (its collision box's
    length, level), from the base position ``base_xy`` (..., 2) m and heading ``yaw`` (...) rad.

    A fall by height is judged above the lowest terrain under these three points: a robot mid-climb over a step's
    edge, or astride a hurdle, has the obstacle's top under its centre and the ground it climbs from under its rear,
    and is no nearer falling than on the flat."""
    ahead = TORSO_HALF_LENGTH * np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)[..., None, :]
    return np.asarray(base_xy)[..., None, :] + np.array([-1.0, 0.0, 1.0])[:, None] * ahead


# ---------------------------------------------------------------------------------------------------- rotations
def rot_x(a: np.ndarray | float) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` by ``a`` rad about +x."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def rot_y(a: np.ndarray | float) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` by ``a`` rad about +y."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def rot_z(a: np.ndarray | float) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` by ``a`` rad about +z."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """Body-to-world rotation ``Rz(yaw) Ry(pitch) Rx(roll)`` for ``(..., 3)`` angles: ``(..., 3, 3)``."""
    rpy = np.asarray(rpy, dtype=np.float64)
    cr, sr = np.cos(rpy[..., 0]), np.sin(rpy[..., 0])
    cp, sp = np.cos(rpy[..., 1]), np.sin(rpy[..., 1])
    cy, sy = np.cos(rpy[..., 2]), np.sin(rpy[..., 2])
    r = np.empty((*rpy.shape[:-1], 3, 3))
    r[..., 0, 0] = cy * cp
    r[..., 0, 1] = cy * sp * sr - sy * cr
    r[..., 0, 2] = cy * sp * cr + sy * sr
    r[..., 1, 0] = sy * cp
    r[..., 1, 1] = sy * sp * sr + cy * cr
    r[..., 1, 2] = sy * sp * cr - cy * sr
    r[..., 2, 0] = -sp
    r[..., 2, 1] = cp * sr
    r[..., 2, 2] = cp * cr
    return r


def _wxyz(quat: np.ndarray, order: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    q = np.asarray(quat, dtype=np.float64)
    if order == "wxyz":
        w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    elif order == "xyzw":
        x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    else:
        raise ValueError(f"quaternion order must be 'wxyz' or 'xyzw', not {order!r}")
    norm = np.sqrt(w * w + x * x + y * y + z * z)
    return w / norm, x / norm, y / norm, z / norm


def quat_to_rpy(quat: np.ndarray, order: str = "wxyz") -> np.ndarray:
    """Roll, pitch, yaw ``(..., 3)`` in rad from body-to-world quaternions ``(..., 4)``.

    ``order`` is how the four numbers are stored: ``"wxyz"`` (MuJoCo) or ``"xyzw"`` (Isaac Gym, scipy).
    """
    w, x, y, z = _wxyz(quat, order)
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def rpy_to_quat(rpy: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` wxyz of roll, pitch, yaw ``(..., 3)`` in rad."""
    half = 0.5 * np.asarray(rpy, dtype=np.float64)
    cr, sr = np.cos(half[..., 0]), np.sin(half[..., 0])
    cp, sp = np.cos(half[..., 1]), np.sin(half[..., 1])
    cy, sy = np.cos(half[..., 2]), np.sin(half[..., 2])
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def quat_to_matrix(quat: np.ndarray, order: str = "wxyz") -> np.ndarray:
    """Body-to-world rotation matrices ``(..., 3, 3)`` of quaternions ``(..., 4)``."""
    w, x, y, z = _wxyz(quat, order)
    r = np.empty((*np.shape(w), 3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(4,)`` wxyz (w >= 0) of one rotation matrix ``(3, 3)`` (Shepperd's method)."""
    r = np.asarray(r, dtype=np.float64)
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    return q if q[0] >= 0 else -q


def rotation_vector(r: np.ndarray) -> np.ndarray:
    """Axis times angle (rad) of rotation matrices ``r`` ``(..., 3, 3)`` (the matrix logarithm)."""
    r = np.asarray(r, dtype=np.float64)
    trace = np.trace(r, axis1=-2, axis2=-1)
    angle = np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))
    skew = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], axis=-1)
    sin = np.sin(angle)
    small = sin < 1e-9
    factor = np.where(small, 0.5, angle / (2.0 * np.where(small, 1.0, sin)))
    return skew * factor[..., None]


# ---------------------------------------------------------------------------------------------- leg kinematics


def foot_positions(q: np.ndarray) -> np.ndarray:
    """Foot sphere centres (..., 4, 3) in the base frame for joint angles ``q`` (..., 12) in SDK order."""
    q = np.asarray(q, dtype=np.float64)
    shape = q.shape[:-1]
    legs = q.reshape(-1, 3)  # every leg of every robot, as rows
    offsets = np.tile(HIP_OFFSETS, (len(legs) // 4, 1))
    # Axes (-1,0,0) and (0,-1,0): a rotation by +a about them is a rotation by -a about +x / +y.
    r_hip = rot_x(-legs[:, 0])
    r_thigh = r_hip @ rot_y(-legs[:, 1])
    r_shank = r_hip @ rot_y(-(legs[:, 1] + legs[:, 2]))
    thigh = np.zeros((len(legs), 3))
    thigh[:, 1] = np.tile(THIGH_OFFSET_Y, len(legs) // 4)
    knee = offsets + np.einsum("lij,lj->li", r_hip, thigh) + r_thigh @ np.array([0.0, 0.0, -THIGH_LENGTH])
    return (knee + r_shank @ np.array([0.0, 0.0, -SHANK_LENGTH])).reshape(*shape, 4, 3)


def knee_positions(q: np.ndarray) -> np.ndarray:
    """Knee joint positions (4, 3) in the base frame."""
    q = np.asarray(q, dtype=np.float64).reshape(4, 3)
    r_hip = rot_x(-q[:, 0])
    r_thigh = r_hip @ rot_y(-q[:, 1])
    thigh = np.zeros((4, 3))
    thigh[:, 1] = THIGH_OFFSET_Y
    return HIP_OFFSETS + np.einsum("lij,lj->li", r_hip, thigh) + r_thigh @ np.array([0.0, 0.0, -THIGH_LENGTH])


def stand_height(q: np.ndarray) -> float:
    """Base height above flat ground (m) with the body level and the lowest foot sphere touching the ground."""
    return float(-foot_positions(q)[:, 2].min() + FOOT_RADIUS)


def rest_height(q: np.ndarray, belly_z: float = -0.05) -> float:
    """Base height (m) at which the lowest of feet, knees and torso bottom (``belly_z`` in the base frame) touches
    flat ground with the body level: where a folded (lying) robot rests."""
    lowest = min(foot_positions(q)[:, 2].min() - FOOT_RADIUS, knee_positions(q)[:, 2].min() - 0.015, belly_z)
    return float(-lowest)


def sagittal_leg_ik(height: float, l1: float = THIGH_LENGTH, l2: float = SHANK_LENGTH) -> tuple[float, float]:
    """(HipY, Knee) in rad that put the foot (joint-to-foot-centre) ``height`` m straight below the thigh joint.

    The vendor's stand-up IK: HipY = -acos((l1^2 + h^2 - l2^2) / (2 h l1)), Knee = pi - acos((l1^2 + l2^2 - h^2) /
    (2 l1 l2)). ``height`` must lie in (|l1 - l2|, l1 + l2).
    """
    if not abs(l1 - l2) < height < l1 + l2:
        raise ValueError(f"height {height} m is outside the reachable range ({abs(l1 - l2)}, {l1 + l2})")
    hip_y = -math.acos((l1**2 + height**2 - l2**2) / (2 * height * l1))
    knee = math.pi - math.acos((l1**2 + l2**2 - height**2) / (2 * l1 * l2))
    return hip_y, knee


def crouch_pose(body_height: float, l1: float = THIGH_LENGTH, l2: float = SHANK_LENGTH) -> np.ndarray:
    """12-joint SDK-order pose (HipX 0) whose feet lie ``body_height`` m below the thigh joints (the vendor crouch)."""
    hip_y, knee = sagittal_leg_ik(body_height, l1, l2)
    return np.tile([0.0, hip_y, knee], 4)


#: Folded pose of a robot lying on its belly (legs tucked, inside the soft joint limits).
LYING_POSE = np.tile([0.0, -1.5, 2.7], 4)
