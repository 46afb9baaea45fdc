"""The robot profile: every robot number, loaded from ``calibration/lite3.yaml`` plus per-robot overrides.

``load_profile()`` returns the built-in Lite3 profile; ``load_profile("my_robot.yaml")`` layers that file (only
the keys that differ) on top of it. Arrays are numpy float64 in SDK joint order. A broken or incomplete file
raises :class:`~pie_deploy.errors.ConfigError` naming the file and the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pie_deploy.config.schema import FieldError, build, deep_merge, read_yaml

NUM_JOINTS = 12

#: The built-in profile shipped with the package.
DEFAULT_PROFILE_PATH = Path(__file__).resolve().parents[2] / "calibration" / "lite3.yaml"


def _check_len(name: str, values: list[float], n: int = NUM_JOINTS) -> None:
    if len(values) != n:
        raise FieldError(name, f"expected {n} values, got {len(values)}")


@dataclass(frozen=True)
class JointLimits:
    names: list[str]
    lower: list[float]
    upper: list[float]
    torque_limit: list[float]
    velocity_limit: list[float]
    soft_limit_margin: float = 0.0
    #: Encoder zero error per joint (rad, SDK order): reading minus true angle, as ``pie-deploy calibrate joints``
    #: measures it. A driver that honours it subtracts it from readings and adds it to commanded positions.
    position_offset: list[float] = field(default_factory=lambda: [0.0] * NUM_JOINTS)

    def __post_init__(self) -> None:
        for name in ("names", "lower", "upper", "torque_limit", "velocity_limit", "position_offset"):
            _check_len(name, getattr(self, name))
        if len(set(self.names)) != NUM_JOINTS:
            raise FieldError("names", "joint names must be unique")
        for i, (lo, hi) in enumerate(zip(self.lower, self.upper)):
            if not lo < hi:
                raise FieldError(f"lower[{i}]", f"lower limit {lo} is not below upper limit {hi}")
            if not 0 <= self.soft_limit_margin < (hi - lo) / 2:
                raise FieldError("soft_limit_margin", "must be >= 0 and smaller than half of every joint range")
        for name in ("torque_limit", "velocity_limit"):
            if any(v <= 0 for v in getattr(self, name)):
                raise FieldError(name, "every limit must be positive")

    @property
    def lower_array(self) -> np.ndarray:
        return np.asarray(self.lower, dtype=np.float64)

    @property
    def upper_array(self) -> np.ndarray:
        return np.asarray(self.upper, dtype=np.float64)

    @property
    def soft_lower(self) -> np.ndarray:
        return self.lower_array + self.soft_limit_margin

    @property
    def soft_upper(self) -> np.ndarray:
        return self.upper_array - self.soft_limit_margin

    @property
    def position_offset_array(self) -> np.ndarray:
        return np.asarray(self.position_offset, dtype=np.float64)

    @property
    def torque_array(self) -> np.ndarray:
        return np.asarray(self.torque_limit, dtype=np.float64)

    @property
    def velocity_array(self) -> np.ndarray:
        return np.asarray(self.velocity_limit, dtype=np.float64)

    def index(self, name: str) -> int:
        """SDK index of joint ``name``; accepts the URDF spelling with a ``_joint`` suffix."""
        return self.names.index(normalise_joint_name(name))


def normalise_joint_name(name: str) -> str:
    """``FL_HipX_joint`` -> ``FL_HipX`` (URDF and policy files often carry the suffix)."""
    return name[: -len("_joint")] if name.endswith("_joint") else name


@dataclass(frozen=True)
class StandConfig:
    pose: list[float]
    kp: float
    kd: float
    crouch_height: float
    crouch_duration_s: float
    rise_duration_s: float
    thigh_length: float
    shank_length: float

    def __post_init__(self) -> None:
        _check_len("pose", self.pose)
        if self.kp < 0 or self.kd < 0:
            raise FieldError("kp", "gains must be >= 0")
        if not 0 < self.crouch_height < self.thigh_length + self.shank_length:
            raise FieldError("crouch_height", "must be between 0 and the leg length")

    @property
    def pose_array(self) -> np.ndarray:
        return np.asarray(self.pose, dtype=np.float64)


@dataclass(frozen=True)
class DampingConfig:
    kd: float
    release_kd: float
    release_wait_s: float
    safety_hold_s: float

    def __post_init__(self) -> None:
        if self.kd <= 0 or self.release_kd <= 0:
            raise FieldError("kd", "damping gains must be positive")


@dataclass(frozen=True)
class ImuConfig:
    orientation_unit: Literal["deg", "rad"]
    gyro_unit: Literal["rad_s", "deg_s"]
    gyro_frame: Literal["body", "world"]
    gyro_bias: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def __post_init__(self) -> None:
        _check_len("gyro_bias", self.gyro_bias, 3)

    @property
    def gyro_to_rad_s(self) -> float:
        """Factor from the reported gyro value to rad/s."""
        return math.pi / 180.0 if self.gyro_unit == "deg_s" else 1.0

    @property
    def orientation_to_rad(self) -> float:
        return math.pi / 180.0 if self.orientation_unit == "deg" else 1.0


@dataclass(frozen=True)
class CameraMount:
    """Camera pose in the base frame: x forward, y left, z up; ``pitch_deg`` positive tilts the view down."""

    position: list[float]
    pitch_deg: float
    roll_deg: float = 0.0
    yaw_deg: float = 0.0

    def __post_init__(self) -> None:
        _check_len("position", self.position, 3)
        if not -90 < self.pitch_deg < 90:
            raise FieldError("pitch_deg", "must be within (-90, 90) degrees")


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels for a ``width`` x ``height`` image (RealSense convention: no distortion)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise FieldError("width", "image size must be positive")
        if self.fx <= 0 or self.fy <= 0:
            raise FieldError("fx", "focal lengths must be positive")

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same camera at another resolution (focal lengths and principal point scale with the image)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(width, height, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy)

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2 * math.atan(self.width / (2 * self.fx)))

    @staticmethod
    def from_hfov(width: int, height: int, hfov_deg: float) -> Intrinsics:
        """Square-pixel pinhole camera with the given horizontal field of view, principal point centred."""
        f = width / (2 * math.tan(math.radians(hfov_deg) / 2))
        return Intrinsics(width, height, f, f, width / 2, height / 2)


@dataclass(frozen=True)
class CameraFilters:
    decimation: int = 1
    spatial: bool = False
    temporal: bool = False
    hole_filling: bool = False


@dataclass(frozen=True)
class CameraConfig:
    mount: CameraMount
    intrinsics: Intrinsics
    depth_scale: float
    fps: int
    min_range: float
    max_range: float
    serial: str = ""
    filters: CameraFilters = field(default_factory=CameraFilters)

    def __post_init__(self) -> None:
        if self.depth_scale <= 0:
            raise FieldError("depth_scale", "must be positive (metres per z16 unit)")
        if not 0 <= self.min_range < self.max_range:
            raise FieldError("min_range", "must be >= 0 and below max_range")


@dataclass(frozen=True)
class NetworkConfig:
    motion_host: str
    command_port: int
    state_bind_host: str
    state_port: int
    connect_timeout_s: float
    command_rate_hz: float
    watchdog_periods: int
    take_control_repeats: int = 2

    def __post_init__(self) -> None:
        for name in ("command_port", "state_port"):
            if not 0 <= getattr(self, name) <= 65535:
                raise FieldError(name, "must be a UDP port in 0..65535")
        if self.command_rate_hz <= 0:
            raise FieldError("command_rate_hz", "must be positive")


@dataclass(frozen=True)
class J60Config:
    interface: str
    channel: str
    bitrate: int
    motor_ids: list[int]
    reply_timeout_s: float = 0.003

    def __post_init__(self) -> None:
        _check_len("motor_ids", self.motor_ids)
        if any(not 0 <= i <= 15 for i in self.motor_ids) or len(set(self.motor_ids)) != len(self.motor_ids):
            raise FieldError("motor_ids", "motor ids must be unique and within 0..15")


@dataclass(frozen=True)
class SafetyConfig:
    max_roll_deg: float
    max_pitch_deg: float
    state_stale_periods: float
    max_target_step: float
    velocity_limit_factor: float = 1.0

    def __post_init__(self) -> None:
        for name in ("max_roll_deg", "max_pitch_deg", "state_stale_periods", "max_target_step"):
            if getattr(self, name) <= 0:
                raise FieldError(name, "must be positive")


@dataclass(frozen=True)
class SimConfig:
    physics_dt: float = 0.001
    gyro_noise_std: float = 0.0
    joint_position_noise_std: float = 0.0
    joint_velocity_noise_std: float = 0.0
    state_latency_s: float = 0.0
    foot_friction: float = 1.0

    def __post_init__(self) -> None:
        if not 0 < self.physics_dt <= 0.001:
            raise FieldError("physics_dt", "must be in (0, 0.001] s: the drive runs at 1 kHz or faster")


@dataclass(frozen=True)
class RobotProfile:
    profile_version: int
    name: str
    joints: JointLimits
    stand: StandConfig
    damping: DampingConfig
    imu: ImuConfig
    camera: CameraConfig
    network: NetworkConfig
    j60: J60Config
    safety: SafetyConfig
    sim: SimConfig = field(default_factory=SimConfig)
    #: Files this profile was built from, base first (not a YAML key; filled by the loader).
    sources: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.profile_version != 1:
            raise FieldError("profile_version", f"unsupported version {self.profile_version} (this tool reads 1)")
        stand = self.stand.pose_array
        if np.any(stand < self.joints.soft_lower) or np.any(stand > self.joints.soft_upper):
            raise FieldError("stand.pose", "stand pose lies outside the soft joint limits")


def load_profile(*overrides: str | Path, base: str | Path | None = None) -> RobotProfile:
    """Load the base profile (the built-in Lite3 unless ``base`` is given) with override files on top."""
    base_path = Path(base) if base is not None else DEFAULT_PROFILE_PATH
    data = read_yaml(base_path)
    profile = build(RobotProfile, data, str(base_path))
    for path in overrides:  # each layer is validated, so an error names the file that introduced it
        data = deep_merge(data, read_yaml(path))
        profile = build(RobotProfile, data, str(path))
    sources = (str(base_path), *map(str, overrides))
    return _replace_sources(profile, sources)


def profile_from_dict(data: dict[str, Any], source: str = "<profile>") -> RobotProfile:
    """Build a profile from an already-merged mapping (tests and tools that edit profiles in memory)."""
    return build(RobotProfile, data, source)


def _replace_sources(profile: RobotProfile, sources: tuple[str, ...]) -> RobotProfile:
    object.__setattr__(profile, "sources", sources)
    return profile
