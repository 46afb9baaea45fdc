"""Reward terms of the blind walker, legged_gym's (Rudin et al. 2021) as the extreme-parkour/PIE lineage uses them,
and the terms that lineage added for parkour (Cheng et al. 2023, "Extreme Parkour"; Zhuang et al. 2023, "Robot
Parkour Learning"; PIE builds on the first).

Each term is a function of one policy step's `StepQuantities` (N robots) and returns (N,) before its weight.
The step reward is ``sum(weight * term) * policy_dt`` (weights in `RewardScales`),
clipped at 0 from below when ``only_positive``. Frames: base frame (x forward, y left, z up); velocities m/s, rad/s.

==================  ========  ==================================================================================
term                weight    definition
==================  ========  ==================================================================================
tracking_lin_vel    +1.0      exp(-|v_cmd_xy - v_xy|^2 / sigma), sigma 0.25 (m/s)^2; v in the base frame
tracking_ang_vel    +0.5      exp(-(wz_cmd - wz)^2 / sigma)
tracking_yaw_fine   +0.5      exp(-(wz_cmd - wz)^2 / 0.0025): a narrow kernel, so that a small steady yaw-rate
                              error (a heading drift) still costs; not in legged_gym
lin_vel_z           -2.0      vz^2 (base frame)
ang_vel_xy          -0.05     wx^2 + wy^2
orientation         -1.0      gx^2 + gy^2 of the projected gravity (0 when level)
base_height         -10.0     (base z - terrain under the base - 0.30 m)^2
torques             -2e-4     sum tau^2 (Nm^2) of the PD torque at the end of the step
dof_acc             -2.5e-7   sum ((dq - dq_prev) / policy_dt)^2
action_rate         -0.01     sum (a - a_prev)^2 (raw actions)
feet_air_time       +1.0      sum over feet touching down this step of (air time - 0.5 s); 0 when the commanded
                              planar speed is under 0.1 m/s
collision           -1.0      number of thighs and shanks touching the terrain
dof_pos_limits      -10.0     sum of how far (rad) each joint is outside 90 % of its range
tracking_progress   0         min(v_track, vx_cmd) / vx_cmd: the speed along the track (world +x) towards the next
                              obstacle, capped at the command; Extreme Parkour's tracking_goal_vel. Progress, not the
                              body-frame velocity: a robot pitched up a step or turning to line up still earns what
                              it makes towards the goal, where a body-frame kernel punishes the very motions a climb
                              needs
feet_edge           0         number of feet in contact within ``edge_margin`` (0.05 m) of an obstacle's edge along
                              the track; Extreme Parkour's feet_edge: a foot on an edge slips off it, the commonest
                              start of a fall on steps and gaps
feet_clearance      0         sum over swinging feet of max(0, ``clearance_target`` (0.05 m) - clearance) * foot speed,
                              clearance = foot bottom above the highest terrain under the foot and
                              ``clearance_ahead`` m ahead of it; a foot that swings into an obstacle's face trips the
                              robot (Walk These Ways' foot clearance, measured against the terrain ahead)
==================  ========  ==================================================================================

**On obstacles** (``RewardScales.on_obstacle``): robots on a track patch use other weights for some terms. The
parkour teacher's (`pie_deploy.train.stages.parkour_teacher_config`), each with why:

==================  ========  ==================================================================================
term                weight    why
==================  ========  ==================================================================================
tracking_lin_vel    0         replaced by tracking_progress: climbing and jumping change the body-frame velocity
tracking_progress   +1.5      the goal is the finish line (Extreme Parkour's 1.5)
base_height         0         a nominal height above the terrain under the base is wrong halfway up a step or over a
                              gap (whose pit is 1 m down): it would punish the climb itself
lin_vel_z           -0.5      a step up needs vertical speed; -2 (the walker's) makes a 0.3 m climb cost more than
                              the progress it earns
orientation         -0.3      the body pitches on a climb (up to the deployment's 45 deg cutoff, which ends the
                              episode); the walker's -1 holds it level
collision           -10       thighs and shanks on an edge are how a climber learns to crawl over it with its knees:
                              Extreme Parkour's -10
feet_edge           -1        Extreme Parkour's weight
feet_clearance      -4        -0.2 a second for a foot swinging 5 cm too low at 1 m/s; the staircase teacher's own
                              swing costs about a quarter of its progress reward at this weight: shaping, not a
                              term that outweighs the goal
==================  ========  ==================================================================================

Terminations (no reward term): torso contact with the terrain, a fall (tilt beyond about 60 deg or the base under
0.12 m above the terrain), and the 20 s time limit (a time-out, bootstrapped by PPO).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pie_deploy.train.config import RewardScales


@dataclass
class StepQuantities:
    """What the reward terms read, for N robots (arrays' first axis)."""

    command: np.ndarray  #: (N, 3) vx, vy m/s, wz rad/s
    lin_vel: np.ndarray  #: (N, 3) base-frame linear velocity m/s
    ang_vel: np.ndarray  #: (N, 3) base-frame angular velocity rad/s
    gravity: np.ndarray  #: (N, 3) projected gravity (unit)
    base_height: np.ndarray  #: (N,) base z above the terrain under it, m
    torque: np.ndarray  #: (N, 12) Nm
    dq: np.ndarray  #: (N, 12) rad/s
    dq_prev: np.ndarray  #: (N, 12) rad/s
    q: np.ndarray  #: (N, 12) rad
    q_soft_lo: np.ndarray  #: (12,) rad
    q_soft_hi: np.ndarray  #: (12,) rad
    action: np.ndarray  #: (N, 12)
    action_prev: np.ndarray  #: (N, 12)
    first_contact: np.ndarray  #: (N, 4) bool: foot touched down this step
    air_time: np.ndarray  #: (N, 4) s in the air before this touch-down
    collisions: np.ndarray  #: (N,) thighs + shanks in contact
    policy_dt: float
    #: (N,) bool: the robot is on an obstacle track (`RewardScales.on_obstacle` weights); None: no robot is.
    on_obstacle: np.ndarray | None = None
    #: (N,) m/s: the base's speed along its track (world +x); 0 off a track.
    track_speed: np.ndarray | None = None
    #: (N,) feet in contact within ``edge_margin`` of an obstacle's edge (see `feet_edge`).
    feet_on_edge: np.ndarray | None = None
    #: (N,) sum over swinging feet of max(0, target - clearance) * foot speed, m * m/s (see `feet_clearance`).
    clearance_deficit: np.ndarray | None = None


def tracking_lin_vel(s: StepQuantities, c: RewardScales) -> np.ndarray:
    err = np.sum((s.command[:, :2] - s.lin_vel[:, :2]) ** 2, axis=1)
    return np.exp(-err / c.tracking_sigma)


def tracking_ang_vel(s: StepQuantities, c: RewardScales) -> np.ndarray:
    return np.exp(-((s.command[:, 2] - s.ang_vel[:, 2]) ** 2) / c.tracking_sigma)


def tracking_yaw_fine(s: StepQuantities, c: RewardScales) -> np.ndarray:
    return np.exp(-((s.command[:, 2] - s.ang_vel[:, 2]) ** 2) / c.fine_yaw_sigma)


def lin_vel_z(s: StepQuantities, c: RewardScales) -> np.ndarray:
    return s.lin_vel[:, 2] ** 2


def ang_vel_xy(s: StepQuantities, c: RewardScales) -> np.ndarray:
    return np.sum(s.ang_vel[:, :2] ** 2, axis=1)


def orientation(s: StepQuantities, c: RewardScales) -> np.ndarray:
    return np.sum(s.gravity[:, :2] ** 2, axis=1)


def base_height(s: StepQuantities, c: RewardScales) -> np.ndarray:
    return (s.base_height - c.base_height_target) ** 2


def torques(s: StepQuantities, c: RewardScales) -> np.ndarray:
    return np.sum(s.torque**2, axis=1)


def dof_acc(s: StepQuantities, c: RewardScales) -> np.ndarray:
    return np.sum(((s.dq - s.dq_prev) / s.policy_dt) ** 2, axis=1)


def action_rate(s: StepQuantities, c: RewardScales) -> np.ndarray:
    return np.sum((s.action - s.action_prev) ** 2, axis=1)


def feet_air_time(s: StepQuantities, c: RewardScales) -> np.ndarray:
    reward = np.sum((s.air_time - c.air_time_target) * s.first_contact, axis=1)
    return reward * (np.linalg.norm(s.command[:, :2], axis=1) > 0.1)


def collision(s: StepQuantities, c: RewardScales) -> np.ndarray:
    return s.collisions.astype(np.float64)


def dof_pos_limits(s: StepQuantities, c: RewardScales) -> np.ndarray:
    return np.sum(np.maximum(s.q_soft_lo - s.q, 0.0) + np.maximum(s.q - s.q_soft_hi, 0.0), axis=1)


def _zeros_if_none(value: np.ndarray | None, s: StepQuantities) -> np.ndarray:
    return np.zeros(len(s.command)) if value is None else np.asarray(value, dtype=np.float64)


def tracking_progress(s: StepQuantities, c: RewardScales) -> np.ndarray:
    vx_cmd = np.maximum(s.command[:, 0], 0.1)  # a goal ahead: never divide by a standing command
    return np.minimum(_zeros_if_none(s.track_speed, s), vx_cmd) / vx_cmd


def feet_edge(s: StepQuantities, c: RewardScales) -> np.ndarray:
    return _zeros_if_none(s.feet_on_edge, s)


def feet_clearance(s: StepQuantities, c: RewardScales) -> np.ndarray:
    return _zeros_if_none(s.clearance_deficit, s)


#: Term name (= its weight's field in RewardScales) -> function.
TERMS: dict[str, Callable[[StepQuantities, RewardScales], np.ndarray]] = {
    fn.__name__: fn
    for fn in (
        tracking_lin_vel,
        tracking_ang_vel,
        tracking_yaw_fine,
        tracking_progress,
        lin_vel_z,
        ang_vel_xy,
        orientation,
        base_height,
        torques,
        dof_acc,
        action_rate,
        feet_air_time,
        collision,
        feet_edge,
        feet_clearance,
        dof_pos_limits,
    )
}


def soft_limits(lower: np.ndarray, upper: np.ndarray, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """The joint range shrunk to ``fraction`` of itself about its middle (legged_gym's soft_dof_pos_limit)."""
    mid, half = (lower + upper) / 2, (upper - lower) / 2 * fraction
    return mid - half, mid + half


def compute(s: StepQuantities, scales: RewardScales) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(step reward (N,), weighted and dt-scaled value of each active term (N,)) for one policy step; robots
    ``s.on_obstacle`` take `RewardScales.on_obstacle`'s weights where it names a term."""
    parts: dict[str, np.ndarray] = {}
    total = np.zeros(len(s.command))
    on_obstacle = np.zeros(len(s.command), dtype=bool) if s.on_obstacle is None else s.on_obstacle
    for name, weight in scales.weights(on_obstacle).items():
        if np.any(weight):
            parts[name] = TERMS[name](s, scales) * (np.asarray(weight) * s.policy_dt)
            total += parts[name]
    if scales.only_positive:
        np.maximum(total, 0.0, out=total)
    return total, parts
