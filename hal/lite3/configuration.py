"""Configuration of the Lite3 Motion SDK link: the IMU's units and frame as the robot reports them, and the
network addresses, ports and rates of the UDP joint bus (:mod:`hal.lite3.udp`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from hal.errors import FieldError, check_len


@dataclass(frozen=True)
class ImuConfig:
    orientation_unit: Literal["deg", "rad"]
    gyro_unit: Literal["rad_s", "deg_s"]
    gyro_frame: Literal["body", "world"]
    gyro_bias: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def __post_init__(self) -> None:
        check_len("gyro_bias", self.gyro_bias, 3)

    @property
    def gyro_to_rad_s(self) -> float:
        """Factor from the reported gyro value to rad/s."""
        return math.pi / 180.0 if self.gyro_unit == "deg_s" else 1.0

    @property
    def orientation_to_rad(self) -> float:
        return math.pi / 180.0 if self.orientation_unit == "deg" else 1.0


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
