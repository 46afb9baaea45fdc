"""Every number of a training run, as dataclasses (saved into each checkpoint so a resumed run is the same run).

Units: seconds, metres, radians; velocities m/s and rad/s in the base frame (x forward, y left, z up).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hal.sim.randomisation import RandomisationRanges

#: The committed checkpoints (relative to the checkout): the blind walker's, and the privileged teacher's.
BLIND_CHECKPOINT = "policies/checkpoints/lite3_blind_sim.pt"
TEACHER_CHECKPOINT = "policies/checkpoints/pie_teacher.pt"
#: `TerrainConfig.track_torso`'s choices.
TRACK_TORSO = ("end", "penalty")
#: The project's checkout (where the committed checkpoints are).
CHECKOUT = Path(__file__).resolve().parents[2]


def committed_path(name: str) -> Path:
    """``name`` as given when it exists (or is absolute), else relative to the project's checkout (a committed
    file such as `BLIND_CHECKPOINT`). Whether the file is there is the caller's check."""
    path = Path(name)
    return path if path.exists() or path.is_absolute() else CHECKOUT / path


@dataclass(frozen=True)
class CommandConfig:
    """Velocity commands, sampled uniformly per robot at reset and every ``resample_s``.

    A command whose planar speed is below ``still_below`` m/s is set to zero linear velocity (standing still is a
    command too, as in legged_gym).
    """

    vx: tuple[float, float] = (-0.5, 1.0)
    vy: tuple[float, float] = (-0.5, 0.5)
    wz: tuple[float, float] = (-1.0, 1.0)
    resample_s: float = 10.0
    still_below: float = 0.15
    #: Fraction of commands that are straight (vy = 0, wz = 0): deployment's most common command, which a uniform
    #: wz draw almost never gives exactly (the first walker drifted -2 deg/s in yaw at wz = 0).
    straight_p: float = 0.25


@dataclass(frozen=True)
class TerrainConfig:
    """Rough box terrain: a ``size`` x ``size`` m patch of ``tile`` m tiles centred on the spawn, each tile's top
    drawn in [0, level * ``step_per_level``] m. Level 0 is flat. The curriculum moves a robot's level up after an
    episode it survives to the time limit while tracking within ``promote_error`` m/s, down after a fall.

    With probability ``stairs_p`` a robot's patch is a staircase instead
    (`hal.sim.terrain.draw_patch`): rings of tiles around the spawn rising
    ``level * stair_rise_per_level`` m per ring to a landing and down again, with ``tile`` m treads (level 3:
    0.075 m, the trials' stairs level 3; level 6: 0.15 m, their step level 2). A share ``step_share`` of those
    patches is a single step instead (one rise of the same height, a 1 m top, one drop: the trials' step terrain;
    level 3 is their step level 1, level 6 their level 2), its rise ``tile`` m from the spawn or, with
    ``step_spread`` k, 1 to k + 1 tiles out (drawn per patch)."""

    size: float = 6.0
    tile: float = 0.5
    step_per_level: float = 0.01
    max_level: int = 4
    initial_max_level: int = 1
    promote_error: float = 0.25
    #: m/s: an episode tracked worse than this also moves the level down (None: only a fall does).
    demote_error: float | None = None
    stairs_p: float = 0.0
    stair_rise_per_level: float = 0.025
    step_share: float = 0.0
    #: Tiles: a single step's rise lies 1 + k tiles from the spawn, k drawn per patch in 0..``step_spread``. At 0
    #: the rise is 0.5 m out and a robot climbs from its first strides, seeing the step from a standstill; the
    #: trials' step comes after 1.5 m of walking, and of a student trained with the rise at 0.5 m alone, 0.96 of
    #: the robots that stayed up got past a 0.15 m step there, 0.60 with the rise 1.5 m out (its teacher: 0.96,
    #: 0.91). The drop, ``(3 + k) * tile`` m out, stays within ``stairs_promote_m``, so that a promoted robot is
    #: past it.
    step_spread: int = 0
    #: On a staircase the command is straight ahead (vx in [``stairs_min_vx``, vx max], no vy, no yaw rate) and
    #: the level follows the distance walked from the spawn (legged_gym's rule): up past ``stairs_promote_m`` (over
    #: the landing), down after a fall or short of ``stairs_demote_m``.
    stairs_min_vx: float = 0.3
    stairs_promote_m: float = 2.5
    stairs_demote_m: float = 1.0
    #: m from the spawn: on an obstacle patch an episode ends there, as a time-out (the curriculum's success), so
    #: that robots climb again on a new patch rather than walk on past it: the climb is the first 1-2 s of a 20 s
    #: episode, 2-3 % of a rollout's steps otherwise. None: only the time limit ends a climber's episode. At least
    #: ``stairs_promote_m`` (a robot this far is promoted).
    obstacle_end_m: float | None = None
    #: A robot promoted from ``max_level`` goes to a level drawn in 0..``max_level`` (legged_gym's rule for robots
    #: that solve the last level) instead of staying there: with the curriculum at its cap nearly every robot sits
    #: on the top level, and a student fine-tuned on levels 6-7 alone climbed the trials' 0.075 m step (level 3)
    #: worse than their 0.15 m one (0.2-0.4 against 0.4-0.6 of 10 robots). False: the top level keeps them.
    redraw_top: bool = False
    #: Probability that a robot's new patch is drawn at a level below its own (uniform from its lowest level up),
    #: so that a climbing curriculum keeps the easy obstacles in the draw: with its robots moved to levels 3-4 a gap
    #: specialist crossed 0.1 m gaps less often than at 1.6 M steps (0.96 -> 0.83), and a student needs its
    #: teacher's labels at every width. An episode on such a patch leaves the robot's level as it is, and its next
    #: reset draws a new patch. 0: every patch at the robot's level.
    revisit_p: float = 0.0
    #: A track's obstacle above level 1 drawn between its level's size and the level below's (a share U(0, J) of the
    #: difference off the level's): the trials' levels step by 7.5 cm of a step or hurdle, and a step specialist's
    #: curriculum stopped at 0.3 m, every robot falling at the next, 0.375 m. 0: the trials' sizes exactly.
    size_jitter: float = 0.0
    #: Obstacles per track: a track patch chains ``track_chain[0]`` to ``track_chain[1]`` obstacles of its kind and
    #: level (the count drawn uniformly per patch, each obstacle's size and landing drawn for it), each after the
    #: first starting right after the previous one's landing with no run-up of its own, as the proportions suite's gap
    #: chain (three 0.3 m gaps on 0.5 m platforms): a robot that lands must take off again within its landing. The
    #: episode's success and promotion are past the last obstacle, its demotion short of the first. (1, 1): one
    #: obstacle a track (and the random stream of the runs before this option).
    track_chain: tuple[int, int] = (1, 1)
    #: Probability that a patch above level 0 is a track instead (`hal.sim.terrain.draw_track_patch`: the trials'
    #: generator): one obstacle of ``track_kinds`` at the trials' size for the level (training level L = trial level
    #: L), with its proportions drawn per patch in the ranges below (m; ``stair_count`` inclusive). The robot starts
    #: at the track's start facing along it (yaw within +-``track_yaw`` rad), is commanded straight ahead as on a
    #: staircase, and its episode ends as a success at the track's finish line (1 m past the obstacle), which is also
    #: where it is promoted; short of the obstacle it is demoted. 0: no tracks (and the random stream of the runs
    #: before them).
    track_p: float = 0.0
    track_kinds: tuple[str, ...] = ("step", "gap", "stairs", "hurdle")
    stair_count: tuple[int, int] = (3, 8)
    tread: tuple[float, float] = (0.2, 0.45)
    block_length: tuple[float, float] = (0.3, 2.0)
    landing: tuple[float, float] = (0.5, 2.0)
    approach: tuple[float, float] = (0.5, 4.0)
    width: tuple[float, float] = (1.0, 2.0)
    track_yaw: float = 0.1
    #: Per-kind curriculum (legged_gym's terrain columns): robot i always gets tracks of
    #: ``track_kinds[i % len(track_kinds)]``, so its level is its level on that kind and each kind climbs at its
    #: own pace (its episodes on the other patches, 1 - ``track_p`` of them, move no level). False: a kind is drawn
    #: per patch and one level serves them all.
    track_columns: bool = False
    #: On a track the yaw-rate command steers towards the track's heading (+x): wz = clip(``heading_gain`` *
    #: heading error, the command's wz range), recomputed every policy step (legged_gym's heading command turned into
    #: a yaw rate, as the robot is commanded). 0: wz = 0, straight ahead whatever the heading.
    heading_gain: float = 0.0
    #: m, world z: on a track a base below this has fallen into a gap's pit (the track's surface is at 0, the pit's
    #: floor ``pit_depth`` down; over solid track the base-height rule already ends an episode below 0.12 m, over a
    #: pit it measures from the pit's floor) and the episode ends as a fall. None: only the falls of every patch.
    pit_fall_z: float | None = None
    #: m: a training gap's floor this far below the track, drawn per patch (the paper randomises gap depth, so that
    #: a gap is not read as a step down and up; a shallow pit also lets a foot that slips in be recovered, which a
    #: 1 m pit never does). (1, 1): the trials' 1 m, and the random stream of the runs before it.
    pit_depth: tuple[float, float] = (1.0, 1.0)
    #: With ``track_columns``: a robot's level never goes below this, so that a kind's robots keep meeting their kind
    #: (at level 0 a robot gets the rough patches, which hold no gap or hurdle: a gap robot demoted there learnt
    #: nothing of gaps). 0: down to the rough patches, as without columns.
    column_min_level: int = 0
    #: What a torso contact does on a track. ``end``: the episode ends as a fall, as a body collision ends a trial.
    #: ``penalty``: it does not end the episode but counts as one more colliding body in the ``collision`` reward
    #: (the parkour lineage's training: Extreme Parkour ends episodes on attitude and height only and penalises base
    #: contacts). A step specialist rearing at the 0.375 m step touched its edge with its torso, and every one of
    #: its 48 robots ended there, 0.25 m short of the face, so it never learnt what comes after. Off tracks a torso
    #: contact always ends the episode; the studies and the trials always end it.
    track_torso: str = "end"

    def __post_init__(self) -> None:
        from hal.sim.terrain import MAX_STAIR_COUNT, MAX_TRACK_CHAIN, Shape

        if self.track_torso not in TRACK_TORSO:
            raise ValueError(f"track_torso: one of {', '.join(TRACK_TORSO)}, got {self.track_torso!r}")

        if not 0.0 <= self.track_p <= 1.0:
            raise ValueError(f"track_p must be within [0, 1], got {self.track_p}")
        if not 0.0 <= self.revisit_p <= 1.0:
            raise ValueError(f"revisit_p must be within [0, 1], got {self.revisit_p}")
        if not 0.0 <= self.size_jitter <= 1.0:
            raise ValueError(f"size_jitter must be within [0, 1], got {self.size_jitter}")
        low, high = self.track_chain
        if not 1 <= low <= high <= MAX_TRACK_CHAIN:
            raise ValueError(f"track_chain must be (low, high) with 1 <= low <= high <= {MAX_TRACK_CHAIN}, "
                             f"got {self.track_chain}")  # fmt: skip
        unknown = [k for k in self.track_kinds if k not in ("step", "gap", "stairs", "hurdle")]
        if unknown or not self.track_kinds:
            raise ValueError(f"track_kinds: step, gap, stairs, hurdle (ramps are not untilted boxes), got {unknown}")
        lo, hi = self.stair_count
        if not 1 <= lo <= hi <= MAX_STAIR_COUNT or 2 * hi > round(self.size / self.tile) ** 2:
            raise ValueError(f"stair_count must be 1 <= low <= high <= {MAX_STAIR_COUNT}, got {self.stair_count}")
        for name in ("tread", "block_length", "landing", "approach", "width"):
            low, high = getattr(self, name)
            if not low <= high:
                raise ValueError(f"{name}: low must be <= high, got {(low, high)}")
        # the bounds of a track file's proportions, at both ends of each range
        for end in (0, 1):
            Shape(tread=self.tread[end], length=self.block_length[end], landing=self.landing[end],
                  approach=self.approach[end])  # fmt: skip
        if not (self.width[0] >= 0.2 and self.width[1] <= 10.0):
            raise ValueError(f"width must be within [0.2, 10] m, got {self.width}")
        if not 0.0 <= self.track_yaw <= math.pi:
            raise ValueError(f"track_yaw must be within [0, pi], got {self.track_yaw}")
        if not 0.0 <= self.heading_gain <= 10.0:
            raise ValueError(f"heading_gain must be within [0, 10] 1/s, got {self.heading_gain}")
        if not 0.05 <= self.pit_depth[0] <= self.pit_depth[1] <= 10.0:
            raise ValueError(f"pit_depth must be 0.05 <= low <= high <= 10 m, got {self.pit_depth}")
        if not 0 <= self.column_min_level <= self.max_level:
            raise ValueError(f"column_min_level must be within 0..max_level ({self.max_level}), got "
                             f"{self.column_min_level}")  # fmt: skip
        if self.pit_fall_z is not None and not -1.0 < self.pit_fall_z < 0.3:
            raise ValueError(f"pit_fall_z must be within (-1, 0.3) m (above the deepest pit's floor, below a standing "
                             f"base), got {self.pit_fall_z}")  # fmt: skip


@dataclass(frozen=True)
class ContactRanges:
    """Foot/ground contact quantities the URDF does not fix, drawn per robot like Table II (uniform ranges).

    The foot study (docs/foot-contact.md) found each moves a trained trot's yaw drift by up to 10 deg and its speed
    by up to 0.03 m/s, so none is guessed: the feet get condim 4 with a torsional coefficient (m: torque per unit
    normal force; a rubber patch of radius a gives about 2/3 mu a) in ``torsion_m``, 0 being the URDF's point contact;
    the sphere radius in ``radius_m`` about the URDF's 0.022 m; the contact time constant (solref[0], s) in
    ``timeconst_s`` about MuJoCo's 0.02 s default."""

    torsion_m: tuple[float, float] = (0.0, 0.02)
    radius_m: tuple[float, float] = (0.018, 0.026)
    timeconst_s: tuple[float, float] = (0.01, 0.03)


@dataclass(frozen=True)
class NoiseConfig:
    """Uniform noise on the measured quantities fed to the policy (half-widths, before the card's scales)."""

    gyro: float = 0.1  #: rad/s
    gravity: float = 0.05
    joint_pos: float = 0.01  #: rad
    joint_vel: float = 1.0  #: rad/s


#: The reward terms' names, in their order in `pie_deploy.train.envs.rewards.TERMS` (each is a weight field below).
TERM_NAMES = (
    "tracking_lin_vel",
    "tracking_ang_vel",
    "tracking_yaw_fine",
    "tracking_progress",
    "lin_vel_z",
    "ang_vel_xy",
    "orientation",
    "base_height",
    "torques",
    "dof_acc",
    "action_rate",
    "feet_air_time",
    "collision",
    "feet_edge",
    "feet_clearance",
    "dof_pos_limits",
)


@dataclass(frozen=True)
class RewardScales:
    """Weights of the reward terms (see `pie_deploy.train.envs.rewards` for each definition); 0 switches a term
    off. The step reward is the weighted sum times the policy period (legged_gym's convention), clipped at 0 from
    below (``only_positive_rewards``) so that early training does not learn to end episodes."""

    tracking_lin_vel: float = 1.0
    tracking_ang_vel: float = 0.5
    tracking_yaw_fine: float = 0.5
    lin_vel_z: float = -2.0
    ang_vel_xy: float = -0.05
    orientation: float = -1.0
    base_height: float = -10.0
    torques: float = -2e-4
    dof_acc: float = -2.5e-7
    action_rate: float = -0.01
    feet_air_time: float = 1.0
    collision: float = -1.0
    dof_pos_limits: float = -10.0
    tracking_progress: float = 0.0
    feet_edge: float = 0.0
    feet_clearance: float = 0.0
    #: Weights for the robots on an obstacle track instead of the ones above, as (term, weight) pairs: a climber
    #: is judged by other terms than a walker (see `pie_deploy.train.envs.rewards`). Empty: every robot alike.
    on_obstacle: tuple[tuple[str, float], ...] = ()
    #: m: a foot in contact closer than this (along the track) to an obstacle's edge is on the edge.
    edge_margin: float = 0.05
    #: m: a swinging foot should be this far above the highest terrain under it and ``clearance_ahead`` m ahead.
    clearance_target: float = 0.05
    clearance_ahead: float = 0.10
    #: Width of the tracking kernels exp(-err^2 / sigma), (m/s)^2 and (rad/s)^2.
    tracking_sigma: float = 0.25
    #: Width of the fine yaw-rate kernel, (rad/s)^2: 0.04 rad/s of error halves it (the wide kernel loses < 1 %).
    fine_yaw_sigma: float = 0.0025
    #: Target base height above the terrain below it (m): the stand pose's height with a 1 cm margin.
    base_height_target: float = 0.30
    #: Air time (s) that earns nothing; longer swings earn, shorter ones cost.
    air_time_target: float = 0.5
    #: Soft joint range for the limit penalty: this fraction of the hard range, about its middle.
    soft_dof_pos_limit: float = 0.9
    only_positive: bool = True

    def __post_init__(self) -> None:
        unknown = [name for name, _ in self.on_obstacle if name not in TERM_NAMES]
        if unknown:
            raise ValueError(f"on_obstacle: unknown reward terms {unknown} (known: {', '.join(TERM_NAMES)})")
        for name, weight in self.on_obstacle:
            if not math.isfinite(weight):
                raise ValueError(f"on_obstacle: {name} weight must be finite, got {weight}")

    def weights(self, on_obstacle: np.ndarray) -> dict[str, float | np.ndarray]:
        """Each term's weight: a float where every robot has the same, else (N,) by ``on_obstacle`` (N,) bool."""
        override = dict(self.on_obstacle)
        out: dict[str, float | np.ndarray] = {}
        for name in TERM_NAMES:
            weight = getattr(self, name)
            if name in override and on_obstacle.any():
                out[name] = np.where(on_obstacle, override[name], weight)
            else:
                out[name] = weight
        return out


@dataclass(frozen=True)
class EnvConfig:
    """The vectorised environment: robots, physics, episode and randomisation."""

    num_envs: int = 512
    #: Physics step (s) and substeps per action: legged_gym's 5 ms x 4 = one 50 Hz policy period.
    physics_dt: float = 0.005
    decimation: int = 4
    episode_s: float = 20.0
    threads: int = 2
    #: Fall: projected gravity z above this (tilt beyond about 60 deg), or base lower than ``min_height`` m above
    #: the lowest terrain under the torso's length (`hal.geometry.torso_line_xy`: its centre and both ends).
    fall_gravity_z: float = -0.5
    min_height: float = 0.12
    #: deg (roll, pitch): beyond either the episode ends as a fall, as the deployment's attitude cutoff
    #: (``safety.max_roll_deg``, ``safety.max_pitch_deg``) ends a run: a motion the guard would cut on the robot
    #: must not be learnt. None: the tilt of ``fall_gravity_z`` alone.
    attitude_limits_deg: tuple[float, float] | None = None
    #: Actions are clipped to +-this before the action scale (written into the card as ``action_clip``).
    action_clip: float = 10.0
    randomise: bool = True
    #: Privileged: the card's height-map grid (187 values, ``HeightMapSpec`` units, minus their value on flat ground
    #: at ``rewards.base_height_target``) after o_t in the policy's and the critic's observation (the teacher of the
    #: PIE student; never deployable).
    height_map: bool = False
    ranges: RandomisationRanges = field(default_factory=RandomisationRanges)
    contact: ContactRanges = field(default_factory=ContactRanges)
    commands: CommandConfig = field(default_factory=CommandConfig)
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    rewards: RewardScales = field(default_factory=RewardScales)

    @property
    def policy_dt(self) -> float:
        return self.physics_dt * self.decimation

    @property
    def max_episode_length(self) -> int:
        return round(self.episode_s / self.policy_dt)


@dataclass(frozen=True)
class PpoConfig:
    """rsl-rl PPO and model settings (legged_gym's defaults, smaller networks for a 2-core CPU)."""

    num_steps_per_env: int = 24
    actor_hidden: tuple[int, ...] = (256, 128, 64)
    critic_hidden: tuple[int, ...] = (256, 128, 64)
    init_std: float = 1.0
    learning_rate: float = 1e-3
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    clip_param: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    entropy_coef: float = 0.01
    desired_kl: float = 0.01
    max_grad_norm: float = 1.0

    def rsl_rl_cfg(self) -> dict[str, Any]:
        """The runner configuration rsl-rl-lib 5.x reads (``PPO.construct_algorithm``)."""
        dist = {"class_name": "GaussianDistribution", "init_std": self.init_std, "std_type": "scalar"}
        return {
            "num_steps_per_env": self.num_steps_per_env,
            "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
            "multi_gpu": None,
            "algorithm": {
                "class_name": "PPO",
                "learning_rate": self.learning_rate,
                "num_learning_epochs": self.num_learning_epochs,
                "num_mini_batches": self.num_mini_batches,
                "clip_param": self.clip_param,
                "gamma": self.gamma,
                "lam": self.lam,
                "value_loss_coef": 1.0,
                "entropy_coef": self.entropy_coef,
                "max_grad_norm": self.max_grad_norm,
                "use_clipped_value_loss": True,
                "schedule": "adaptive",
                "desired_kl": self.desired_kl,
            },
            "actor": {
                "class_name": "MLPModel",
                "hidden_dims": list(self.actor_hidden),
                "activation": "elu",
                "obs_normalization": False,
                "distribution_cfg": dist,
            },
            "critic": {
                "class_name": "MLPModel",
                "hidden_dims": list(self.critic_hidden),
                "activation": "elu",
                "obs_normalization": False,
            },
        }


@dataclass(frozen=True)
class DaggerConfig:
    """The PIE student by DAgger: the teacher labels every state the student visits; the student (the full PIE
    network) learns the teacher's action and, on its estimator heads, the simulator's ground truth.

    Rollouts: every robot of the environment for ``steps_per_iter`` policy steps per iteration, acting with the
    teacher's action with probability beta (from 1 falling linearly to 0 over ``beta_iters`` iterations), else the
    student's.
    The student's actor may start as the teacher's (``init_actor_from_teacher``).
    Learning: truncated back-propagation through time over ``seq_len``-step sequences drawn from the newest
    ``buffer_iters`` iterations (DAgger's aggregate), ``updates_per_iter`` minibatches of ``batch_seqs`` sequences.
    Loss: the weighted sum of mean squared errors (action against the teacher; ``v_hat``, ``foot_clearance``,
    ``height_map`` against the truth; ``next_obs`` against the next noise-free o_t) plus ``kl`` times the VAE's
    KL divergence of z.
    Export: the exponential moving average of the student's weights over the iterations (decay
    ``weight_average`` per iteration, about the last ``1 / (1 - decay)`` iterations; 0: the last weights). With
    minibatches this small the weights wander from one iteration to the next, and each set walks a little
    differently: exports of one run every 80,000-90,000 env steps (652,800 to 915,200) drifted -7, -12, -24 and
    -8 deg in yaw in the same 20 s walk at 0.5 m/s; the average of those four weights drifted -13 deg, the mean of
    theirs, so the export no longer depends on which iteration happened to be the last. The average is started at
    a resume that has none."""

    teacher: str = BLIND_CHECKPOINT
    #: A second, blind teacher (a PPO checkpoint of o_t alone) that labels the robots whose patch is not a staircase
    #: (flat ground and rough boxes, what a blind walker is trained on); None: ``teacher`` labels every robot. A climber
    #: trained mostly on stairs tracks worse on flat ground than the blind walker (at a 0.5 m/s command in the
    #: training environment, nominal robot: the staircase teacher 0.59 m/s and -8 deg in 20 s, the blind walker
    #: 0.52 m/s and +1 deg), so each robot learns from the specialist of its terrain (as Robot Parkour Learning
    #: distils its specialists into one student).
    flat_teacher: str | None = None
    #: Specialists by track kind, ``(kind, PPO checkpoint)`` pairs: a robot on a track of that kind is labelled by
    #: that privileged teacher instead of ``teacher`` (Robot Parkour Learning distils one specialist per obstacle
    #: into its student; the gap specialist `parkour_gap_1.pt` crosses 0.4 m gaps that the all-kinds teacher it
    #: started from falls into). Empty: ``teacher`` labels every track.
    kind_teachers: tuple[tuple[str, str], ...] = ()
    #: Start the student's actor as the teacher: its layers copied, the first layer's weights on the estimates
    #: (v_hat, foot clearance, z_m, z) zero, so the student acts as the teacher before it has learnt anything.
    init_actor_from_teacher: bool = True
    steps_per_iter: int = 50
    seq_len: int = 25
    buffer_iters: int = 16
    updates_per_iter: int = 4
    batch_seqs: int = 16
    learning_rate: float = 5e-4
    max_grad_norm: float = 1.0
    beta_iters: int = 20
    #: The share of each update's sequences drawn around a moment when the robot was near its track's obstacle
    #: (`focus_window_m` before its start to after it), the rest uniformly over the buffer. A gap is in a student's
    #: map for about a second of an episode, so uniform minibatches of 8-16 sequences see a pit rarely: the
    #: height-map loss spiked only in those batches (0.25-0.5 against 0.01-0.04) and the estimate over the pit
    #: stayed at the ground's (-0.6 against the truth's 2.3) after 6.4 M steps. 0: uniform.
    focus: float = 0.0
    #: The window of `focus`, m before and after the obstacle's start along the track.
    focus_window_m: tuple[float, float] = (1.5, 1.0)
    w_action: float = 1.0
    w_v_hat: float = 1.0
    w_foot_clearance: float = 1.0
    w_height_map: float = 0.1
    w_next_obs: float = 0.1
    kl: float = 1e-3
    weight_average: float = 0.99
    #: The student's depth through a RealSense D435's own errors (``hal.sim.camera.CameraErrors.realsense``: stereo
    #: shadow, invalid discontinuities, z^2 noise times this factor, minimum range), as the ``levels-realsense``
    #: suite shows them; 0: the ideal camera (the shipped student's).
    realsense: float = 0.0
    #: With ``realsense``: the chance that a robot's camera for a new patch has those errors, else the ideal camera
    #: (drawn from the view's own random stream, so the environment's is untouched). A student trained on the
    #: RealSense's depth alone climbed the trials' ideal-camera stairs and steps worse than with the errors it knew
    #: (``levels`` stairs and step level 2: 0.6 / 0.5 against 0.9 / 1.0 in ``levels-realsense``, 2.04 M steps):
    #: both cameras in training, so that it walks with either. 1: every robot's camera has them.
    realsense_share: float = 1.0


@dataclass(frozen=True)
class TrainConfig:
    """One run: what to train, how long, and how often to write checkpoints and curves."""

    stage: str = "blind"
    total_steps: int = 50_000_000  #: policy steps summed over robots
    seed: int = 0
    env: EnvConfig = field(default_factory=EnvConfig)
    ppo: PpoConfig = field(default_factory=PpoConfig)
    dagger: DaggerConfig = field(default_factory=DaggerConfig)
    #: A new run's actor and critic start from this PPO checkpoint (inputs it lacks get zero weights).
    init_from: str | None = None
    checkpoint_every_s: float = 180.0
    log_every: int = 10  #: iterations between train.log lines

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def config_from_dict(data: dict) -> TrainConfig:
    """A `TrainConfig` back from its ``to_dict`` form (as stored in a checkpoint)."""
    env = dict(data["env"])
    env["ranges"] = RandomisationRanges(**{k: tuple(v) for k, v in env["ranges"].items()})
    env["commands"] = CommandConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in env["commands"].items()})
    env["terrain"] = TerrainConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in env["terrain"].items()})
    env["noise"] = NoiseConfig(**env["noise"])
    if "contact" in env:
        env["contact"] = ContactRanges(**{k: tuple(v) for k, v in env["contact"].items()})
    if env.get("attitude_limits_deg") is not None:
        env["attitude_limits_deg"] = tuple(env["attitude_limits_deg"])
    rew = dict(env["rewards"])
    rew["on_obstacle"] = tuple((str(k), float(w)) for k, w in rew.get("on_obstacle", ()))
    env["rewards"] = RewardScales(**rew)
    ppo = {k: tuple(v) if isinstance(v, list) else v for k, v in data["ppo"].items()}
    rest = {k: v for k, v in data.items() if k not in ("env", "ppo", "dagger")}
    dagger = dict(data.get("dagger", {}))
    dagger["kind_teachers"] = tuple((str(k), str(p)) for k, p in dagger.get("kind_teachers", ()))
    if "focus_window_m" in dagger:
        dagger["focus_window_m"] = tuple(dagger["focus_window_m"])
    dagger = DaggerConfig(**dagger)
    return TrainConfig(env=EnvConfig(**env), ppo=PpoConfig(**ppo), dagger=dagger, **rest)
