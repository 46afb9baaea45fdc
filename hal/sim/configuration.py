"""Configuration of the simulated Lite3 (:mod:`hal.sim.robot`): physics step, sensor noise, state latency, foot
friction."""

from __future__ import annotations

from dataclasses import dataclass

from hal.errors import FieldError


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
