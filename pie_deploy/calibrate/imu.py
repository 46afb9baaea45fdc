"""IMU checks from data: ``pie-deploy calibrate imu``.

At rest the accelerometer measures the reaction to gravity, which fixes roll and pitch independently of the IMU's
own attitude filter; the mean gyro is its bias. During a guided rotation the gyro, integrated over short windows,
must match the change of the reported orientation: the scale between the two settles the unit (1 for rad/s,
180/pi for deg/s) and the frame (body or world) is the one whose rotation the integral matches.

Inputs are the values as the bus delivers them: ``rpy`` in rad (the driver converts the orientation unit), the
gyro as the robot reports it (unknown unit and frame: that is what is measured). Results are in SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hal.base import JointBus
from hal.clock import Clock
from hal.geometry import rotation_vector, rpy_to_matrix
from hal.types import JointCommand, RobotState
from pie_deploy.calibrate.operator import Operator
from pie_deploy.calibrate.sampling import sample

GYRO_SCALES = {"rad_s": 1.0, "deg_s": 180.0 / math.pi}


@dataclass(frozen=True)
class ImuSamples:
    """A recording: ``t`` (N,) s, ``rpy`` (N, 3) rad, ``gyro`` (N, 3) as reported, ``acc`` (N, 3) m/s^2."""

    t: np.ndarray
    rpy: np.ndarray
    gyro: np.ndarray
    acc: np.ndarray

    @staticmethod
    def stack(t: list[float], rpy: list[np.ndarray], gyro: list[np.ndarray], acc: list[np.ndarray]) -> ImuSamples:
        return ImuSamples(np.asarray(t, float), np.asarray(rpy, float), np.asarray(gyro, float), np.asarray(acc, float))

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True)
class RestResult:
    """At rest: attitude from gravity vs reported, gyro bias (as reported, raw units), accelerometer norm."""

    roll_from_gravity: float
    pitch_from_gravity: float
    roll_reported: float
    pitch_reported: float
    gyro_bias_raw: np.ndarray
    gyro_noise_raw: float
    acc_norm: float

    @property
    def attitude_error_deg(self) -> float:
        return math.degrees(
            max(
                abs(math.remainder(self.roll_from_gravity - self.roll_reported, 2 * math.pi)),
                abs(self.pitch_from_gravity - self.pitch_reported),
            )
        )


def gravity_attitude(acc: np.ndarray) -> tuple[float, float]:
    """Roll and pitch (rad, Z-Y-X convention) of a body at rest from its specific force (body frame, +g up)."""
    ax, ay, az = (float(v) for v in acc)
    return math.atan2(ay, az), math.atan2(-ax, math.hypot(ay, az))


def analyse_rest(samples: ImuSamples) -> RestResult:
    """Gravity attitude against the reported one, and gyro bias, from samples taken with the robot still."""
    if len(samples) < 5:
        raise ValueError("too few samples at rest")
    acc = samples.acc.mean(axis=0)
    roll_g, pitch_g = gravity_attitude(acc)
    rpy = samples.rpy.mean(axis=0)
    bias = samples.gyro.mean(axis=0)
    noise = float(np.sqrt(np.mean(np.sum((samples.gyro - bias) ** 2, axis=1))))
    return RestResult(roll_g, pitch_g, float(rpy[0]), float(rpy[1]), bias, noise, float(np.linalg.norm(acc)))


@dataclass(frozen=True)
class FrameFit:
    """How well the integrated gyro matches the orientation change in one frame: ``gyro ~ scale * true``."""

    frame: str
    scale: float
    residual: float  # relative: |G - scale * theta| / |G|


@dataclass(frozen=True)
class RotationResult:
    unit: str | None  # "rad_s" / "deg_s", None when the scale matches neither
    frame: str | None  # "body" / "world", None when the motion could not tell them apart
    fits: tuple[FrameFit, FrameFit]
    rotation_deg: float  # how much the robot turned in total
    separation: float  # relative difference between body and world rotations over the motion (0: indistinct)
    problem: str = ""

    @property
    def scale(self) -> float:
        return min(self.fits, key=lambda f: f.residual).scale


def analyse_rotation(
    samples: ImuSamples,
    bias_raw: np.ndarray | None = None,
    window_s: float = 0.2,
    unit_tolerance: float = 0.15,
    min_separation: float = 0.15,
    min_rotation_deg: float = 30.0,
) -> RotationResult:
    """Identify the gyro's unit and frame from a recording of a rotation.

    Over consecutive windows of ``window_s``, the integrated gyro (trapezoid, bias removed) is compared with the
    rotation between the reported orientations at the window's ends, written in the body frame (``R_a^T R_b``) and
    in the world frame (``R_b R_a^T``). A least-squares scale per frame and its relative residual follow; the frame
    with the smaller residual wins, and its scale must lie within ``unit_tolerance`` (relative) of 1 or 180/pi.

    Body and world rotations coincide while the robot turns about one axis from level; ``separation`` measures how
    far apart they were, and below ``min_separation`` the frame is reported as undetermined.
    """
    t, gyro = samples.t, samples.gyro - (0.0 if bias_raw is None else np.asarray(bias_raw))
    if len(t) < 3:
        raise ValueError("too few samples in the rotation")
    rot = rpy_to_matrix(samples.rpy)
    integral = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (gyro[1:] + gyro[:-1]) * np.diff(t)[:, None], 0)])
    edges = [0]
    for i in range(1, len(t)):
        if t[i] - t[edges[-1]] >= window_s - 1e-9:
            edges.append(i)
    a, b = np.asarray(edges[:-1]), np.asarray(edges[1:])
    if len(a) < 3:
        raise ValueError("the rotation recording is shorter than three windows")
    g = integral[b] - integral[a]
    ra, rb = rot[a], rot[b]
    theta = {
        "body": rotation_vector(np.einsum("nji,njk->nik", ra, rb)),
        "world": rotation_vector(np.einsum("nij,nkj->nik", rb, ra)),
    }
    fits = []
    for frame, th in theta.items():
        denom = float(np.sum(th * th))
        scale = float(np.sum(g * th) / denom) if denom > 0 else 0.0
        resid = float(np.linalg.norm(g - scale * th) / max(np.linalg.norm(g), 1e-12))
        fits.append(FrameFit(frame, scale, resid))
    total_turn = math.degrees(float(np.sum(np.linalg.norm(theta["body"], axis=1))))
    sep = float(np.linalg.norm(theta["body"] - theta["world"]) / max(np.linalg.norm(theta["body"]), 1e-12))
    best = min(fits, key=lambda f: f.residual)
    unit = next((u for u, s in GYRO_SCALES.items() if abs(best.scale / s - 1.0) <= unit_tolerance), None)
    frame: str | None = best.frame
    problem = ""
    if total_turn < min_rotation_deg:
        unit, frame = None, None
        problem = f"the robot turned only {total_turn:.0f} deg in total (need {min_rotation_deg:.0f}): turn it further"
    elif sep < min_separation:
        frame = None
        problem = (
            "the rotation did not tell body from world frame (it stayed about one axis): tilt the robot about 30 deg "
            "nose-down, hold it there and turn it about the vertical"
        )
    elif best.residual > 0.3:
        unit, frame = None, None
        problem = f"the gyro does not follow the reported orientation in either frame (residual {best.residual:.2f})"
    elif unit is None:
        problem = f"gyro scale {best.scale:.3g} x rad/s matches neither rad/s nor deg/s"
    return RotationResult(unit, frame, (fits[0], fits[1]), total_turn, sep, problem)


@dataclass(frozen=True)
class ImuCalibration:
    rest: RestResult
    rotation: RotationResult
    #: Gyro bias in rad/s, body frame, as ``imu.gyro_bias`` expects it (after the identified unit and frame).
    gyro_bias: np.ndarray | None

    @property
    def identified(self) -> bool:
        return self.rotation.unit is not None and self.rotation.frame is not None


def bias_in_profile_units(rest: RestResult, rest_rpy: np.ndarray, unit: str, frame: str) -> np.ndarray:
    """The raw rest bias as the driver will subtract it: converted to rad/s and, for a world-frame gyro, rotated
    into the body frame at the rest attitude."""
    bias = np.asarray(rest.gyro_bias_raw, dtype=np.float64) / GYRO_SCALES[unit]
    if frame == "world":
        bias = rpy_to_matrix(np.asarray(rest_rpy)).T @ bias
    return bias


def calibrate_imu(
    bus: JointBus,
    clock: Clock,
    operator: Operator,
    damping_kd: float,
    rest_s: float = 2.0,
    rotation_s: float = 10.0,
    period_s: float = 0.005,
) -> ImuCalibration:
    """Rest, then a guided rotation, on a connected bus whose gyro readings are raw (the driver configured for rad/s,
    body frame, zero bias). Damping is sent every period, so the legs stay soft while the operator handles the
    robot. Samples at 1 / ``period_s`` (200 Hz by default: a hand-held turn is not smooth at 50 Hz). Blocks
    ``rest_s + rotation_s`` plus the operator's time."""

    def command(t: float) -> JointCommand:
        return JointCommand.damping(damping_kd, stamp=clock.now())

    def stack(states: list[RobotState]) -> ImuSamples:
        return ImuSamples.stack(
            [s.imu.stamp for s in states],
            [s.imu.rpy for s in states],
            [s.imu.gyro for s in states],
            [s.imu.acc for s in states],
        )

    operator.instruct("Put the robot down (or hang it) and keep it completely still.", "rest")
    rest_states = sample(bus, clock, rest_s, period_s, command, lambda t: operator.tick("rest", t))
    rest_samples = stack(rest_states)
    rest = analyse_rest(rest_samples)
    operator.instruct(
        f"Lift the robot. Over about {rotation_s:.0f} s once you press Enter: tip it about 30 deg nose-down, turn it "
        "a quarter turn about the vertical and back while keeping it tipped, then roll it about 20 deg each way and "
        "put it level again.",
        "rotate",
    )
    rot_states = sample(bus, clock, rotation_s, period_s, command, lambda t: operator.tick("rotate", t))
    rotation = analyse_rotation(stack(rot_states), rest.gyro_bias_raw)
    bias = None
    if rotation.unit is not None and rotation.frame is not None:
        bias = bias_in_profile_units(rest, rest_samples.rpy.mean(axis=0), rotation.unit, rotation.frame)
    return ImuCalibration(rest, rotation, bias)
