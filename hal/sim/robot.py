"""SimRobot: the MuJoCo Lite3 behind the `JointBus` interface.

The drive is emulated as on the robot: per joint tau = kp (q_des - q) + kd (dq_des - dq) + tau_ff, saturated at the
profile's torque limits, evaluated by MuJoCo's actuators at every physics step (1 kHz, ``profile.sim.physics_dt``).
No Python runs per physics step: a command rewrites the actuator parameters and one ``mj_step(m, d, n)`` call
advances a whole chunk.

Clocks:

* lockstep (default): `SimRobot.send` applies the command and advances ``control_dt`` of physics, so a trial
  runs as fast as the CPU allows; `SimRobot.clock` is the simulated time.
* real time (``realtime=True``): `send` only stores the command; physics advances by `step` (for a
  driver that runs its own loop, such as the fake UDP robot) or by `start_realtime`, a thread that keeps
  simulated time on the wall clock in 1 ms chunks. All public methods are thread-safe in this mode.

`read_state` returns what the UDP driver delivers after unit conversion (rpy rad from the base quaternion,
intrinsic Z-Y-X; body gyro; accelerometer specific force; q, dq, tau in SDK order) with the profile's sensor noise
and latency, seeded. `SensorFaults` distorts it for calibration tests; `DynamicsRandomisation` changes
the plant at `reset`. `ground_truth` is what no real robot can tell you.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np

from hal import geometry
from hal.base import JointBus
from hal.clock import SimClock
from hal.description import RobotDescription
from hal.sim.model import (
    BASE_BODY,
    FOOT_GEOMS,
    HANG_EQUALITY,
    ROBOT_GROUP,
    ROOT_JOINT,
    ModelSource,
    build_model,
    foot_bottom_offset,
    joint_ids,
)
from hal.sim.terrain import Terrain
from hal.types import NUM_JOINTS, ImuReading, JointCommand, RobotState


@dataclass(frozen=True)
class SensorFaults:
    """Wrong-wiring and wrong-unit faults, for testing calibration routines. Defaults: a healthy robot.

    Per SDK slot i the robot reports ``sign[i] * q_true[perm[i]] + offset[i]`` (likewise dq and tau without the
    offset), and a command in slot i drives physical joint ``perm[i]`` consistently (the drive uses the faulty
    encoder, so the joint settles at q_des - offset). ``swap`` is a pair of SDK indices exchanged in ``perm``.
    """

    gyro_deg_s: bool = False  #: gyro reported in deg/s instead of rad/s
    gyro_world_frame: bool = False  #: gyro reported in the world frame instead of the body frame
    joint_offsets: tuple[float, ...] = (0.0,) * NUM_JOINTS  #: rad added to each reported position
    swap: tuple[int, int] | None = None  #: two SDK indices whose joints are exchanged
    joint_signs: tuple[float, ...] = (1.0,) * NUM_JOINTS  #: -1 flips a joint's direction

    def __post_init__(self) -> None:
        if len(self.joint_offsets) != NUM_JOINTS or len(self.joint_signs) != NUM_JOINTS:
            raise ValueError("joint_offsets and joint_signs need 12 entries (SDK order)")
        if any(s not in (1.0, -1.0) for s in self.joint_signs):
            raise ValueError("joint_signs entries must be +1 or -1")
        if self.swap is not None and (len(set(self.swap)) != 2 or not all(0 <= i < NUM_JOINTS for i in self.swap)):
            raise ValueError("swap must be two different SDK indices in 0..11")

    def permutation(self) -> np.ndarray:
        perm = np.arange(NUM_JOINTS)
        if self.swap is not None:
            i, j = self.swap
            perm[i], perm[j] = j, i
        return perm


@dataclass(frozen=True)
class DynamicsRandomisation:
    """Plant changes applied at `SimRobot.reset` (domain randomisation; defaults change nothing).

    ``payload_kg`` is added to the torso at its CoM; ``com_shift`` (m, base frame) moves the torso CoM;
    ``kp_factor``/``kd_factor`` scale the commanded gains; ``motor_strength`` scales the drive torque and its limit;
    ``friction`` replaces the sliding friction of feet and terrain (None: the profile's); ``system_delay_s`` holds the
    previous command that long after each new one (lockstep mode; rounded to the physics step, at most one control
    period; in real-time mode the driver in front, e.g. the fake UDP robot, owns link delays);
    ``init_joint_pos_factor`` scales the spawn joint pose.
    """

    payload_kg: float = 0.0
    com_shift: tuple[float, float, float] = (0.0, 0.0, 0.0)
    kp_factor: float = 1.0
    kd_factor: float = 1.0
    motor_strength: float = 1.0
    friction: float | None = None
    system_delay_s: float = 0.0
    init_joint_pos_factor: float = 1.0

    def __post_init__(self) -> None:
        if self.payload_kg < -5.0:
            raise ValueError("payload_kg below -5 kg would leave the torso without mass")
        if min(self.kp_factor, self.kd_factor, self.motor_strength) < 0:
            raise ValueError("gain and strength factors must be >= 0")
        if self.friction is not None and self.friction <= 0:
            raise ValueError("friction must be positive")
        if self.system_delay_s < 0:
            raise ValueError("system_delay_s must be >= 0")


@dataclass(frozen=True)
class Spawn:
    """Initial pose. ``standing``: stand pose, feet on the ground; ``lying``: folded legs, resting low;
    ``hanging``: torso held ``height`` m above the ground by a weld (legs free), for joint calibration.
    ``x``, ``y`` (m) and ``yaw`` (rad) in the world; the ground height under the spawn comes from the terrain."""

    kind: Literal["standing", "lying", "hanging"] = "standing"
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    height: float = 0.6  #: hanging only: torso height above the ground below it
    #: Joint angles (rad, SDK order) instead of the kind's pose (a recorded run's first state, for a replay).
    joint_pos: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("standing", "lying", "hanging"):
            raise ValueError(f"unknown spawn kind {self.kind!r} (standing, lying, hanging)")
        if self.joint_pos is not None and (
            len(self.joint_pos) != NUM_JOINTS or not all(math.isfinite(v) for v in self.joint_pos)
        ):
            raise ValueError("joint_pos needs 12 finite values (SDK order, rad)")


@dataclass
class GroundTruth:
    """Simulator truth at ``time`` (s). World frame z up; quaternion wxyz; SDK joint and leg order."""

    time: float
    base_pos: np.ndarray  #: (3,) m
    base_quat: np.ndarray  #: (4,) wxyz
    lin_vel_world: np.ndarray  #: (3,) m/s
    lin_vel_body: np.ndarray  #: (3,) m/s
    ang_vel_body: np.ndarray  #: (3,) rad/s
    rpy: np.ndarray  #: (3,) rad, intrinsic Z-Y-X
    foot_pos: np.ndarray  #: (4, 3) m, foot sphere centres
    foot_clearance: np.ndarray  #: (4,) m, sphere bottom above the terrain directly below (<= 0: touching)
    body_collision: bool  #: any non-foot robot geom touching the terrain
    q: np.ndarray  #: (12,) rad, physical joints
    dq: np.ndarray  #: (12,) rad/s
    tau: np.ndarray  #: (12,) Nm, actuator torque
    #: Bodies (``TORSO``, ``FL_HIP``, ``FL_THIGH``, ``FL_SHANK``, ...) with a non-foot geom touching the terrain,
    #: sorted; empty when only feet touch.
    contacts: tuple[str, ...] = ()






#: Geom kinds for the contact scan (feet are 0: a foot on the terrain is no body collision).
_BODY, _TERRAIN = 1, 2

SpawnLike = Spawn | Literal["standing", "lying", "hanging"]


class SimRobot(JointBus):
    """The simulated Lite3 (see the module docstring for clocks, state and faults).

    `read_state` returns a new `RobotState` every call that nothing here keeps
    (`fresh_states`), so a caller may keep it without copying.

    ``terrain`` None means flat ground at z = 0. ``seed`` drives every random number (sensor noise). ``model``
    simulates another MJCF of the Lite3 (adapted by `hal.sim.model.adapt_spec`) instead of ``lite3.xml``.
    The drive's strength and delay are the profile's (``sim.motor_strength``, ``sim.system_delay_s``) with the
    randomisation's on top (strength multiplied, delay added).
    """

    def __init__(
        self,
        profile: RobotDescription,
        terrain: Terrain | None = None,
        *,
        control_dt: float = 0.02,
        realtime: bool = False,
        seed: int = 0,
        sensor_faults: SensorFaults | None = None,
        dynamics: DynamicsRandomisation | None = None,
        spawn: SpawnLike = "standing",
        model: ModelSource | None = None,
    ) -> None:
        self.profile = profile
        self.terrain = terrain
        self.realtime = realtime
        #: read_state() hands out states nothing else holds (the controller keeps them in its records uncopied).
        self.fresh_states = True
        self.clock = SimClock()
        self.source = model
        self.model = build_model(profile, terrain, source=model)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.physics_dt = float(m.opt.timestep)
        self.control_steps = max(1, round(control_dt / self.physics_dt))
        self.control_dt = self.control_steps * self.physics_dt
        self._qadr, self._vadr, self._act = joint_ids(m, profile.joints.names)
        if not np.array_equal(self._act, np.arange(NUM_JOINTS)):
            raise ValueError("the model's actuators are not in SDK order")
        self._root_qadr = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, ROOT_JOINT)]
        self._root_vadr = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, ROOT_JOINT)]
        self._base_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, BASE_BODY)
        self._hang_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, HANG_EQUALITY)
        self._acc_adr = m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "imu_acc")]
        self._foot_ids = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in FOOT_GEOMS])
        self._foot_radius = foot_bottom_offset(m, int(self._foot_ids[0]))
        robot_geom = m.geom_group == ROBOT_GROUP
        self._is_body_geom = robot_geom.copy()
        self._is_body_geom[self._foot_ids] = False
        self._is_terrain_geom = ~robot_geom
        self._geom_kind = np.where(self._is_body_geom, _BODY, np.where(self._is_terrain_geom, _TERRAIN, 0))
        self._geom_body_name = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or "" for b in m.geom_bodyid]
        # Nominal plant values, restored before each randomisation.
        self._nominal_mass = float(m.body_mass[self._base_id])
        self._nominal_inertia = m.body_inertia[self._base_id].copy()
        self._nominal_ipos = m.body_ipos[self._base_id].copy()
        self._nominal_friction = m.geom_friction[:, 0].copy()
        self._nominal_forcerange = m.actuator_forcerange.copy()
        # Views into the model's and data's own memory (fixed for their lifetime) that each command rewrites.
        self._drive_views = (m.actuator_gainprm[:NUM_JOINTS, 0], m.actuator_biasprm[:NUM_JOINTS, :3],
                             self.data.ctrl[:NUM_JOINTS])  # fmt: skip
        # The ground truth's reads: views of the data's root pose, velocity and geom poses (fixed for its lifetime),
        # and the geom kinds as a Python list for the per-contact scan.
        r, v = self._root_qadr, self._root_vadr
        self._truth_views = (self.data.qpos[r : r + 7], self.data.qvel[v : v + 6], self.data.geom_xpos,
                             self._geom_kind.tolist())  # fmt: skip
        # The joints' position, velocity and torque as views of the data where their addresses run in order (the
        # Lite3's do): a slice's copy reads the same floats as fancy indexing, in a fifth of the time.
        self._joint_views = tuple(
            _run_view(array, index)
            for array, index in ((self.data.qpos, self._qadr), (self.data.qvel, self._vadr),
                                 (self.data.actuator_force, self._act))
        )  # fmt: skip
        self._lock = threading.RLock() if realtime else _NullLock()
        self._rt_thread: threading.Thread | None = None
        self._rt_stop = threading.Event()
        self._connected = False
        self.reset(spawn=spawn, dynamics=dynamics, sensor_faults=sensor_faults, seed=seed)

    # ----------------------------------------------------------------------------------------------- set-up
    def reset(
        self,
        *,
        spawn: SpawnLike | None = None,
        dynamics: DynamicsRandomisation | None = None,
        sensor_faults: SensorFaults | None = None,
        seed: int | None = None,
    ) -> None:
        """Start over at time 0: new spawn, dynamics and faults (None keeps the previous ones, except on the first
        call). The initial command holds the spawn pose at the profile's stand-up gains, as the robot's own
        controller would until the program takes over."""
        with self._lock:
            if spawn is not None:
                self.spawn = Spawn(spawn) if isinstance(spawn, str) else spawn
            if dynamics is not None or not hasattr(self, "dynamics"):
                self.dynamics = dynamics or DynamicsRandomisation()
            if sensor_faults is not None or not hasattr(self, "faults"):
                self.faults = sensor_faults or SensorFaults()
            if seed is not None or not hasattr(self, "_rng"):
                self._rng = np.random.default_rng(0 if seed is None else seed)
            self._apply_faults()
            self._apply_dynamics()
            m, d = self.model, self.data
            mujoco.mj_resetData(m, d)
            q0 = self._spawn_pose()
            self._place(q0)
            mujoco.mj_forward(m, d)
            self._steps = 0
            self._attitude_step = -1  # no cached attitude for this run yet
            self.clock.set(0.0)
            delay_s = self.profile.sim.system_delay_s + self.dynamics.system_delay_s
            self._delay_steps = min(self.control_steps, round(delay_s / self.physics_dt))
            self._latency_steps = max(0, round(self.profile.sim.state_latency_s / self.physics_dt))
            self._snapshots: collections.deque[tuple[int, RobotState]] = collections.deque(
                maxlen=self._latency_steps // self.control_steps + 3
            )
            stand = self.profile.stand
            self._write_command(JointCommand.hold(self._to_reported_q(q0), stand.kp, stand.kd))
            if self._latency_steps:
                self._snapshots.append((0, self._measure()))

    def _apply_faults(self) -> None:
        f = self.faults
        self._perm = f.permutation()
        self._inv_perm = np.argsort(self._perm)  # physical joint j is driven by SDK slot inv_perm[j]
        self._signs = np.asarray(f.joint_signs, dtype=np.float64)
        self._signs_phys = self._signs[self._inv_perm]
        self._offsets = np.asarray(f.joint_offsets, dtype=np.float64)
        #: No wiring fault at all (the drive's command path may then skip the identity mapping).
        identity = np.array_equal(self._perm, np.arange(NUM_JOINTS))
        zero = np.all(self._offsets == 0.0) and not np.signbit(self._offsets).any()  # q - (+0.0) is q, bit for bit
        self._healthy = bool(identity and np.all(self._signs == 1.0) and zero)

    def _apply_dynamics(self) -> None:
        m, dyn = self.model, self.dynamics
        b = self._base_id
        m.body_mass[b] = self._nominal_mass + dyn.payload_kg
        m.body_inertia[b] = self._nominal_inertia * (m.body_mass[b] / self._nominal_mass)
        m.body_ipos[b] = self._nominal_ipos + np.asarray(dyn.com_shift, dtype=np.float64)
        m.geom_friction[:, 0] = self._nominal_friction if dyn.friction is None else dyn.friction
        self._strength = self.profile.sim.motor_strength * dyn.motor_strength
        m.actuator_forcerange[:] = self._nominal_forcerange * self._strength
        mujoco.mj_setConst(m, self.data)

    def _spawn_pose(self) -> np.ndarray:
        s = self.spawn
        if s.joint_pos is not None:
            pose = np.asarray(s.joint_pos, dtype=np.float64)
        else:
            pose = geometry.LYING_POSE.copy() if s.kind == "lying" else self.profile.stand.pose_array.copy()
        pose = pose * self.dynamics.init_joint_pos_factor
        return np.clip(pose, self.profile.joints.lower_array, self.profile.joints.upper_array)

    def _place(self, q: np.ndarray) -> None:
        """Set joint angles and put the torso level above the terrain at the spawn point, at rest."""
        m, d, s = self.model, self.data, self.spawn
        d.qpos[self._qadr] = q
        ground = float(self.terrain_heights(np.array([[s.x, s.y]]))[0])
        if s.kind == "standing":
            z = ground + geometry.stand_height(q)
        elif s.kind == "lying":
            z = ground + geometry.rest_height(q)
        else:
            z = ground + s.height
        quat = np.array([math.cos(s.yaw / 2), 0.0, 0.0, math.sin(s.yaw / 2)])
        d.qpos[self._root_qadr : self._root_qadr + 3] = [s.x, s.y, z]
        d.qpos[self._root_qadr + 3 : self._root_qadr + 7] = quat
        d.qvel[:] = 0.0
        hanging = s.kind == "hanging"
        d.eq_active[self._hang_id] = 1 if hanging else 0
        if hanging:  # weld the torso to the world where it is now (anchor: the torso origin, in world coordinates)
            eq = m.eq_data[self._hang_id]
            eq[0:3] = [s.x, s.y, z]
            eq[3:6] = 0.0
            eq[10] = 1.0
            self.set_hang_orientation(quat)

    def set_hang_orientation(self, quat_wxyz: np.ndarray) -> None:
        """Turn the hanging robot's torso to ``quat_wxyz`` (body to world); the weld pulls it there over the next
        steps, as a person turning the robot by hand would. Only meaningful with a ``hanging`` spawn."""
        q = np.asarray(quat_wxyz, dtype=np.float64)
        self.model.eq_data[self._hang_id][6:10] = q * np.array([1.0, -1.0, -1.0, -1.0])  # the weld stores the inverse

    # ----------------------------------------------------------------------------------------------- JointBus
    def connect(self) -> None:
        """Nothing to open; in real-time mode this does not start the clock (see `start_realtime`)."""
        self._connected = True

    def disconnect(self) -> None:
        """Damping (kp 0, the profile's release kd) as the real bus leaves the robot; stops the real-time thread."""
        self.stop_realtime()
        if self._connected:
            with self._lock:
                self._write_command(JointCommand.damping(self.profile.damping.release_kd, self.clock.now()))
        self._connected = False

    def send(self, command: JointCommand) -> None:
        """Apply ``command`` (SDK order). Lockstep: the previous command keeps acting for the system delay, then
        this one; simulated time advances one control period. Real time: stored, applied from the next step."""
        cmd = _checked(command)
        with self._lock:
            if self.realtime:
                self._write_command(cmd)
                return
            if self._delay_steps:
                self._advance(self._delay_steps)
            self._write_command(cmd)
            self._advance(self.control_steps - self._delay_steps)

    def read_state(self) -> RobotState:
        """The state the driver would hold now: measured ``state_latency_s`` ago (``tick`` = measurement time in ms),
        stamped with the time it became available, as a receiving driver stamps it."""
        with self._lock:
            if not self._latency_steps:
                return self._measure()
            for step, state in reversed(self._snapshots):
                if step + self._latency_steps <= self._steps:
                    return state.copy()
            return self._snapshots[0][1].copy()

    # ----------------------------------------------------------------------------------------------- time
    def step(self, duration_s: float) -> None:
        """Advance physics ``duration_s`` (rounded to the physics step) under the current command."""
        with self._lock:
            self._advance(max(0, round(duration_s / self.physics_dt)))

    def start_realtime(self) -> None:
        """Run physics against the wall clock on a daemon thread (1 ms chunks) until `stop_realtime`."""
        if not self.realtime:
            raise RuntimeError("start_realtime needs SimRobot(realtime=True)")
        if self._rt_thread is not None:
            return
        self._rt_stop.clear()
        self._rt_thread = threading.Thread(target=self._realtime_loop, name="sim-realtime", daemon=True)
        self._rt_thread.start()

    def stop_realtime(self) -> None:
        if self._rt_thread is not None:
            self._rt_stop.set()
            self._rt_thread.join(timeout=1.0)
            self._rt_thread = None

    def _realtime_loop(self) -> None:
        start_wall = time.monotonic()
        start_steps = self._steps
        while not self._rt_stop.is_set():
            target = start_steps + int((time.monotonic() - start_wall) / self.physics_dt)
            with self._lock:
                behind = target - self._steps
                if behind > 0:
                    self._advance(min(behind, 50))  # never more than 50 ms in one go
            if behind <= 0:
                time.sleep(self.physics_dt)

    def _advance(self, nsteps: int) -> None:
        """Step physics ``nsteps``, pausing at the measurement points the state latency needs."""
        if nsteps <= 0:
            return
        m, d = self.model, self.data
        if not self._latency_steps:
            mujoco.mj_step(m, d, nsteps)
            self._steps += nsteps
        else:
            end = self._steps + nsteps
            period = self.control_steps
            while self._steps < end:
                # next step count s > now with (s + latency) a multiple of the control period
                nxt = self._steps + 1 + (-(self._steps + 1 + self._latency_steps)) % period
                chunk = min(nxt, end) - self._steps
                mujoco.mj_step(m, d, chunk)
                self._steps += chunk
                if self._steps == nxt:
                    self._snapshots.append((self._steps, self._measure(stamp_delay=self._latency_steps)))
        self.clock.set(self._steps * self.physics_dt)

    # ----------------------------------------------------------------------------------------------- drive
    def _write_command(self, cmd: JointCommand) -> None:
        """Make ``cmd`` the drive's target: command slots -> physical joints (through the faults), gains scaled by
        the randomisation, written into the actuators (SDK order = actuator order, checked at start-up)."""
        self._command = cmd
        inv = self._inv_perm
        s_phys, strength = self._signs_phys, self._strength
        if self._healthy:
            # No wiring faults: the permutation is the identity, the signs 1 and the offsets 0, and indexing by
            # the identity, multiplying by 1.0 and subtracting 0.0 change no bit. The same floats, fewer steps.
            q, dq, tau_ff, kp_cmd, kd_cmd = cmd.q, cmd.dq, cmd.tau_ff, cmd.kp, cmd.kd
            kp = kp_cmd * (self.dynamics.kp_factor * strength)
            kd = kd_cmd * (self.dynamics.kd_factor * strength)
            bias0 = kd * dq + tau_ff * strength
            ctrl = q
        else:
            kp = cmd.kp[inv] * (self.dynamics.kp_factor * strength)
            kd = cmd.kd[inv] * (self.dynamics.kd_factor * strength)
            bias0 = kd * (s_phys * cmd.dq[inv]) + s_phys * cmd.tau_ff[inv] * strength
            ctrl = s_phys * (cmd.q[inv] - self._offsets[inv])
        gain, bias, drive = self._drive_views
        gain[:] = kp
        bias[:, 0] = bias0
        bias[:, 1] = -kp
        bias[:, 2] = -kd
        drive[:] = ctrl

    @property
    def command(self) -> JointCommand:
        """The command in force (a copy)."""
        return self._command.copy()

    # ----------------------------------------------------------------------------------------------- sensing
    def _to_reported_q(self, q_phys: np.ndarray) -> np.ndarray:
        return self._signs * q_phys[self._perm] + self._offsets

    def _attitude(self) -> tuple[np.ndarray, np.ndarray]:
        """(rpy (3,) rad, rotation (3, 3) body to world) of the torso now, computed once per physics step: state,
        ground truth and camera pose read the same step's attitude (the same functions on the same quaternion,
        so the values are those each would compute). Callers get arrays they must not change."""
        if self._attitude_step != self._steps:
            self._rpy, self._rot = _rpy_and_matrix(self.data.qpos[self._root_qadr + 3 : self._root_qadr + 7])
            self._attitude_step = self._steps
        return self._rpy, self._rot

    def _measure(self, stamp_delay: int = 0) -> RobotState:
        d, sim = self.data, self.profile.sim
        rng = self._rng
        q_phys, dq_phys, tau_phys = self._joint_arrays()
        if self._healthy:  # identity permutation, signs 1, offsets +0.0: the same floats as below
            q = q_phys + 0.0  # (x + 0.0 turns -0.0 into +0.0, as adding the offsets does)
            dq, tau = dq_phys, tau_phys
        else:
            q = self._to_reported_q(q_phys)
            dq = self._signs * dq_phys[self._perm]
            tau = self._signs * tau_phys[self._perm]
        if sim.joint_position_noise_std:
            q = q + rng.normal(0.0, sim.joint_position_noise_std, NUM_JOINTS)
        if sim.joint_velocity_noise_std:
            dq = dq + rng.normal(0.0, sim.joint_velocity_noise_std, NUM_JOINTS)
        gyro = d.qvel[self._root_vadr + 3 : self._root_vadr + 6].copy()  # free joint: body-frame angular velocity
        if sim.gyro_noise_std:
            gyro += rng.normal(0.0, sim.gyro_noise_std, 3)
        rpy, rot = self._attitude()
        if self.faults.gyro_world_frame:
            gyro = rot @ gyro
        if self.faults.gyro_deg_s:
            gyro = np.degrees(gyro)
        acc = d.sensordata[self._acc_adr : self._acc_adr + 3].copy()
        now = self._steps * self.physics_dt
        stamp = now + stamp_delay * self.physics_dt
        imu = ImuReading(stamp=stamp, rpy=rpy.copy(), gyro=gyro, acc=acc)
        return RobotState(stamp=stamp, imu=imu, q=q, dq=dq, tau=tau, tick=round(now * 1000))

    def ground_truth(self) -> GroundTruth:
        with self._lock:
            d = self.data
            root, root_vel, geom_xpos, kind = self._truth_views
            pos, quat = root[:3].copy(), root[3:].copy()
            vel = root_vel.copy()
            rpy, rot = self._attitude()
            mujoco.mj_kinematics(self.model, d)  # geom poses for the state after the last step
            feet = geom_xpos.take(self._foot_ids, axis=0)  # (a copy, as fancy indexing makes)
            ground = self.terrain_heights(feet[:, :2])
            ncon = d.ncon
            contacts: tuple[str, ...] = ()
            if ncon:
                # A contact is a body geom on the terrain when its geoms' kinds multiply to BODY * TERRAIN. A few
                # contacts a period (usually the feet alone): Python ints cost less than numpy calls on them.
                touching = None
                for g1, g2 in d.contact.geom[:ncon].tolist():
                    k1 = kind[g1]
                    if k1 * kind[g2] == _BODY * _TERRAIN:
                        if touching is None:
                            touching = set()
                        touching.add(self._geom_body_name[g1 if k1 == _BODY else g2])
                if touching:
                    contacts = tuple(sorted(touching))
            lin_vel_world = vel[:3]
            q, dq, tau = self._joint_arrays()
            return GroundTruth(
                time=self._steps * self.physics_dt,
                base_pos=pos,
                base_quat=quat,
                lin_vel_world=lin_vel_world,
                lin_vel_body=rot.T @ lin_vel_world,
                ang_vel_body=vel[3:],
                rpy=rpy.copy(),
                foot_pos=feet,
                foot_clearance=feet[:, 2] - self._foot_radius - ground,
                body_collision=bool(contacts),
                q=q,
                dq=dq,
                tau=tau,
                contacts=contacts,
            )

    def _joint_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of the physical joints' (q, dq, tau) now (rad, rad/s, Nm), actuator order."""
        d = self.data
        q, dq, tau = self._joint_views
        return (
            d.qpos[self._qadr] if q is None else q.copy(),
            d.qvel[self._vadr] if dq is None else dq.copy(),
            d.actuator_force[self._act] if tau is None else tau.copy(),
        )

    def terrain_heights(self, points_xy_world: np.ndarray) -> np.ndarray:
        """Terrain surface height (m) below each world (x, y) point, shape (..., 2) -> (...); from the terrain's
        boxes, not ray casting. Flat ground is z = 0."""
        if self.terrain is None:
            return np.zeros(np.shape(points_xy_world)[:-1])
        return self.terrain.heights(points_xy_world)

    def base_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,), rotation matrix (3, 3)) of the torso in the world, for the state after the last step."""
        with self._lock:
            d = self.data
            pos = d.qpos[self._root_qadr : self._root_qadr + 3].copy()
            return pos, self._attitude()[1].copy()

    @property
    def lock(self) -> threading.RLock | _NullLock:
        """Held while physics steps in real-time mode; hold it to read ``model``/``data`` consistently (a no-op
        lock in lockstep mode)."""
        return self._lock


def _numpy_is_libm() -> bool:
    """Whether numpy's float64 arctan2 and arcsin give the C library's results (math.atan2, math.asin) here: true
    where numpy calls the C library for them, false where it has its own vector code (e.g. SVML on AVX-512
    machines), which differs in the last bit for some inputs. Checked once, on a spread of inputs."""
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal(512), rng.standard_normal(512)
    s = np.concatenate([rng.uniform(-1.0, 1.0, 500), [-1.0, -0.5, 0.0, 0.5, 1.0, 1e-300, -1e-300]])
    return all(np.arctan2(x, y) == math.atan2(x, y) for x, y in zip(a.tolist(), b.tolist())) and all(
        np.arcsin(x) == math.asin(x) for x in s.tolist()
    )


#: The attitude's arctangent and arcsine: the math module's where they equal numpy's bit for bit (ten times faster
#: on one number), numpy's otherwise, so the state and ground truth are `hal.geometry`'s wherever they run.
_atan2, _asin = (math.atan2, math.asin) if _numpy_is_libm() else (np.arctan2, np.arcsin)


def _rpy_and_matrix(quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`hal.geometry.quat_to_rpy` and `hal.geometry.quat_to_matrix` of one wxyz quaternion, bit for bit:
    the same operations in the same order on Python floats (IEEE arithmetic and square root round as numpy's do),
    the transcendental functions as numpy computes them (`_atan2`). A fifth of their cost, which is per-array
    overhead on four numbers (this runs every control period)."""
    w, x, y, z = quat.tolist()
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if not norm > 0.0:  # zero or NaN: numpy's own answer (Python floats raise on 0 / 0)
        return geometry.quat_to_rpy(quat), geometry.quat_to_matrix(quat)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    sin_pitch = 2.0 * (w * y - z * x)
    if sin_pitch == sin_pitch:  # np.clip keeps NaN; min/max would not
        sin_pitch = min(max(sin_pitch, -1.0), 1.0)
    rpy = np.array(
        [
            _atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)),
            _asin(sin_pitch),  # inside [-1, 1] or NaN (both asin's answer NaN with NaN)
            _atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)),
        ]
    )
    rot = np.array(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ]
    ).reshape(3, 3)  # fmt: skip
    return rpy, rot


class _NullLock:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


_COMMAND_FIELDS = ("q", "dq", "tau_ff", "kp", "kd")
_FIELD_SHAPES = ((NUM_JOINTS,),) * len(_COMMAND_FIELDS)


def _run_view(array: np.ndarray, index: np.ndarray) -> np.ndarray | None:
    """``array[index]`` as a view when ``index`` is a run of consecutive addresses, None otherwise."""
    index = np.asarray(index)
    if index.ndim != 1 or not len(index) or not np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return None
    return array[int(index[0]) : int(index[0]) + len(index)]


def _checked(command: JointCommand) -> JointCommand:
    """A private float64 copy of ``command``; ValueError naming the field unless every array is 12 finite values."""
    packed = _packed(command)
    # (the sum is finite when every entry is; a NaN or inf makes it NaN or inf, and an overflow of finite values
    # only sends the command to the field-by-field check, which passes it)
    if packed is None or not math.isfinite(sum(packed.tolist())):
        values = [np.asarray(getattr(command, name), dtype=np.float64) for name in _COMMAND_FIELDS]
        for name, value in zip(_COMMAND_FIELDS, values):
            if value.shape != (NUM_JOINTS,) or not np.all(np.isfinite(value)):
                raise ValueError(f"JointCommand.{name} must be 12 finite values, got shape {value.shape}")
        packed = np.concatenate(values)
    n = NUM_JOINTS
    # views of the one private buffer, in the dataclass's field order (_COMMAND_FIELDS)
    return JointCommand(command.stamp, packed[:n], packed[n : 2 * n], packed[2 * n : 3 * n], packed[3 * n : 4 * n],
                        packed[4 * n :])  # fmt: skip


def _packed(command: JointCommand) -> np.ndarray | None:
    """The command's five arrays in one float64 copy, (60,), when each is a (12,) array of a type that casts to
    float64 (the usual command: the guard's float64 arrays); None otherwise (the caller checks field by field).
    One concatenation: np.array on the list of arrays costs twice as much."""
    try:
        q, dq, tau_ff, kp, kd = command.q, command.dq, command.tau_ff, command.kp, command.kd
        if (q.shape, dq.shape, tau_ff.shape, kp.shape, kd.shape) != _FIELD_SHAPES:
            return None
        return np.concatenate((q, dq, tau_ff, kp, kd), dtype=np.float64)
    except (AttributeError, TypeError, ValueError):  # a list, a string, an object array
        return None


__all__ = [
    "DynamicsRandomisation",
    "GroundTruth",
    "SensorFaults",
    "SimRobot",
    "Spawn",
]
