"""Record a run as a ROS 2 bag (rosbags; MCAP storage by default, sqlite3 on request) that Foxglove and PlotJuggler
open directly.

The control loop never waits on the disk: every ``write_*`` method copies the few arrays it needs, appends one tuple
to a bounded in-memory queue and returns (a few microseconds). A background thread turns the tuples into ROS
messages, serialises them (CDR) and writes them. When the queue is full the newest item is dropped and counted
(``stats.dropped``), never waited for.

Topics (standard message types where ROS has one, stamps in seconds of the process clock, SDK joint order):

================================  ==============================  ==================================================
``/joint_states``                 sensor_msgs/JointState          q (rad), dq (rad/s), tau (Nm), with joint names
``/imu``                          sensor_msgs/Imu                 orientation from rpy, gyro (rad/s), acc (m/s^2)
``/camera/depth/image_raw``       sensor_msgs/Image 16UC1         raw z16 (units of ``depth_scale`` m, 0 = none)
``/camera/depth/camera_info``     sensor_msgs/CameraInfo          pinhole intrinsics of that image
``/pie/depth_input``              sensor_msgs/Image 32FC1         newest frame of the network's depth input
``/cmd_vel``                      geometry_msgs/Twist             velocity command vx, vy (m/s), wz (rad/s)
``/pie/joint_command``            pie_msgs/JointCommand           targets q, dq, tau_ff, kp, kd actually sent
``/pie/policy_step``              pie_msgs/PolicyStep             action (policy order), v_hat, foot clearance,
                                                                  height map, latency (s), depth frame age (s)
``/pie/controller_mode``          pie_msgs/ControllerMode         state-machine transitions with the reason
``/pie/safety_event``             pie_msgs/SafetyEvent            what the safety guard did and why
``/pie/loop_timing``              pie_msgs/LoopTiming             time per part of each period, period error (s)
``/ground_truth/odom``             nav_msgs/Odometry               simulation only: base pose (world), twist (body)
``/pie/ground_truth``             pie_msgs/GroundTruth            simulation only: pose, velocities, true foot
                                                                  clearance and height map, terrain height, contact
``/pie/trial_info``               pie_msgs/TrialInfo              trial metadata; first at the start (outcome
                                                                  empty), again at the end with the outcome
================================  ==============================  ==================================================

The ``pie_msgs`` definitions are registered with rosbags' type system and stored in the bag, so any reader decodes
them without this package. The trial metadata is also written into ``metadata.yaml`` (``custom_data``).

Crash safety (MCAP): the pending chunk is closed and flushed to the operating system whenever it spans
``flush_period_s`` of message time or of wall time, so a process killed with SIGKILL loses at most about that much
(plus what was still queued); :func:`pie_deploy.recording.bag.recover` reads such a bag back. Ctrl-C is handled by the
caller closing the recorder (``with Recorder(...)``), which drains the queue and writes the index.
"""

from __future__ import annotations

import contextlib
import json
import math
import shutil
import struct
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.errors import WriterError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from hal.geometry import rpy_to_quat
from hal.types import DepthFrame, JointCommand, RobotState
from pie_deploy.errors import UserError
from pie_deploy.policy.card import HeightMapSpec

# ---- project message types -----------------------------------------------------------------------------------

PIE_MSGS: dict[str, str] = {
    "pie_msgs/msg/PolicyStep": """\
# One policy step. action is the raw network output in policy joint order (before scale and clip).
std_msgs/Header header
uint32 step
float32[] action
float32[] v_hat
float32[] foot_clearance
float32[] height_map
# inference latency (s) and the age of the newest depth frame the network saw (s, NaN for blind policies)
float64 latency
float64 depth_age
bool depth_changed
""",
    "pie_msgs/msg/JointCommand": """\
# Per-joint PD command as sent to the drives: tau = kp (position - q) + kd (velocity - dq) + effort.
std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
float64[] kp
float64[] kd
""",
    "pie_msgs/msg/ControllerMode": """\
std_msgs/Header header
string mode
string previous
string reason
""",
    "pie_msgs/msg/SafetyEvent": """\
std_msgs/Header header
string kind
string detail
""",
    "pie_msgs/msg/GroundTruth": """\
# Simulator truth. pose in the world frame; velocities in m/s and rad/s in the named frames.
std_msgs/Header header
geometry_msgs/Pose pose
geometry_msgs/Vector3 linear_velocity_world
geometry_msgs/Vector3 linear_velocity_body
geometry_msgs/Vector3 angular_velocity_body
# foot height above the terrain below it (m, FL FR HL HR) and the height map on the card's grid
float32[] foot_clearance
float32[] height_map
# terrain height directly below the base (m, world z)
float64 terrain_height
bool body_collision
""",
    "pie_msgs/msg/LoopTiming": """\
# Wall-clock seconds spent in each part of one control period; period_error is wake-up minus deadline.
std_msgs/Header header
float64 read
float64 depth
float64 observation
float64 policy
float64 guard
float64 send
float64 compute
float64 period_error
""",
    "pie_msgs/msg/TrialInfo": """\
# Trial metadata. outcome is empty while the trial runs, then success, failure or aborted.
std_msgs/Header header
string robot
string scenario
string terrain
int32 level
int64 seed
string policy
string policy_sha256
string card_json
string profile_json
string tool_version
string outcome
string reason
float64 duration
float64 distance
float64 terminated_level
string extra_json
""",
}

TOPICS: dict[str, str] = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/imu": "sensor_msgs/msg/Imu",
    "/camera/depth/image_raw": "sensor_msgs/msg/Image",
    "/camera/depth/camera_info": "sensor_msgs/msg/CameraInfo",
    "/pie/depth_input": "sensor_msgs/msg/Image",
    "/cmd_vel": "geometry_msgs/msg/Twist",
    "/pie/joint_command": "pie_msgs/msg/JointCommand",
    "/pie/policy_step": "pie_msgs/msg/PolicyStep",
    "/pie/controller_mode": "pie_msgs/msg/ControllerMode",
    "/pie/safety_event": "pie_msgs/msg/SafetyEvent",
    "/pie/loop_timing": "pie_msgs/msg/LoopTiming",
    "/ground_truth/odom": "nav_msgs/msg/Odometry",
    "/pie/ground_truth": "pie_msgs/msg/GroundTruth",
    "/pie/trial_info": "pie_msgs/msg/TrialInfo",
}

#: Topics whose last message a late subscriber should get (transient local, like a latched ROS 1 topic).
LATCHED_TOPICS = ("/pie/trial_info", "/camera/depth/camera_info")


def make_typestore() -> Typestore:
    """ROS 2 Humble types plus the ``pie_msgs`` definitions."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in PIE_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


# ---- what the recorder is given ------------------------------------------------------------------------------


@dataclass
class TrialInfo:
    """Trial metadata stored in the bag. ``outcome`` is "" while running, then "success", "failure" or "aborted".

    ``terminated_level`` is the level at which a column trial (Table III protocol) ended; NaN for a single-level
    trial. ``distance`` is the progress along the track (m).
    """

    robot: str = "sim"
    scenario: str = ""
    terrain: str = ""
    level: int = 0
    seed: int = 0
    policy: str = ""
    policy_sha256: str = ""
    card_json: str = ""
    profile_json: str = ""
    tool_version: str = ""
    outcome: str = ""
    reason: str = ""
    duration: float = 0.0
    distance: float = 0.0
    terminated_level: float = math.nan
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class GroundTruthSample:
    """What the simulator knows, for estimator errors afterwards. World frame z up; quaternion w, x, y, z."""

    base_pos: np.ndarray
    base_quat_wxyz: np.ndarray
    lin_vel_world: np.ndarray
    lin_vel_body: np.ndarray
    ang_vel_body: np.ndarray
    foot_clearance: np.ndarray
    height_map: np.ndarray | None = None
    terrain_height: float = math.nan
    body_collision: bool = False


#: World (N, 2) x, y points -> terrain height (N,) in m; e.g. ``SimRobot.terrain_heights`` or ``Terrain.height_at``.
TerrainHeights = Callable[[np.ndarray], np.ndarray]


class StepLike(Protocol):
    """The fields :meth:`Recorder.observe` reads from one control period (the runtime's ``StepRecord``).

    Attributes may be ``None`` where a period has nothing (no policy step while standing, no new depth frame).
    """

    stamp: float


@dataclass
class RecorderConfig:
    storage: Literal["mcap", "sqlite3"] = "mcap"
    #: Longest span (message time and wall time, s) of data held in memory before a chunk is flushed (MCAP).
    flush_period_s: float = 0.5
    #: Items the loop may queue before new ones are dropped.
    queue_size: int = 20000
    #: Write the raw 16UC1 camera image (the large topic); the network input is always written.
    raw_depth: bool = True
    #: While recording, the interpreter's thread switch interval is lowered to this (s) so that the control loop
    #: gets the GIL back from the writer thread within it (CPython's default is 5 ms); None leaves it alone.
    switch_interval_s: float | None = 0.0005
    #: ``thread``: the writer is a thread of this process (cheap to start; shares the GIL with the loop).
    #: ``process``: a separate writer process (spawned, ~1 s to start): the loop only copies and hands over
    #: batches, and a SIGKILL of the loop's process still leaves a closed bag (the writer finishes it).
    writer: Literal["thread", "process"] = "thread"


@dataclass
class RecorderStats:
    queued: int = 0
    written: int = 0
    dropped: int = 0
    max_queue: int = 0
    flushes: int = 0
    bytes: int = 0


# ---- preflight -----------------------------------------------------------------------------------------------

#: Rough bag size per second of a full trial: 1 kHz state, 50 Hz policy, 10 Hz 848x480 z16 depth (bytes/s).
FULL_RATE_BYTES_PER_S = 1000 * 1200 + 50 * 4000 + 10 * (848 * 480 * 2 + 400)


def preflight(path: str | Path, expected_bytes: int = 0) -> Path:
    """Check before a trial starts that the bag directory can be created and the disk has room.

    ``path`` is the bag directory to be created (it must not exist). Raises :class:`UserError` with one line.
    """
    path = Path(path)
    if path.exists():
        raise UserError(f"{path}: already exists; a recording never overwrites (choose another --out)")
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise UserError(f"{path}: cannot create the recording, {parent} is not a directory")
    probe = parent / f".pie-deploy-probe-{time.monotonic_ns()}"
    try:
        with open(probe, "wb") as fh:
            fh.write(b"\0" * 4096)
            fh.flush()
    except OSError as exc:
        raise UserError(f"{path}: cannot write the recording in {parent}: {exc.strerror or exc}") from None
    finally:
        probe.unlink(missing_ok=True)
    free = shutil.disk_usage(parent).free
    if free < expected_bytes + 64 * 2**20:
        raise UserError(
            f"{path}: not enough free disk space in {parent}: {free / 2**20:.0f} MiB free, "
            f"the recording needs about {(expected_bytes + 64 * 2**20) / 2**20:.0f} MiB"
        )
    return path


# ---- message building ----------------------------------------------------------------------------------------

_STATE, _CMD, _CMDVEL, _DEPTH, _DEPTH_IN, _POLICY, _MODE, _SAFETY, _TRUTH, _TRIAL, _TIMING = range(11)

#: Fields of ``/pie/loop_timing`` (the runtime's ``PeriodTimings``), seconds.
LOOP_TIMING_FIELDS = (
    "read_s",
    "depth_s",
    "observation_s",
    "policy_s",
    "guard_s",
    "send_s",
    "compute_s",
    "period_error_s",
)




def _f32(value: Any) -> np.ndarray:
    if value is None:
        return np.zeros(0, dtype=np.float32)
    return np.asarray(value, dtype=np.float32).ravel().copy()


class _Builder:
    """Turns queued tuples into (topic, message) pairs; runs on the writer thread."""

    def __init__(
        self,
        store: Typestore,
        joint_names: list[str],
        terrain_heights: TerrainHeights | None = None,
        height_map: HeightMapSpec | None = None,
    ) -> None:
        t = store.types
        self.t = t
        self.joint_names = list(joint_names)
        self.terrain_heights = terrain_heights
        self.height_map = height_map
        self.serialize = store.serialize_cdr
        self._joints_cdr: _CdrTemplate | None = None
        self._imu_cdr: _CdrTemplate | None = None
        self._grid = None if height_map is None else height_map.points()
        self._zero9 = np.zeros(9)

    def joint_state(self, ns: int, q: Any, dq: Any, tau: Any) -> Any:
        return self.t["sensor_msgs/msg/JointState"](
            header=self.header(ns, "base_link"), name=self.joint_names, position=q, velocity=dq, effort=tau
        )

    def imu(self, ns: int, quat_xyzw: Any, gyro: Any, acc: Any) -> Any:
        t = self.t
        x, y, z, w = (float(v) for v in quat_xyzw)
        return t["sensor_msgs/msg/Imu"](
            header=self.header(ns, "imu_link"),
            orientation=t["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
            orientation_covariance=self._zero9,
            angular_velocity=self.vec3(gyro),
            angular_velocity_covariance=self._zero9,
            linear_acceleration=self.vec3(acc),
            linear_acceleration_covariance=self._zero9,
        )

    def _state_templates(self) -> tuple[_CdrTemplate, _CdrTemplate]:
        """Byte templates for the 1 kHz topics (their layout is fixed once the joint names are)."""
        n = len(self.joint_names)
        probe = _STAMP_PROBE_NS
        sentinels = [np.arange(n, dtype=np.float64) + 1e6 * (k + 1) + 0.5 for k in range(3)]
        joints = _CdrTemplate(
            self.serialize(self.joint_state(probe, *sentinels), "sensor_msgs/msg/JointState"), sentinels
        )
        vecs = [np.arange(m, dtype=np.float64) + 1e6 * (k + 1) + 0.25 for k, m in enumerate((4, 3, 3))]
        imu = _CdrTemplate(self.serialize(self.imu(probe, *vecs), "sensor_msgs/msg/Imu"), vecs)
        return joints, imu

    def complete_truth(self, gt: GroundTruthSample) -> None:
        """Terrain height below the base and the true height map (card grid, base yaw frame, card units)."""
        if self.terrain_heights is None:
            return
        x, y, z = (float(v) for v in gt.base_pos)
        if math.isnan(gt.terrain_height):
            gt.terrain_height = float(np.asarray(self.terrain_heights(np.array([[x, y]]))).ravel()[0])
        if gt.height_map is None and self._grid is not None and self.height_map is not None:
            w, qx, qy, qz = gt.base_quat_wxyz
            yaw = math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
            c, s = math.cos(yaw), math.sin(yaw)
            g = self._grid
            world = np.stack([x + c * g[:, 0] - s * g[:, 1], y + s * g[:, 0] + c * g[:, 1]], axis=1)
            h = np.asarray(self.terrain_heights(world), dtype=np.float64)
            spec = self.height_map
            gt.height_map = _f32(np.clip(z - spec.offset - h, -spec.clip, spec.clip) * spec.scale)

    def header(self, stamp_ns: int, frame_id: str = "") -> Any:
        t = self.t
        return t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000),
            frame_id=frame_id,
        )

    def vec3(self, v: Any) -> Any:
        return self.t["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def build(self, item: tuple) -> list[tuple[str, Any]]:
        kind, ns = item[0], item[1]
        t = self.t
        if kind == _STATE:
            _, _, q, dq, tau, rpy, gyro, acc = item
            if self._joints_cdr is None:
                self._joints_cdr, self._imu_cdr = self._state_templates()
            quat = rpy_to_quat(rpy)
            joints = self._joints_cdr.fill(ns, q, dq, tau) if len(q) == len(self.joint_names) else None
            imu = self._imu_cdr.fill(ns, (quat[1], quat[2], quat[3], quat[0]), gyro, acc)
            if joints is None:
                joints = self.joint_state(ns, q, dq, tau)
            return [("/joint_states", joints), ("/imu", imu)]
        if kind == _CMD:
            _, _, q, dq, tau, kp, kd = item
            msg = t["pie_msgs/msg/JointCommand"](
                header=self.header(ns, "base_link"),
                name=self.joint_names,
                position=q,
                velocity=dq,
                effort=tau,
                kp=kp,
                kd=kd,
            )
            return [("/pie/joint_command", msg)]
        if kind == _CMDVEL:
            _, _, vx, vy, wz = item
            msg = t["geometry_msgs/msg/Twist"](linear=self.vec3((vx, vy, 0.0)), angular=self.vec3((0.0, 0.0, wz)))
            return [("/cmd_vel", msg)]
        if kind == _DEPTH:
            _, _, depth, intr = item
            out = [("/camera/depth/image_raw", self.image(ns, depth, "16UC1"))]
            if intr is not None:
                out.append(("/camera/depth/camera_info", self.camera_info(ns, intr)))
            return out
        if kind == _DEPTH_IN:
            return [("/pie/depth_input", self.image(ns, item[2], "32FC1"))]
        if kind == _POLICY:
            _, _, step, action, v_hat, clearance, hmap, latency, age, changed = item
            msg = t["pie_msgs/msg/PolicyStep"](
                header=self.header(ns),
                step=step,
                action=action,
                v_hat=v_hat,
                foot_clearance=clearance,
                height_map=hmap,
                latency=latency,
                depth_age=age,
                depth_changed=changed,
            )
            return [("/pie/policy_step", msg)]
        if kind == _MODE:
            _, _, mode, previous, reason = item
            msg = t["pie_msgs/msg/ControllerMode"](header=self.header(ns), mode=mode, previous=previous, reason=reason)
            return [("/pie/controller_mode", msg)]
        if kind == _SAFETY:
            _, _, what, detail = item
            return [
                ("/pie/safety_event", t["pie_msgs/msg/SafetyEvent"](header=self.header(ns), kind=what, detail=detail))
            ]
        if kind == _TIMING:
            names = [f.removesuffix("_s") for f in LOOP_TIMING_FIELDS]
            msg = t["pie_msgs/msg/LoopTiming"](header=self.header(ns), **dict(zip(names, item[2:])))
            return [("/pie/loop_timing", msg)]
        if kind == _TRUTH:
            _, _, gt = item
            self.complete_truth(gt)
            w, x, y, z = (float(v) for v in gt.base_quat_wxyz)
            pose = t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](
                    x=float(gt.base_pos[0]), y=float(gt.base_pos[1]), z=float(gt.base_pos[2])
                ),
                orientation=t["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
            )
            truth = t["pie_msgs/msg/GroundTruth"](
                header=self.header(ns, "world"),
                pose=pose,
                linear_velocity_world=self.vec3(gt.lin_vel_world),
                linear_velocity_body=self.vec3(gt.lin_vel_body),
                angular_velocity_body=self.vec3(gt.ang_vel_body),
                foot_clearance=_f32(gt.foot_clearance),
                height_map=_f32(gt.height_map),
                terrain_height=float(gt.terrain_height),
                body_collision=bool(gt.body_collision),
            )
            cov = np.zeros(36)
            odom = t["nav_msgs/msg/Odometry"](
                header=self.header(ns, "world"),
                child_frame_id="base_link",
                pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
                twist=t["geometry_msgs/msg/TwistWithCovariance"](
                    twist=t["geometry_msgs/msg/Twist"](
                        linear=self.vec3(gt.lin_vel_body), angular=self.vec3(gt.ang_vel_body)
                    ),
                    covariance=cov,
                ),
            )
            return [("/ground_truth/odom", odom), ("/pie/ground_truth", truth)]
        if kind == _TRIAL:
            _, _, info = item
            d = asdict(info)
            extra = d.pop("extra")
            msg = t["pie_msgs/msg/TrialInfo"](header=self.header(ns), extra_json=json.dumps(extra, sort_keys=True), **d)
            return [("/pie/trial_info", msg)]
        raise ValueError(f"unknown recorder item {kind}")

    def image(self, ns: int, img: np.ndarray, encoding: str) -> Any:
        """A single-channel little-endian image (``16UC1`` uint16 or ``32FC1`` float32) in the camera frame."""
        h, w = img.shape
        return self.t["sensor_msgs/msg/Image"](
            header=self.header(ns, "camera_depth_optical_frame"),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=w * img.itemsize,
            data=img.view(np.uint8).ravel(),
        )

    def camera_info(self, ns: int, intr: Any) -> Any:
        k = np.array([intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0])
        p = np.array([intr.fx, 0.0, intr.cx, 0.0, 0.0, intr.fy, intr.cy, 0.0, 0.0, 0.0, 1.0, 0.0])
        t = self.t
        return t["sensor_msgs/msg/CameraInfo"](
            header=self.header(ns, "camera_depth_optical_frame"),
            height=intr.height,
            width=intr.width,
            distortion_model="plumb_bob",
            d=np.zeros(5),
            k=k,
            r=np.eye(3).ravel(),
            p=p,
            binning_x=0,
            binning_y=0,
            roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        )


#: A stamp whose bytes (sec 0x5EC0_5EC0, nanosec 0x0ABC_DEF1) mark where a template's header stamp lies.
_STAMP_PROBE_NS = 0x5EC05EC0 * 1_000_000_000 + 0x0ABCDEF1


class _CdrTemplate:
    """CDR bytes of a message with a fixed layout, refilled in place: the header stamp and float64 arrays.

    Built from rosbags' own serialisation of a probe message (stamp :data:`_STAMP_PROBE_NS`, arrays of sentinel
    values), so the bytes are exactly what rosbags writes; only the values change. ~20x faster than serialising.
    """

    def __init__(self, data: memoryview | bytes, sentinels: list[np.ndarray]) -> None:
        self.data = bytes(data)
        stamp = struct.pack("<iI", _STAMP_PROBE_NS // 1_000_000_000, _STAMP_PROBE_NS % 1_000_000_000)
        self.stamp_at = self.data.index(stamp)
        self.arrays = [(self.data.index(v.astype("<f8").tobytes()), len(v)) for v in sentinels]

    def fill(self, ns: int, *arrays: Any) -> bytearray:
        buf = bytearray(self.data)
        struct.pack_into("<iI", buf, self.stamp_at, ns // 1_000_000_000, ns % 1_000_000_000)
        for (at, n), values in zip(self.arrays, arrays):
            buf[at : at + 8 * n] = np.asarray(values, dtype="<f8").tobytes()
        return buf


def _ns(stamp: float) -> int:
    return max(0, round(stamp * 1e9))


# ---- the recorder --------------------------------------------------------------------------------------------


class Recorder:
    """Background ROS 2 bag writer. Use as a context manager, or call :meth:`open` and :meth:`close`.

    ``path`` is the bag directory to create. ``joint_names`` label ``/joint_states`` and ``/pie/joint_command``
    (SDK order). All ``write_*`` methods are non-blocking and safe to call from the control loop thread; each
    copies what it is given, so the caller may reuse its buffers.
    """

    def __init__(
        self,
        path: str | Path,
        joint_names: list[str],
        config: RecorderConfig | None = None,
        expected_bytes: int = 0,
        terrain_heights: TerrainHeights | None = None,
        height_map: HeightMapSpec | None = None,
    ) -> None:
        self.path = Path(path)
        self.terrain_heights = terrain_heights
        self.height_map = height_map
        self.config = config or RecorderConfig()
        self.joint_names = list(joint_names)
        self.expected_bytes = expected_bytes
        self.stats = RecorderStats()
        self.error: str | None = None
        self.typestore = make_typestore()
        self._queue: deque[tuple] = deque()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._writer: Writer | None = None
        self._conns: dict[str, Any] = {}
        self._trial: TrialInfo | None = None
        self._last_mode = ""
        self._camera_info_sent: Any = None
        self._last_ns = 0
        # process writer
        self._proc: Any = None
        self._mpq: Any = None
        self._conn: Any = None
        self._done: Any = None
        self._batch: list[tuple] = []
        self._batch_t0 = 0.0
        self._lock = threading.Lock()
        if self.config.writer == "process" and terrain_heights is not None:
            raise ValueError("terrain_heights needs the thread writer (a callable does not cross processes)")

    @property
    def last_stamp(self) -> float:
        """Newest stamp queued so far (s): where an end-of-trial message belongs."""
        return self._last_ns * 1e-9

    # -- life cycle --

    def open(self) -> Recorder:
        """Create the bag (after :func:`preflight`) and start the writer. Raises UserError in one line.

        The bag is opened, written and closed by the writer (sqlite3 connections belong to one thread).
        """
        preflight(self.path, self.expected_bytes)
        if self.config.writer == "process":
            return self._open_process()
        _SwitchInterval.lower(self.config.switch_interval_s)
        ready = threading.Event()
        failure: list[str] = []
        self._thread = threading.Thread(target=self._main, args=(ready, failure), name="pie-recorder", daemon=True)
        self._thread.start()
        ready.wait()
        if failure:
            self._thread.join()
            self._thread = None
            _SwitchInterval.restore(self.config.switch_interval_s)
            raise UserError(f"{self.path}: cannot create the recording: {failure[0]}")
        return self

    def close(self) -> RecorderStats:
        """Drain the queue, write the index and ``metadata.yaml``. Safe to call twice. Blocks until done."""
        if self._proc is not None:
            self._close_process()
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
            _SwitchInterval.restore(self.config.switch_interval_s)
        return self.stats

    def _open_process(self) -> Recorder:
        import multiprocessing as mp
        from dataclasses import replace

        ctx = mp.get_context("spawn")
        self._mpq = ctx.Queue()
        self._conn, child_conn = ctx.Pipe(duplex=False)
        self._done = ctx.Value("q", 0, lock=False)
        child_config = replace(self.config, writer="thread", switch_interval_s=None)
        self._proc = ctx.Process(
            target=_writer_process,
            args=(self.path, self.joint_names, child_config, self.height_map, self._mpq, child_conn, self._done),
            name="pie-recorder",
            daemon=True,
        )
        self._proc.start()
        child_conn.close()
        if not self._conn.poll(60.0):
            self._proc.kill()
            raise UserError(f"{self.path}: the recording process did not start")
        try:
            kind, detail = self._conn.recv()
        except EOFError:
            self._proc.join(5.0)
            kind, detail = "error", f"the recording process ended at start (exit code {self._proc.exitcode})"
        if kind != "ready":
            self._proc.join()
            self._proc = None
            raise UserError(f"{self.path}: cannot create the recording: {detail}")
        self._batch_t0 = time.monotonic()
        return self

    def _send_batch(self) -> None:
        with self._lock:
            batch, self._batch = self._batch, []
            self._batch_t0 = time.monotonic()
        if batch:
            self._mpq.put(batch)

    def _close_process(self) -> None:
        proc, self._proc = self._proc, None
        self._send_batch()
        self._mpq.put(None)
        reply = None
        if self._conn.poll(600.0):
            with contextlib.suppress(EOFError):
                reply = self._conn.recv()
        if reply is not None:
            _, stats, error = reply
            for key in ("written", "bytes", "flushes"):
                setattr(self.stats, key, stats[key])
            self.error = self.error or error
        else:
            self.error = self.error or f"{self.path}: the recording process did not finish"
        proc.join(10.0)
        self._mpq.close()
        self._mpq.join_thread()
        self._conn.close()

    def _open_writer(self) -> None:
        plugin = StoragePlugin.MCAP if self.config.storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(self.path, version=Writer.VERSION_LATEST, storage_plugin=plugin)
        writer.open()
        latched = _latched_qos()
        for topic, msgtype in TOPICS.items():
            qos = latched if topic in LATCHED_TOPICS else ()
            self._conns[topic] = writer.add_connection(
                topic, msgtype, typestore=self.typestore, offered_qos_profiles=qos
            )
        self._writer = writer
        self._flush()  # schemas and channels reach the disk before the first message

    def _close_writer(self) -> None:
        writer, self._writer = self._writer, None
        if writer is None:
            return
        if self._trial is not None:
            writer.set_custom_data("pie_deploy.trial_info", trial_info_json(self._trial))
        writer.set_custom_data("pie_deploy.recorder_stats", json.dumps(asdict(self.stats)))
        try:
            writer.close()
        except OSError as exc:
            self.error = self.error or f"{self.path}: closing the recording failed: {exc.strerror or exc}"

    def _main(self, ready: threading.Event, failure: list[str]) -> None:
        try:
            self._open_writer()
        except (OSError, WriterError) as exc:
            failure.append(str(getattr(exc, "strerror", None) or exc))
            ready.set()
            return
        ready.set()
        try:
            self._run(self._thread_source)
        except Exception as exc:  # never let the thread die silently: the loop keeps going
            self.error = f"{self.path}: recorder failed: {exc}"
        finally:
            self._close_writer()

    def __enter__(self) -> Recorder:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- producers (control loop side; non-blocking) --

    def _put(self, item: tuple) -> None:
        if self._proc is not None:
            self._put_process(item)
            return
        q = self._queue
        n = len(q)
        if n >= self.config.queue_size or self.error is not None:
            self.stats.dropped += 1
            return
        q.append(item)
        if item[1] > self._last_ns:
            self._last_ns = item[1]
        self.stats.queued += 1
        if n >= self.stats.max_queue:
            self.stats.max_queue = n + 1

    def _put_process(self, item: tuple) -> None:
        """Batches of up to 64 items or 20 ms go to the writer process (pickled by the queue's feeder thread)."""
        with self._lock:
            n = self.stats.queued - self._done.value
            if n >= self.config.queue_size:
                self.stats.dropped += 1
                return
            self._batch.append(item)
            if item[1] > self._last_ns:
                self._last_ns = item[1]
            self.stats.queued += 1
            if n >= self.stats.max_queue:
                self.stats.max_queue = n + 1
            full = len(self._batch) >= 64 or time.monotonic() - self._batch_t0 >= 0.02
        if full:
            self._send_batch()

    def write_state(self, state: RobotState) -> None:
        """``/joint_states`` and ``/imu`` from one robot state (1 kHz on a Lite3)."""
        imu = state.imu
        self._put(
            (_STATE, _ns(state.stamp), state.q.copy(), state.dq.copy(), state.tau.copy(),
             imu.rpy.copy(), imu.gyro.copy(), imu.acc.copy())
        )  # fmt: skip

    def write_command(self, cmd: JointCommand) -> None:
        """``/pie/joint_command``: the command actually sent (after the safety guard)."""
        self._put((_CMD, _ns(cmd.stamp), cmd.q.copy(), cmd.dq.copy(), cmd.tau_ff.copy(), cmd.kp.copy(), cmd.kd.copy()))

    def write_cmd_vel(self, stamp: float, vx: float, vy: float, wz: float) -> None:
        """``/cmd_vel``: the velocity command given to the policy (m/s, m/s, rad/s)."""
        self._put((_CMDVEL, _ns(stamp), float(vx), float(vy), float(wz)))

    def write_depth(self, frame: DepthFrame) -> None:
        """``/camera/depth/image_raw`` (and ``camera_info`` when the intrinsics change)."""
        if not self.config.raw_depth:
            return
        intr = frame.intrinsics
        send_info = intr != self._camera_info_sent
        self._camera_info_sent = intr
        depth = np.ascontiguousarray(frame.depth, dtype=np.uint16).copy()
        self._put((_DEPTH, _ns(frame.stamp), depth, intr if send_info else None))

    def write_depth_input(self, stamp: float, image: np.ndarray) -> None:
        """``/pie/depth_input``: the network's depth input; for a stack, the newest (last) frame. float32 HxW."""
        img = np.asarray(image, dtype=np.float32)
        while img.ndim > 2:
            img = img[-1]
        self._put((_DEPTH_IN, _ns(stamp), np.ascontiguousarray(img).copy()))

    def write_policy_step(
        self,
        stamp: float,
        step: int,
        action: np.ndarray,
        estimates: dict[str, np.ndarray] | None = None,
        latency_s: float = math.nan,
        depth_age_s: float = math.nan,
        depth_changed: bool = False,
    ) -> None:
        """``/pie/policy_step``: raw action (policy order) and the estimator outputs the card names."""
        est = estimates or {}
        self._put(
            (_POLICY, _ns(stamp), int(step), _f32(action), _f32(est.get("v_hat")), _f32(est.get("foot_clearance")),
             _f32(est.get("height_map")), float(latency_s), float(depth_age_s), bool(depth_changed))
        )  # fmt: skip

    def write_mode(self, stamp: float, mode: str, reason: str = "") -> None:
        """``/pie/controller_mode``: written only when the mode changes."""
        if mode == self._last_mode:
            return
        previous, self._last_mode = self._last_mode, mode
        self._put((_MODE, _ns(stamp), str(mode), previous, str(reason)))

    def write_safety(self, stamp: float, kind: str, detail: str = "") -> None:
        """``/pie/safety_event``."""
        self._put((_SAFETY, _ns(stamp), str(kind), str(detail)))

    def write_ground_truth(self, stamp: float, truth: Any) -> None:
        """``/ground_truth/odom`` and ``/pie/ground_truth`` (simulation only).

        ``truth`` is a :class:`GroundTruthSample` or the simulator's ``GroundTruth`` (``base_quat``, no terrain
        fields). Terrain height below the base and the true height map on the card's grid are filled in on the
        writer thread from ``terrain_heights`` and ``height_map`` when the recorder was given them.
        """
        gt = GroundTruthSample(
            np.array(truth.base_pos, dtype=float),
            np.array(truth.base_quat_wxyz if hasattr(truth, "base_quat_wxyz") else truth.base_quat, dtype=float),
            np.array(truth.lin_vel_world, dtype=float),
            np.array(truth.lin_vel_body, dtype=float),
            np.array(truth.ang_vel_body, dtype=float),
            _f32(truth.foot_clearance),
            None if getattr(truth, "height_map", None) is None else _f32(truth.height_map),
            float(getattr(truth, "terrain_height", math.nan)),
            bool(truth.body_collision),
        )
        self._put((_TRUTH, _ns(stamp), gt))

    def write_loop_timing(self, stamp: float, timings: Any) -> None:
        """``/pie/loop_timing`` from the runtime's per-period timings (s)."""
        self._put((_TIMING, _ns(stamp), *(float(getattr(timings, f, math.nan)) for f in LOOP_TIMING_FIELDS)))

    def write_trial_info(self, stamp: float, info: TrialInfo) -> None:
        """``/pie/trial_info`` and, at close, ``metadata.yaml`` custom data. Write at the start and at the end."""
        copy = TrialInfo(**{**asdict(info), "extra": dict(info.extra)})
        self._trial = copy
        self._put((_TRIAL, _ns(stamp), copy))

    def observe(self, record: StepLike) -> None:
        """Record one control period handed over by the runtime (see :class:`StepLike`); non-blocking."""
        write_step_record(self, record)
        if self._proc is not None:
            self._send_batch()

    # -- writer thread --

    def _flush(self) -> None:
        writer = self._writer
        storage = getattr(writer, "storage", None)
        if storage is None or not hasattr(storage, "close_chunk"):
            return  # sqlite3 commits on close only
        if storage.chunk.bio.tell():
            storage.close_chunk()
        storage.bio.flush()
        self.stats.flushes += 1

    def _thread_source(self) -> tuple | object | None:
        if self._queue:
            return self._queue.popleft()
        if self._stop.is_set():
            return _END
        time.sleep(0.002)
        return None

    def _run(self, source: Callable[[], Any]) -> None:
        """Write items from ``source`` (an item, None when there is none yet, or :data:`_END`) until the end."""
        builder = _Builder(self.typestore, self.joint_names, self.terrain_heights, self.height_map)
        writer = self._writer
        assert writer is not None
        conns = self._conns
        serialize = self.typestore.serialize_cdr
        period_ns = int(self.config.flush_period_s * 1e9)
        period_s = self.config.flush_period_s
        mcap = self.config.storage == "mcap"
        chunk_first_ns: int | None = None
        last_flush = time.monotonic()
        while True:
            item = source()
            if item is _END:
                break
            if item is None:
                if mcap and chunk_first_ns is not None and time.monotonic() - last_flush >= period_s:
                    self._safe(self._flush)
                    chunk_first_ns, last_flush = None, time.monotonic()
                continue
            if self.error is not None:
                continue
            if item[0] == _TRIAL:
                self._trial = item[2]
            try:
                for topic, msg in builder.build(item):
                    data = msg if isinstance(msg, bytearray) else serialize(msg, TOPICS[topic])
                    writer.write(conns[topic], item[1], data)
                    self.stats.written += 1
                    self.stats.bytes += len(data)
            except OSError as exc:
                self.error = f"{self.path}: writing the recording failed: {exc.strerror or exc}"
                continue
            if mcap:
                ns = item[1]
                if chunk_first_ns is None:
                    chunk_first_ns = ns
                now = time.monotonic()
                if abs(ns - chunk_first_ns) >= period_ns or now - last_flush >= period_s:
                    self._safe(self._flush)
                    chunk_first_ns, last_flush = None, now

    def _safe(self, fn: Any) -> None:
        try:
            fn()
        except OSError as exc:
            self.error = f"{self.path}: writing the recording failed: {exc.strerror or exc}"


_END = object()


def _writer_process(
    path: Path, joint_names: list[str], config: RecorderConfig, height_map: Any, mpq: Any, conn: Any, done: Any
) -> None:
    """The writer process: opens the bag, writes the batches it receives, closes the bag at the end mark or when
    the parent process has gone (killed), then reports its stats."""
    import multiprocessing as mp
    import queue as queue_mod

    rec = Recorder(path, joint_names, config, height_map=height_map)
    try:
        rec._open_writer()
    except (OSError, WriterError) as exc:
        conn.send(("error", str(getattr(exc, "strerror", None) or exc)))
        return
    conn.send(("ready", None))
    parent = mp.parent_process()
    pending: deque[tuple] = deque()

    def source() -> Any:
        if pending:
            done.value += 1
            return pending.popleft()
        try:
            batch = mpq.get(timeout=0.1)
        except queue_mod.Empty:
            return _END if parent is not None and not parent.is_alive() else None
        if batch is None:
            return _END
        pending.extend(batch)
        return None

    try:
        rec._run(source)
    except Exception as exc:
        rec.error = f"{path}: recorder failed: {exc}"
    finally:
        rec._close_writer()
        with contextlib.suppress(OSError):  # the parent may be gone; the bag is closed all the same
            conn.send(("closed", asdict(rec.stats), rec.error))


class _SwitchInterval:
    """Process-wide: the lowest interval asked for by the open recorders; the original back when none is open."""

    _lock = threading.Lock()
    _open = 0
    _saved = 0.0

    @classmethod
    def lower(cls, interval: float | None) -> None:
        if interval is None:
            return
        with cls._lock:
            if cls._open == 0:
                cls._saved = sys.getswitchinterval()
            cls._open += 1
            if sys.getswitchinterval() > interval:
                sys.setswitchinterval(interval)

    @classmethod
    def restore(cls, interval: float | None) -> None:
        if interval is None:
            return
        with cls._lock:
            cls._open -= 1
            if cls._open == 0:
                sys.setswitchinterval(cls._saved)


def _latched_qos() -> list[Qos]:
    """A transient-local, reliable, keep-last-1 QoS, so late subscribers get the last message."""
    forever = QosTime(sec=0x7FFFFFFF, nsec=0xFFFFFFFF)
    return [
        Qos(
            history=QosHistory.KEEP_LAST,
            depth=1,
            reliability=QosReliability.RELIABLE,
            durability=QosDurability.TRANSIENT_LOCAL,
            deadline=forever,
            lifespan=forever,
            liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=forever,
            avoid_ros_namespace_conventions=False,
        )
    ]


def trial_info_json(info: TrialInfo) -> str:
    """The trial info as JSON (NaN terminated level as null), as stored in ``metadata.yaml`` custom data."""
    d = asdict(info)
    if isinstance(d["terminated_level"], float) and math.isnan(d["terminated_level"]):
        d["terminated_level"] = None
    return json.dumps(d, sort_keys=True)


def write_step_record(rec: Recorder, record: Any) -> None:
    """Map one runtime step record onto the recorder's topics. Fields that are absent or ``None`` are skipped."""
    stamp = float(record.stamp)
    state = getattr(record, "state", None)
    if state is not None:
        rec.write_state(state)
    mode = getattr(record, "mode", None)
    if mode is not None:
        rec.write_mode(stamp, str(getattr(mode, "value", mode)), str(getattr(record, "mode_reason", "") or ""))
    command = getattr(record, "velocity_command", None)
    if command is not None:
        rec.write_cmd_vel(stamp, *(float(v) for v in command[:3]))
    frame = getattr(record, "depth_frame", None)
    if frame is not None:
        rec.write_depth(frame)
    depth_input = getattr(record, "depth_input", None)
    if depth_input is not None and getattr(record, "depth_changed", True):
        rec.write_depth_input(stamp, depth_input)
    action = getattr(record, "action", None)
    if action is not None:
        rec.write_policy_step(
            stamp,
            int(getattr(record, "step", 0) or 0),
            action,
            getattr(record, "estimates", None),
            float(getattr(record, "latency_s", math.nan)),
            float(
                getattr(record, "depth_age_s", math.nan)
                if getattr(record, "depth_age_s", None) is not None
                else math.nan
            ),
            bool(getattr(record, "depth_changed", False)),
        )
    sent = getattr(record, "command", None)
    if sent is not None:
        rec.write_command(sent)
    for event in getattr(record, "safety_events", None) or ():
        rec.write_safety(stamp, str(getattr(event, "kind", event)), str(getattr(event, "detail", "")))
    timings = getattr(record, "timings", None)
    if timings is not None:
        rec.write_loop_timing(stamp, timings)
    truth = getattr(record, "ground_truth", None)
    if truth is not None:
        rec.write_ground_truth(stamp, truth)
