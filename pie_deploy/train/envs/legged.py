"""The vectorised Lite3 training environment (rsl-rl ``VecEnv``): N robots, each in its own MuJoCo model.

Data flow, one policy step (50 Hz) for all N robots at once::

    actions (N, 12) policy order, raw
      -> clip to +-action_clip; q_des = stand + action * action_scale (card), to SDK order (JointMap, by name)
      -> safety.clip_targets (the deploy guard in POLICY mode: per-step target limit, torque feasibility over one
         period of travel at the speed limit, soft joint limits)
      -> control (N, decimation, 12): the previous target for each robot's system delay, then the new one
      -> mujoco.rollout over N models (thread pool; PD in the actuators; 5 ms x 4 substeps, no Python per step)
      -> qpos, qvel (N, ...) + contact sensors (N, decimation, ...)
      -> rewards (pie_deploy.train.envs.rewards), terminations, curriculum, resets (new randomisation and terrain)
      -> observations: "policy" = o_t from ObservationBuilder.build_batch (the deployment's builder: the card's
         terms, scales, clips, joint map) on noisy measurements; "critic" = noise-free o_t + privileged quantities

Frames and units: world z up; base frame x forward, y left, z up; the free joint's qvel[0:3] is the world-frame
linear velocity and qvel[3:6] the body-frame angular velocity (the IMU gyro), as `hal.sim.robot.SimRobot`
reads them. Joint arrays inside are in SDK order, actions and observations in the card's policy order.

Each robot's model differs (Table II randomisation, terrain level), all with the same size signature. A reset
redraws a robot's randomisation and terrain (rebuilding its model) when its curriculum level changed or with
probability ``REDRAW_P``; otherwise it restarts in the model it had, which keeps resets cheap while falls are frequent.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import mujoco
import numpy as np
import torch
from mujoco import rollout
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from hal import geometry
from hal.geometry import quat_to_rpy, rpy_to_matrix, torso_line_xy
from hal.sim.model import FOOT_GEOMS
from hal.sim.randomisation import Randomisation, draw, rng_for
from hal.sim.terrain import (
    KINDS,
    draw_patch,
    draw_track_patch,
    patch_height,
    patch_terrain,
    profile_height,
    track_profile,
)
from pie_deploy.config.profile import RobotProfile
from pie_deploy.control.observation import ObservationBuilder, projected_gravity
from pie_deploy.control.safety import GuardLimits, clip_targets
from pie_deploy.policy.card import HeightMapSpec, PolicyCard
from pie_deploy.train.config import EnvConfig
from pie_deploy.train.envs import rewards
from pie_deploy.train.envs.plant import FootContact, ModelFactory, Plant, build_plant

#: Probability that a reset without a level change still redraws the robot's randomisation and terrain.
REDRAW_P = 0.25
LEGS = ("FL", "FR", "HL", "HR")
#: Privileged critic inputs after o_t: base velocity x2 (3), base height (1), foot contacts (4), friction (1),
#: payload (1).
PRIVILEGED_SIZE = 10
#: Random stream labels (hal.sim.randomisation.rng_for) of the environment's own draws.
ENV_STREAM = 0x454E56


@dataclass
class EpisodeStats:
    """Finished episodes since the last `LeggedEnv.pop_stats`: returns, lengths (steps), mean planar
    tracking error (m/s), and how each ended."""

    returns: list[float]
    lengths: list[int]
    tracking_error: list[float]
    falls: int
    timeouts: int


class LeggedEnv(VecEnv):
    """N simulated Lite3 robots under one policy card (see the module docstring)."""

    def __init__(self, card: PolicyCard, profile: RobotProfile, cfg: EnvConfig, seed: int = 0) -> None:
        self.card, self.profile, self.cfg = card, profile, cfg
        self.num_envs = n = cfg.num_envs
        self.num_actions = 12
        self.max_episode_length = cfg.max_episode_length
        self.device = "cpu"
        self.seed = seed
        self._rng = rng_for(seed, ENV_STREAM)
        self.builder = ObservationBuilder(card, profile)
        #: The privileged height map's grid (``cfg.height_map``): the PIE card's, which the student's head learns.
        self.height_spec = HeightMapSpec() if cfg.height_map else None
        self._map_memo: tuple[dict[str, np.ndarray], HeightMapSpec, np.ndarray] | None = None  # see `height_map`
        hm = self.height_spec or HeightMapSpec()
        self._height_centre = float(hm.metres(cfg.rewards.base_height_target, np.zeros(1))[0] * hm.scale)
        jm = self.builder.joint_map
        ctl = card.control
        self._stand_pol = ctl.stand_pose_array
        self._scale_pol = ctl.action_scale_array
        self._stand_sdk = jm.to_sdk(self._stand_pol)
        self._kp_cmd = jm.to_sdk(ctl.kp_array)
        self._kd_cmd = jm.to_sdk(ctl.kd_array)
        self._limits = GuardLimits.from_profile(profile, cfg.policy_dt, ctl.max_target_step)
        j = profile.joints
        self._q_lo, self._q_hi = j.lower_array, j.upper_array
        self._soft_lo, self._soft_hi = rewards.soft_limits(self._q_lo, self._q_hi, cfg.rewards.soft_dof_pos_limit)
        self.levels = self._rng.integers(0, min(cfg.terrain.initial_max_level, cfg.terrain.max_level) + 1, n)
        self._tops = np.zeros((n, round(cfg.terrain.size / cfg.terrain.tile) ** 2))
        self._stairs = np.zeros(n, dtype=bool)  # each robot's patch is an obstacle patch (ring staircase/step, track)
        # track patches (cfg.terrain.track_p): each robot's track profile, its finish line and its obstacle's start
        self._track = np.zeros(n, dtype=bool)
        self._track_kind = np.full(n, -1, dtype=np.int64)  # its obstacle's index in hal.sim.terrain.KINDS, -1 off-track
        n_tiles = self._tops.shape[1]
        self._edges = np.full((n, 2 * n_tiles), np.inf)
        self._heights = np.zeros((n, 2 * n_tiles + 1))
        self._half_width = np.zeros(n)
        self._ground = np.zeros(n)
        self._finish = np.full(n, np.inf)
        self._obstacle_start = np.zeros(n)  # (a chain's first obstacle; `_last_obstacle_start` its last)
        self._last_obstacle_start = np.zeros(n)
        #: Each robot's track kind (index into ``track_kinds``) with a per-kind curriculum, else -1 (drawn per patch).
        t = cfg.terrain
        self.columns = np.arange(n) % len(t.track_kinds) if t.track_columns else np.full(n, -1)
        #: Each robot's lowest curriculum level (`TerrainConfig.column_min_level` in a column, else 0).
        self._min_level = np.where(self.columns >= 0, t.column_min_level, 0)
        self.levels = np.maximum(self.levels, self._min_level)
        #: Whether each robot's current patch was drawn below its own level (`TerrainConfig.revisit_p`).
        self._revisit = np.zeros(n, dtype=bool)
        self._rand: list[Randomisation] = [Randomisation()] * n
        self._kp = np.zeros((n, 12))  # per-robot drive numbers of its plant (see Plant), kept as arrays
        self._kd = np.zeros((n, 12))
        self._torque_limit = np.zeros((n, 12))
        self._delay = np.zeros(n, dtype=np.int64)
        self._privileged_plant = np.zeros((n, 2))  # friction, payload kg
        self.terrains: list = [None] * n  # each robot's Terrain (what its depth camera sees)
        self.foot_radius = np.full(n, geometry.FOOT_RADIUS)  # m, each robot's foot sphere
        self._factory = ModelFactory(profile)
        self.plants: list[Plant] = [self._new_plant(i) for i in range(n)]
        m0 = self.plants[0].model
        if mujoco.mj_stateSize(m0, mujoco.mjtState.mjSTATE_FULLPHYSICS) != 1 + m0.nq + m0.nv:
            raise RuntimeError("unexpected MuJoCo state layout (expected time, qpos, qvel)")
        self._nq = m0.nq
        self._sensor = {m0.sensor(i).name: (int(m0.sensor_adr[i]), int(m0.sensor_dim[i])) for i in range(m0.nsensor)}
        self._foot_adr = np.array([self._sensor[f"{g}_contact"][0] for g in FOOT_GEOMS])
        self._torso_adr = self._sensor["TORSO_contact"][0]
        self._limb_adr = np.array([self._sensor[f"{leg}_{ln}_contact"][0] for leg in LEGS for ln in ("THIGH", "SHANK")])
        self._roller = rollout.Rollout(nthread=cfg.threads)
        self._datas = [mujoco.MjData(m0) for _ in range(max(1, cfg.threads))]
        self.state = np.zeros((n, 1 + m0.nq + m0.nv))
        self._control = np.zeros((n, cfg.decimation, 12))
        self._substep = np.arange(cfg.decimation)
        self.commands = np.zeros((n, 3))
        self.last_action = np.zeros((n, 12))
        self.prev_target = np.tile(self._stand_sdk, (n, 1))
        self._dq_prev = np.zeros((n, 12))
        self._air_time = np.zeros((n, 4))
        self._last_contact = np.zeros((n, 4), dtype=bool)
        self._feet_prev: np.ndarray | None = None  # (N, 4, 3) world feet of the last step (the clearance term's)
        rew = cfg.rewards
        weights = rew.weights(np.ones(n, dtype=bool)), rew.weights(np.zeros(n, dtype=bool))
        #: The feet terms cost forward kinematics and terrain look-ups: computed only where one has a weight.
        self._feet_terms = any(np.any(w[name]) for w in weights for name in ("feet_edge", "feet_clearance"))
        self._ep_len = np.zeros(n, dtype=np.int64)
        self.episode_length_buf = torch.from_numpy(self._ep_len)
        self._ep_return = np.zeros(n)
        self._ep_track = np.zeros(n)
        self._stats = EpisodeStats([], [], [], 0, 0)
        self.reward_parts: dict[str, float] = {}
        self._step_track: deque[float] = deque(maxlen=50)
        self._reset(np.arange(n), redraw=False)
        # Spread the episodes over the time limit so that time-outs do not come all at once.
        self._ep_len[:] = self._rng.integers(0, self.max_episode_length, n)
        self._obs = self._observe()

    def set_levels(self, levels: np.ndarray) -> None:
        """Put the robots on curriculum ``levels`` (a resumed run's, one per robot), clipped to the terrain's
        ``max_level``: every robot's patch is drawn anew at its level and its episode restarts (spread over the time
        limit as at the start), so that no robot walks a patch of a level it is not on."""
        self.levels[:] = np.clip(np.asarray(levels, dtype=np.int64), self._min_level, self.cfg.terrain.max_level)
        n = self.num_envs
        self._reset(np.arange(n), rebuild=np.ones(n, dtype=bool))
        self._ep_len[:] = self._rng.integers(0, self.max_episode_length, n)
        self._obs = self._observe()

    # ------------------------------------------------------------------------------------------- models
    def _new_plant(self, i: int) -> Plant:
        cfg = self.cfg
        seed = int(self._rng.integers(0, 2**31))
        self._rand[i] = draw(seed, cfg.ranges) if cfg.randomise else Randomisation()
        t = cfg.terrain
        level = int(self.levels[i])
        # a revisit drawn only when revisits are on, so that runs without them keep their random stream
        if t.revisit_p > 0 and level > self._min_level[i] and self._rng.random() < t.revisit_p:
            level = int(self._rng.integers(self._min_level[i], level))
        self._revisit[i] = level != self.levels[i]
        # the track draw only when tracks are on, so that runs without them keep their random stream
        self._track[i] = t.track_p > 0 and level > 0 and self._rng.random() < t.track_p
        if self._track[i]:
            kind = None if self.columns[i] < 0 else t.track_kinds[self.columns[i]]
            self.terrains[i] = draw_track_patch(level, t, self._rng, self._tops.shape[1], kind)
            prof = track_profile(self.terrains[i], self._edges.shape[1])
            self._edges[i], self._heights[i] = prof.edges, prof.heights
            self._half_width[i], self._ground[i] = prof.half_width, prof.ground_z
            self._finish[i] = self.terrains[i].finish_x
            self._obstacle_start[i] = self.terrains[i].segments[0].obstacle_start
            self._last_obstacle_start[i] = self.terrains[i].segments[-1].obstacle_start
            self._track_kind[i] = KINDS.index(self.terrains[i].segments[0].kind)
            self._tops[i], self._stairs[i] = 0.0, True
        else:
            self._tops[i], self._stairs[i] = draw_patch(level, t, self._rng)
            self.terrains[i] = patch_terrain(self._tops[i], t)
            self._finish[i] = np.inf
            self._track_kind[i] = -1
        contact = self._foot_contact() if cfg.randomise else None
        self.foot_radius[i] = geometry.FOOT_RADIUS if contact is None or contact.radius_m is None else contact.radius_m
        plant = build_plant(
            self.profile,
            self._kp_cmd,
            self._kd_cmd,
            self._rand[i],
            self.terrains[i],
            cfg.physics_dt,
            cfg.decimation,
            contact,
            self._factory,
        )
        self._kp[i], self._kd[i], self._torque_limit[i] = plant.kp, plant.kd, plant.torque_limit
        self._delay[i] = plant.delay_substeps
        self._privileged_plant[i] = (self._rand[i].friction, self._rand[i].payload_kg)
        return plant

    def _foot_contact(self) -> FootContact:
        c, rng = self.cfg.contact, self._rng
        return FootContact(rng.uniform(*c.torsion_m), rng.uniform(*c.radius_m), rng.uniform(*c.timeconst_s))

    @property
    def models(self) -> list[mujoco.MjModel]:
        return [p.model for p in self.plants]

    # ------------------------------------------------------------------------------------------- reset
    def _reset(self, ids: np.ndarray, redraw: bool = True, rebuild: np.ndarray | None = None) -> None:
        if len(ids) == 0:
            return
        self._map_memo = None
        rng = self._rng
        for k, i in enumerate(ids):
            # (a revisited patch, below the robot's level, is never kept: only with revisits on is there one)
            if redraw and (rebuild is None or rebuild[k] or self._revisit[i] or rng.random() < REDRAW_P):
                self.plants[i] = self._new_plant(int(i))
        factor = np.array([self._rand[i].initial_joint_factor for i in ids])
        q0 = np.clip(self._stand_sdk[None] * factor[:, None], self._q_lo, self._q_hi)
        yaw = rng.uniform(-math.pi, math.pi, len(ids))
        on_track = self._track[ids]
        yaw[on_track] *= self.cfg.terrain.track_yaw / math.pi  # along the track, from the same draw
        st = self.state[ids]
        st[:] = 0.0
        st[:, 1:3] = 0.0
        st[:, 3] = [geometry.stand_height(q) for q in q0]
        st[:, 4] = np.cos(yaw / 2)
        st[:, 7] = np.sin(yaw / 2)
        st[:, 8 : 8 + 12] = q0
        self.state[ids] = st
        self.prev_target[ids] = q0
        self.last_action[ids] = 0.0
        self._dq_prev[ids] = 0.0
        self._air_time[ids] = 0.0
        self._last_contact[ids] = False
        if self._feet_prev is not None:
            self._feet_prev[ids] = np.nan  # no swing speed in a new episode's first step
        self._ep_len[ids] = 0
        self._ep_return[ids] = 0.0
        self._ep_track[ids] = 0.0
        self._resample(ids)

    def _resample(self, ids: np.ndarray) -> None:
        c, rng = self.cfg.commands, self._rng
        cmd = np.stack(
            [rng.uniform(*c.vx, len(ids)), rng.uniform(*c.vy, len(ids)), rng.uniform(*c.wz, len(ids))], axis=-1
        )
        still = np.linalg.norm(cmd[:, :2], axis=1) < c.still_below
        cmd[still, :2] = 0.0
        cmd[rng.random(len(ids)) < c.straight_p, 1:] = 0.0
        stairs = self._stairs[ids]
        if stairs.any():  # climb: straight ahead (the spawn faces a random heading, every way is up)
            t = self.cfg.terrain
            cmd[stairs, 0] = rng.uniform(t.stairs_min_vx, c.vx[1], int(stairs.sum()))
            cmd[stairs, 1:] = 0.0
        self.commands[ids] = cmd

    # ------------------------------------------------------------------------------------------- state
    @property
    def kinematics(self) -> dict[str, np.ndarray]:
        """The robots' state behind the current observations (see `_kinematic_state`; do not modify)."""
        return self._kin

    @property
    def episode_time_s(self) -> np.ndarray:
        """Each robot's simulated time since its episode began (s)."""
        return self._ep_len * self.cfg.policy_dt

    def terrain_height(self, xy: np.ndarray) -> np.ndarray:
        """Terrain height (m) under world points ``xy`` (N, ..., 2), robot by robot."""
        height = patch_height(self._tops, xy, self.cfg.terrain)
        if self._track.any():  # the robots on tracks only (their rows of the patch heights are replaced)
            ids = np.flatnonzero(self._track)
            height[ids] = profile_height(self._edges[ids], self._heights[ids], self._half_width[ids],
                                         self._ground[ids], xy[ids])  # fmt: skip
        return height

    def _kinematic_state(self) -> dict[str, np.ndarray]:
        nq = self._nq
        qpos, qvel = self.state[:, 1 : 1 + nq], self.state[:, 1 + nq :]
        rpy = quat_to_rpy(qpos[:, 3:7])
        rot = rpy_to_matrix(rpy)
        return {
            "pos": qpos[:, 0:3],
            "rpy": rpy,
            "rot": rot,  # base to world, (N, 3, 3)
            "gravity": projected_gravity(rpy),
            "lin_vel": np.einsum("nji,nj->ni", rot, qvel[:, 0:3]),
            "ang_vel": qvel[:, 3:6],
            "q": qpos[:, 7:19],
            "dq": qvel[:, 6:18],
        }

    def feet_world(self, kin: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """(N, 4, 3) the foot sphere centres in the world (m), SDK leg order, from ``kin`` (default: the
        `kinematics` behind the current observations)."""
        k = self._kin if kin is None else kin
        return k["pos"][:, None, :] + np.einsum("nij,nlj->nli", k["rot"], geometry.foot_positions(k["q"]))

    def _steer(self, yaw: np.ndarray) -> None:
        """On tracks, with ``heading_gain``: the yaw-rate command towards the track's heading (+x) for the coming
        step from each robot's ``yaw`` (N,) rad (see `TerrainConfig.heading_gain`)."""
        t = self.cfg.terrain
        if not t.heading_gain or not self._track.any():
            return
        ids = np.flatnonzero(self._track)
        self.commands[ids, 2] = np.clip(-t.heading_gain * yaw[ids], *self.cfg.commands.wz)

    def _observe(self) -> TensorDict:
        k = self._kin = self._kinematic_state()
        self._steer(k["rpy"][:, 2])  # before o_t is built: it carries the command
        noise = self.cfg.noise
        rng = self._rng
        n = self.num_envs

        def u(scale: float, dim: int) -> np.ndarray:
            return rng.uniform(-scale, scale, (n, dim)) if scale else 0.0

        policy = self.builder.build_batch(
            k["ang_vel"] + u(noise.gyro, 3),
            k["gravity"] + u(noise.gravity, 3),
            self.commands,
            k["q"] + u(noise.joint_pos, 12),
            k["dq"] + u(noise.joint_vel, 12),
            self.last_action,
        )
        clean = self.builder.build_batch(k["ang_vel"], k["gravity"], self.commands, k["q"], k["dq"], self.last_action)
        height = k["pos"][:, 2] - self.terrain_height(k["pos"][:, None, :2])[:, 0]
        # The privileged map is fed centred on flat ground at the nominal base height (0 there): a teacher that
        # starts from a blind walker with zero weights on it would otherwise see 187 inputs of about -1 everywhere,
        # which act as 187 extra biases and made its first run forget how to walk.
        extra = [] if self.height_spec is None else [self.height_map() - self._height_centre]
        priv = np.concatenate(
            [
                k["lin_vel"] * 2.0,
                height[:, None],
                self._last_contact.astype(np.float64),
                self._privileged_plant,
            ],
            axis=1,
        ).astype(np.float32)
        policy = np.concatenate([policy, *extra], axis=1).astype(np.float32)
        critic = np.concatenate([clean, priv, *extra], axis=1).astype(np.float32)
        return TensorDict({"policy": torch.from_numpy(policy), "critic": torch.from_numpy(critic)}, batch_size=[n])

    @property
    def on_stairs(self) -> np.ndarray:
        """(N,) bool: the robot's patch is a staircase (a copy)."""
        return self._stairs.copy()

    def on_track(self, kind: str) -> np.ndarray:
        """(N,) bool: the robot's patch is a track whose obstacle is of ``kind`` (a new array)."""
        return self._track_kind == KINDS.index(kind)

    def near_obstacle(self, before_m: float, after_m: float) -> np.ndarray:
        """(N,) bool: the robot is on a track, its base from ``before_m`` before its obstacle's start to ``after_m``
        past it (a chain's: before its first, past its last obstacle's start; world x, m; a new array)."""
        x = self._kin["pos"][:, 0]
        return self._track & (x - self._obstacle_start >= -before_m) & (x - self._last_obstacle_start <= after_m)

    def height_map(self, spec: HeightMapSpec | None = None) -> np.ndarray:
        """(N, P) the terrain around each robot on ``spec``'s grid (default `height_spec`), in its units:
        ``HeightMapSpec.metres`` times its scale (what a PIE card's ``height_map`` output means). A new array."""
        hm = spec or self.height_spec or HeightMapSpec()
        k = self._kin
        memo = self._map_memo
        # A student's targets ask for the privileged map's grid in the state the observation was built from: the
        # same numbers (the physics and resets write the state in place, so they drop the memo).
        if memo is not None and memo[0] is k and memo[1] == hm:
            return memo[2].copy()
        pts = hm.world_points(k["pos"][:, :2], k["rpy"][:, 2])
        out = (hm.metres(k["pos"][:, 2], self.terrain_height(pts)) * hm.scale).astype(np.float32)
        self._map_memo = (k, hm, out)
        return out.copy()

    def get_observations(self) -> TensorDict:
        return self._obs

    # ------------------------------------------------------------------------------------------- step
    def physics(self, target: np.ndarray) -> np.ndarray:
        """Advance every robot one policy period towards SDK-order targets (N, 12); returns the sensor data
        (N, decimation, nsensordata). The previous target acts for each robot's delay substeps first."""
        hold = self._substep[None, :] < self._delay[:, None]
        np.copyto(self._control, np.where(hold[..., None], self.prev_target[:, None], target[:, None]))
        states, sensordata = self._roller.rollout(self.models, self._datas, self.state, self._control)
        self._map_memo = None
        self.state[:] = states[:, -1]
        return sensordata

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        cfg = self.cfg
        action = np.clip(actions.detach().cpu().numpy().astype(np.float64), -cfg.action_clip, cfg.action_clip)
        before = self._kin
        q_des = self.builder.joint_map.to_sdk(self._stand_pol + action * self._scale_pol)
        # The guard as deployed in POLICY mode: torque feasible over one period of travel at the speed limit.
        target, _, _, _ = clip_targets(
            self._limits,
            q_des,
            self._kp_cmd,
            self._kd_cmd,
            before["q"],
            before["dq"],
            self.prev_target,
            travel=self._limits.travel,
        )
        sensordata = self.physics(target)
        self.prev_target[:] = target
        k = self._kinematic_state()

        contact = np.any(sensordata[:, :, self._foot_adr] > 0, axis=1)
        touch = contact | self._last_contact
        first_contact = (self._air_time > 0) & touch
        self._air_time += cfg.policy_dt
        air_before = self._air_time.copy()
        self._air_time[touch] = 0.0
        self._last_contact = contact
        torso = np.any(sensordata[:, :, self._torso_adr] > 0, axis=1)
        limbs = np.sum(sensordata[:, -1, self._limb_adr] > 0, axis=1)
        if cfg.terrain.track_torso == "penalty":  # on a track the torso's contact is penalised, not an end
            grazed = torso & self._track
            limbs = limbs + grazed
            torso = torso & ~self._track

        lim = self._torque_limit
        torque = np.clip(self._kp * (target - k["q"]) - self._kd * k["dq"], -lim, lim)
        # terrain under the torso's rear end, centre and front end: the centre's for the base-height term, the
        # lowest for the fall (a climber just past a 0.375 m step's face is 0.07-0.12 m above the step's top under
        # its centre, with its hind feet on the ground)
        under = self.terrain_height(torso_line_xy(k["pos"][:, :2], k["rpy"][:, 2]))
        height = k["pos"][:, 2] - under[:, 1]
        q = rewards.StepQuantities(
            command=self.commands,
            lin_vel=k["lin_vel"],
            ang_vel=k["ang_vel"],
            gravity=k["gravity"],
            base_height=height,
            torque=torque,
            dq=k["dq"],
            dq_prev=self._dq_prev,
            q=k["q"],
            q_soft_lo=self._soft_lo,
            q_soft_hi=self._soft_hi,
            action=action,
            action_prev=self.last_action,
            first_contact=first_contact,
            air_time=air_before,
            collisions=limbs,
            policy_dt=cfg.policy_dt,
        )
        if self._track.any():
            q.on_obstacle = self._track
            q.track_speed = np.where(self._track, self.state[:, 1 + self._nq], 0.0)  # world vx: along the track
        if self._feet_terms:
            q.feet_on_edge, q.clearance_deficit = self._feet_quantities(contact, k)
        reward, parts = rewards.compute(q, cfg.rewards)
        self.reward_parts = {name: float(v.mean()) for name, v in parts.items()}
        self._dq_prev = k["dq"].copy()
        self.last_action = action

        track_err = np.linalg.norm(self.commands[:, :2] - k["lin_vel"][:, :2], axis=1)
        self._step_track.append(float(track_err.mean()))
        self._ep_len += 1
        self._ep_return += reward
        self._ep_track += track_err
        clearance = k["pos"][:, 2] - under.min(axis=1)
        fell = torso | (k["gravity"][:, 2] > cfg.fall_gravity_z) | (clearance < cfg.min_height)
        if cfg.attitude_limits_deg is not None:
            roll, pitch = np.radians(cfg.attitude_limits_deg)
            fell |= (np.abs(k["rpy"][:, 0]) > roll) | (np.abs(k["rpy"][:, 1]) > pitch)
        if cfg.terrain.pit_fall_z is not None:
            fell |= self._track & (k["pos"][:, 2] < cfg.terrain.pit_fall_z)
        # Beside its track (the obstacles span |y| <= half width, flat ground beyond) a robot walks around them: an
        # end without success, or the curriculum promotes it (a specialist learnt to pass 0.6 m steps 1.4-2 m aside).
        fell |= self._track & (np.abs(k["pos"][:, 1]) > self._half_width)
        timeout = self._ep_len >= self.max_episode_length
        if cfg.terrain.obstacle_end_m is not None:  # a climber past its obstacle starts again on a new patch
            walked = np.linalg.norm(k["pos"][:, :2], axis=1)  # from the spawn at (0, 0)
            timeout |= self._stairs & ~self._track & (walked > cfg.terrain.obstacle_end_m)
        timeout |= self._track & (k["pos"][:, 0] > self._finish)  # over the finish line: a success
        timeout &= ~fell
        done = fell | timeout
        resample = (self._ep_len % max(1, round(cfg.commands.resample_s / cfg.policy_dt)) == 0) & ~done
        self._resample(np.flatnonzero(resample))

        ids = np.flatnonzero(done)
        rebuild = self._curriculum(ids, timeout[ids])
        self._stats.returns.extend(self._ep_return[ids].tolist())
        self._stats.lengths.extend(self._ep_len[ids].tolist())
        self._stats.tracking_error.extend((self._ep_track[ids] / np.maximum(self._ep_len[ids], 1)).tolist())
        self._stats.falls += int(fell.sum())
        self._stats.timeouts += int(timeout.sum())
        self._reset(ids, rebuild=rebuild)
        self._obs = self._observe()  # also refreshes self._kin after the resets
        extras = {"time_outs": torch.from_numpy(timeout)}
        return (
            self._obs,
            torch.from_numpy(reward.astype(np.float32)),
            torch.from_numpy(done),
            extras,
        )

    def _feet_quantities(self, contact: np.ndarray, kin: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """(feet in contact on an obstacle's edge (N,), swing clearance deficit (N,)) for the rewards'
        ``feet_edge`` and ``feet_clearance``, from the state after the step (``kin``)."""
        r = self.cfg.rewards
        feet = self.feet_world(kin)
        radius = self.foot_radius[:, None]
        # on an edge: a foot in contact within edge_margin of an edge of its track, within the track's width
        edge_dist = np.min(np.abs(feet[:, :, 0, None] - self._edges[:, None, :]), axis=2)  # +inf pads: far
        inside = np.abs(feet[:, :, 1]) <= self._half_width[:, None]
        on_edge = contact & self._track[:, None] & inside & (edge_dist < r.edge_margin)
        # clearance of a swinging foot over the highest terrain under it and clearance_ahead m ahead (heading)
        yaw = kin["rpy"][:, 2]
        ahead = r.clearance_ahead * np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)[:, None, :]
        probes = np.concatenate([feet[..., :2], feet[..., :2] + ahead], axis=1)  # (N, 8, 2)
        ground = self.terrain_height(probes)
        clearance = feet[..., 2] - radius - np.maximum(ground[:, :4], ground[:, 4:])
        prev = feet if self._feet_prev is None else self._feet_prev
        speed = np.nan_to_num(np.linalg.norm(feet[..., :2] - prev[..., :2], axis=2) / self.cfg.policy_dt)
        self._feet_prev = feet
        deficit = np.maximum(r.clearance_target - clearance, 0.0) * speed * ~contact
        return on_edge.sum(axis=1).astype(np.float64), deficit.sum(axis=1)

    def column_levels(self) -> dict[str, float]:
        """Mean curriculum level of each track kind's robots (per-kind curriculum only; else empty)."""
        kinds = self.cfg.terrain.track_kinds
        return {kind: float(self.levels[self.columns == c].mean()) for c, kind in enumerate(kinds)
                if np.any(self.columns == c)}  # fmt: skip

    def _curriculum(self, ids: np.ndarray, timed_out: np.ndarray) -> np.ndarray:
        """Terrain level up after a time-out with small tracking error (from the top level, with ``redraw_top``, to a
        random one), down after a fall (or, with
        ``demote_error``, after an episode tracked worse than that: a robot that stands still where it should climb
        goes back to where it can walk); an episode on a revisited patch (`TerrainConfig.revisit_p`, below the robot's
        level) moves nothing, nor does a column robot's episode off a track (`TerrainConfig.track_columns`); returns
        which robots' level changed (their model is rebuilt)."""
        t = self.cfg.terrain
        err = self._ep_track[ids] / np.maximum(self._ep_len[ids], 1)
        old = self.levels[ids].copy()
        up = timed_out & (err < t.promote_error)
        down = ~timed_out if t.demote_error is None else ~timed_out | (err > t.demote_error)
        stairs = self._stairs[ids]
        if stairs.any():  # on a staircase the distance walked decides (see TerrainConfig)
            walked = np.linalg.norm(self._kin["pos"][ids, :2], axis=1)  # from the spawn at (0, 0)
            up = np.where(stairs, walked > t.stairs_promote_m, up)
            down = np.where(stairs, ~timed_out | (walked < t.stairs_demote_m), down)
            track = self._track[ids]
            if track.any():  # on a track: over the finish line, or demoted short of the obstacle
                x = self._kin["pos"][ids, 0]
                up = np.where(track, x > self._finish[ids], up)
                down = np.where(track, ~timed_out | (x < self._obstacle_start[ids]), down)
            up &= ~down
        new = np.clip(old + up.astype(np.int64) - down.astype(np.int64), self._min_level[ids], t.max_level)
        if t.redraw_top:  # draws only when set, so that runs without it keep their random stream
            solved = up & (old >= t.max_level)
            new[solved] = self._rng.integers(0, t.max_level + 1, int(solved.sum()))
            new = np.maximum(new, self._min_level[ids])
        # An episode below the robot's level, or a column robot's off its kind's tracks (a rough patch or a ring
        # staircase, drawn 1 - track_p of the time): its level stays. A column's level is its kind's: promoted by
        # the ring staircases, a gap robot sat at level 4 while it crossed a 0.2 m gap 1 time in 4.
        kept = self._revisit[ids] | ((self.columns[ids] >= 0) & ~self._track[ids])
        new = np.where(kept, old, new)
        self.levels[ids] = new
        return new != old

    # ------------------------------------------------------------------------------------------- stats
    def pop_stats(self) -> EpisodeStats:
        stats, self._stats = self._stats, EpisodeStats([], [], [], 0, 0)
        return stats

    @property
    def step_tracking_error(self) -> float:
        """Mean planar tracking error (m/s) over the last 50 policy steps, all robots."""
        return float(np.mean(self._step_track)) if self._step_track else float("nan")

    def close(self) -> None:
        self._roller.close()
