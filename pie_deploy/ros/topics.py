"""The bag's vocabulary: topics, their ROS 2 message types, the ``pie_msgs`` definitions and the typestore.

Topics (standard message types where ROS has one, SDK joint order):

| topic | type | content |
|---|---|---|
| ``/joint_states`` | sensor_msgs/JointState | q (rad), dq (rad/s), tau (Nm), with joint names |
| ``/imu`` | sensor_msgs/Imu | orientation from rpy, gyro (rad/s), acc (m/s^2) |
| ``/camera/depth/image_raw`` | sensor_msgs/Image 16UC1 | raw z16 (units of ``depth_scale`` m, 0 = none) |
| ``/camera/depth/camera_info`` | sensor_msgs/CameraInfo | pinhole intrinsics of that image |
| ``/pie/depth_input`` | sensor_msgs/Image 32FC1 | newest frame of the network's depth input |
| ``/cmd_vel`` | geometry_msgs/Twist | velocity command vx, vy (m/s), wz (rad/s) |
| ``/pie/joint_command`` | pie_msgs/JointCommand | targets q, dq, tau_ff, kp, kd actually sent |
| ``/pie/policy_step`` | pie_msgs/PolicyStep | raw action (policy order), estimates, latency (s), depth age (s) |
| ``/pie/controller_mode`` | pie_msgs/ControllerMode | state-machine transitions with the reason |
| ``/pie/safety_event`` | pie_msgs/SafetyEvent | what the safety guard did and why |
| ``/pie/loop_timing`` | pie_msgs/LoopTiming | time per part of each period, period error (s) |
| ``/pie/state_clock`` | pie_msgs/StateClock | each state's process time and the robot's tick |
| ``/ground_truth/odom`` | nav_msgs/Odometry | simulation only: base pose (world), twist (body) |
| ``/pie/ground_truth`` | pie_msgs/GroundTruth | simulation only: pose, velocities, true estimates, contact |
| ``/pie/trial_info`` | pie_msgs/TrialInfo | what ran; at the start (no outcome) and at the end (outcome) |
| ``/robot_description`` | std_msgs/String | the URDF (`pie_deploy.ros.urdf`), once |
| ``/tf_static`` | tf2_msgs/TFMessage | IMU and camera mounts, feet, once |
| ``/tf`` | tf2_msgs/TFMessage | leg joints (50 Hz); world -> TORSO in simulation |

Stamps are ROS time: UNIX epoch nanoseconds, the run's clock mapped once per run onto the wall clock (on the robot
the monotonic clock; in simulation the run's wall-clock start plus simulated time). The run's own clock and the
robot's tick are kept on ``/pie/state_clock``. The ``pie_msgs`` definitions are registered with rosbags' type
system and stored in the bag, so any reader decodes them without this package.
"""

from __future__ import annotations

from typing import Any

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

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
    "pie_msgs/msg/StateClock": """\
# When one robot state was taken, on each clock: header.stamp is ROS time (UNIX epoch, mapped once per run from
# the run's clock), process_time the run's own clock (s: monotonic on the robot, simulated time in simulation),
# robot_tick the robot's own counter (ms on a Lite3; 0 where the robot reports none).
std_msgs/Header header
float64 process_time
uint32 robot_tick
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
float64 prefetch
float64 compute
float64 period_error
""",
    "pie_msgs/msg/TrialInfo": """\
# Trial metadata. outcome is empty while the trial runs, then success, fail or aborted.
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
    "/pie/state_clock": "pie_msgs/msg/StateClock",
    "/ground_truth/odom": "nav_msgs/msg/Odometry",
    "/pie/ground_truth": "pie_msgs/msg/GroundTruth",
    "/pie/trial_info": "pie_msgs/msg/TrialInfo",
    "/robot_description": "std_msgs/msg/String",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/tf": "tf2_msgs/msg/TFMessage",
}

#: Topics whose last message a late subscriber should get (transient local, like a latched ROS 1 topic).
LATCHED_TOPICS = ("/pie/trial_info", "/camera/depth/camera_info", "/robot_description", "/tf_static")


def make_typestore() -> Typestore:
    """ROS 2 Humble types plus the ``pie_msgs`` definitions."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in PIE_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


#: Fields of ``/pie/loop_timing`` (the runtime's ``PeriodTimings``), seconds.
LOOP_TIMING_FIELDS = (
    "read_s",
    "depth_s",
    "observation_s",
    "policy_s",
    "guard_s",
    "send_s",
    "prefetch_s",
    "compute_s",
    "period_error_s",
)


def latched_qos() -> list[Qos]:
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
