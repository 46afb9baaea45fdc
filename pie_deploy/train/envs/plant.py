"""One training robot's MuJoCo model: the trial model with a drawn Table II randomisation and the PD drive baked in.

:func:`build_plant` starts from :func:`hal.sim.model.build_model` (the same ``lite3.xml``, limits, friction and
terrain a trial uses) at the training physics step and applies the randomisation as
:class:`hal.sim.robot.SimRobot` does at reset: payload added to the torso mass (inertia scaled with it), torso CoM
shifted (base frame), sliding friction of every geom replaced, torque limits times the motor strength. The drive
gains are fixed per episode (the card's kp/kd times the kp/kd factors and the motor strength), so the actuator
parameters are written once here and each policy step only sets ``ctrl`` = the target joint angles:
tau = kp (q_des - q) - kd dq, saturated at the (scaled) torque limit, evaluated by MuJoCo at every physics step.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from hal.sim.model import BASE_BODY, FOOT_GEOMS, build_model, joint_ids
from hal.sim.randomisation import Randomisation
from hal.sim.terrain import Terrain
from pie_deploy.config.profile import RobotProfile


@dataclass(frozen=True)
class FootContact:
    """One robot's foot contact (see :class:`pie_deploy.train.config.ContactRanges`); None fields keep lite3.xml's."""

    torsion_m: float | None = None
    radius_m: float | None = None
    timeconst_s: float | None = None


@dataclass(frozen=True)
class Plant:
    """A compiled model and the drive numbers the environment needs beside it (SDK joint order)."""

    model: mujoco.MjModel
    kp: np.ndarray  #: (12,) Nm/rad, as the actuators apply it
    kd: np.ndarray  #: (12,) Nm s/rad
    torque_limit: np.ndarray  #: (12,) Nm
    delay_substeps: int  #: physics steps the previous target keeps acting after a new one (system delay)


def build_plant(
    profile: RobotProfile,
    kp: np.ndarray,
    kd: np.ndarray,
    rand: Randomisation,
    terrain: Terrain | None,
    physics_dt: float,
    decimation: int,
    contact: FootContact | None = None,
) -> Plant:
    """The model of one robot: ``kp``/``kd`` (12,) are the card's gains in SDK order, before randomisation."""
    m = build_model(profile, terrain, foot_friction=rand.friction)
    m.opt.timestep = physics_dt  # the profile allows only the trials' 1 kHz; training steps coarser
    base = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, BASE_BODY)
    nominal_mass = float(m.body_mass[base])
    m.body_mass[base] = nominal_mass + rand.payload_kg
    m.body_inertia[base] *= m.body_mass[base] / nominal_mass
    m.body_ipos[base] += np.asarray(rand.com_shift_m, dtype=np.float64)
    m.geom_friction[:, 0] = rand.friction
    if contact is not None:
        _set_feet(m, contact)
    _, _, act = joint_ids(m, profile.joints.names)
    strength = rand.motor_strength
    kp_eff = np.asarray(kp, dtype=np.float64) * rand.kp_factor * strength
    kd_eff = np.asarray(kd, dtype=np.float64) * rand.kd_factor * strength
    m.actuator_forcerange[act] *= strength
    m.actuator_gainprm[act, 0] = kp_eff
    m.actuator_biasprm[act, 0] = 0.0
    m.actuator_biasprm[act, 1] = -kp_eff
    m.actuator_biasprm[act, 2] = -kd_eff
    mujoco.mj_setConst(m, mujoco.MjData(m))
    delay = min(decimation, round(rand.system_delay_s / physics_dt))
    return Plant(m, kp_eff, kd_eff, m.actuator_forcerange[act, 1].copy(), delay)


def _set_feet(m: mujoco.MjModel, contact: FootContact) -> None:
    """Foot sphere radius, torsional friction (condim 4) and contact time constant, in the compiled model."""
    feet = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in FOOT_GEOMS]
    for g in feet:
        if contact.torsion_m is not None:
            m.geom_condim[g] = 4
            m.geom_friction[g, 1] = contact.torsion_m
        if contact.radius_m is not None:
            m.geom_size[g, 0] = contact.radius_m
            m.geom_rbound[g] = contact.radius_m
        if contact.timeconst_s is not None:
            m.geom_solref[g, 0] = contact.timeconst_s
