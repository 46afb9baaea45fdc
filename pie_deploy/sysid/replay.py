"""Replay a recording's commands through SimRobot under given drive parameters; the predicted joint states.

The replay starts from the recorded first state (joint angles; the robot at rest, lying or standing as those angles
say) on flat ground and follows the run's own timeline: command k takes effect the system delay after its stamp
and the predicted joints are read at each measured state's stamp (whole physics steps from the first state), so a
period the controller sent late, or a state that arrived early, lasts as long in the replay as on the robot. With
the parameters that made the recording, a simulated recording is reproduced exactly.

The delay is continuous for the fit: SimRobot delays by whole physics steps, so a delay of d steps (fractional)
predicts ``(1 - f) * replay(floor(d)) + f * replay(floor(d) + 1)``, which is exact at whole steps and smooth
enough between them for a Gauss-Newton step.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from hal import geometry
from hal.sim.model import model_facts
from hal.sim.robot import SimRobot, Spawn
from hal.types import JointCommand
from pie_deploy.config.profile import RobotProfile
from pie_deploy.sysid.data import DriveRecording

#: Joint groups (index within a leg) whose parameters are fitted together.
GROUPS = ("HipX", "HipY", "Knee")
LEGS = 4


@dataclass(frozen=True)
class DriveParams:
    """Drive parameters per joint group (HipX, HipY, Knee): armature kg m^2, damping N m s/rad, friction loss N m;
    motor strength (scale of the commanded torque) and system delay (s)."""

    armature: tuple[float, float, float]
    damping: tuple[float, float, float]
    frictionloss: tuple[float, float, float]
    motor_strength: float
    delay_s: float

    @classmethod
    def from_profile(cls, profile: RobotProfile) -> DriveParams:
        """The profile's values per group (from the front-left leg); where the profile sets none, the MJCF's own
        (``lite3.xml``: armature 0.01, no damping or friction loss)."""
        sim = profile.sim
        facts = model_facts(profile)

        def group(values: list[float] | None, name: str) -> tuple[float, float, float]:
            v = facts[name][:3] if values is None else values[:3]
            return (float(v[0]), float(v[1]), float(v[2]))

        return cls(
            group(sim.joint_armature, "armature"), group(sim.joint_damping, "damping"),
            group(sim.joint_frictionloss, "frictionloss"), sim.motor_strength, sim.system_delay_s,
        )  # fmt: skip

    def profile(self, base: RobotProfile, delay_steps: int | None = None) -> RobotProfile:
        """``base`` with these parameters in ``sim`` (per joint, SDK order), noise and latency off (a replay
        predicts the true state); ``delay_steps`` overrides the delay in whole physics steps."""
        dt = base.sim.physics_dt
        delay = self.delay_s if delay_steps is None else delay_steps * dt
        sim = dataclasses.replace(
            base.sim,
            joint_armature=list(self.armature) * LEGS,
            joint_damping=list(self.damping) * LEGS,
            joint_frictionloss=list(self.frictionloss) * LEGS,
            motor_strength=float(self.motor_strength),
            system_delay_s=float(delay),
            gyro_noise_std=0.0,
            joint_position_noise_std=0.0,
            joint_velocity_noise_std=0.0,
            state_latency_s=0.0,
        )
        return dataclasses.replace(base, sim=sim)


def _spawn(rec: DriveRecording, profile: RobotProfile) -> Spawn:
    q0 = rec.q[0]
    lying = np.linalg.norm(q0 - geometry.LYING_POSE) < np.linalg.norm(q0 - profile.stand.pose_array)
    return Spawn("lying" if lying else "standing", joint_pos=tuple(float(v) for v in q0))


def replay(rec: DriveRecording, profile: RobotProfile, params: DriveParams, delay_steps: int) -> np.ndarray:
    """Predicted joint angles (n, 12) at the states measured after each of the recording's commands, command k
    taking effect ``delay_steps`` physics steps after its stamp."""
    # real-time mode: send() only sets the drive's target and step() advances, so the timeline below is the clock
    robot = SimRobot(params.profile(profile, 0), control_dt=rec.period_s, realtime=True, spawn=_spawn(rec, profile))
    dt, t0 = robot.physics_dt, rec.state_stamps[0]
    effect = np.round((rec.stamps - t0) / dt).astype(int) + delay_steps
    measure = np.round((rec.state_stamps[1:] - t0) / dt).astype(int)
    out = np.empty((rec.periods, rec.q.shape[1]))
    now, j = 0, 0
    for k in range(rec.periods):
        while j < rec.periods and effect[j] <= measure[k]:
            robot.step((effect[j] - now) * dt)
            now = max(now, effect[j])
            robot.send(JointCommand(0.0, rec.cmd_q[j], rec.cmd_dq[j], rec.cmd_tau[j], rec.cmd_kp[j], rec.cmd_kd[j]))
            j += 1
        robot.step((measure[k] - now) * dt)
        now = max(now, measure[k])
        out[k] = robot.read_state().q
    return out


def predict(rec: DriveRecording, profile: RobotProfile, params: DriveParams) -> tuple[np.ndarray, np.ndarray]:
    """(prediction at the fractional delay, d prediction / d delay-step): two replays, at floor(d) and floor(d)+1."""
    steps = params.delay_s / profile.sim.physics_dt
    low = int(math.floor(steps + 1e-9))
    frac = steps - low
    p0 = replay(rec, profile, params, low)
    p1 = replay(rec, profile, params, low + 1)
    return (1.0 - frac) * p0 + frac * p1, p1 - p0
