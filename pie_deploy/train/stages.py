"""What ``pie-deploy train blind|pie`` runs: configure, train (or resume), export the policy with its card.

Stage ``blind``: PPO on the blind walker's card (`pie_deploy.train.export.blind_card_dict`), exported to
``<out>/lite3_blind_sim.onnx``. Stage ``teacher``: PPO from the blind walker with a privileged height map, on
staircases (a checkpoint, never an ONNX). Stage ``pie``: the PIE network by DAgger from a teacher
(`pie_deploy.train.student.dagger`: the blind walker's checkpoint by default, ``--teacher`` for another),
exported to ``<out>/pie_sim.onnx``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

from hal.sim.terrain import STEP_RINGS
from pie_deploy.config.profile import RobotProfile, load_profile
from pie_deploy.errors import UserError, check_file
from pie_deploy.policy.card import PolicyCard, card_from_dict
from pie_deploy.policy.pie_net import BlindMLP
from pie_deploy.train.config import (
    BLIND_CHECKPOINT,
    TEACHER_CHECKPOINT,
    DaggerConfig,
    TerrainConfig,
    TrainConfig,
    committed_path,
    config_from_dict,
)
from pie_deploy.train.export import actor_state_dict, blind_card_dict, export_policy
from pie_deploy.train.student.dagger import load_teacher, student_card_dict, train_student
from pie_deploy.train.student.parity_log import record_training_log
from pie_deploy.train.trainer import CHECKPOINT, TrainResult, checkpoint_path, load_checkpoint, train

STAGES = ("blind", "teacher", "pie")
EXPORT_NAME = {"blind": "lite3_blind_sim.onnx", "pie": "pie_sim.onnx"}
PARITY_LOG = "parity_log.npz"
#: Default length of a PIE run (env steps): DAgger needs far fewer samples than PPO.
PIE_STEPS = 2_000_000
#: Robots of a PIE run: each renders its own depth, so fewer than PPO's.
PIE_ENVS = 32
#: Default length of a teacher run (env steps): PPO from the blind walker on staircases.
TEACHER_STEPS = 30_000_000
#: Training recipes of ``train teacher --recipe``: the staircase teacher (the shipped ``pie_teacher.pt``'s) and
#: the parkour teacher (`parkour_teacher_config`).
RECIPES = ("stairs", "parkour")
#: Default length of a parkour teacher run (env steps); a run this long spans sessions (``--resume``).
PARKOUR_STEPS = 300_000_000


@dataclass
class StageReport:
    result: TrainResult
    onnx: Path | None
    card: PolicyCard | None  #: None for the teacher (privileged inputs: a checkpoint, never an ONNX)
    parity_max_abs: float


def resolve_config(
    stage: str, steps: int | None, envs: int | None, seed: int | None, resume: Path | None,
    teacher: Path | None = None, flat_teacher: Path | None = None, step_share: float | None = None,
    max_level: int | None = None, obstacle_end_m: float | None = None, step_spread: int | None = None,
    redraw_top: bool | None = None, track_p: float | None = None, recipe: str | None = None,
    profile: RobotProfile | None = None, no_next_obs: bool = False, kinds: tuple[str, ...] | None = None,
    init_from: Path | None = None, kind_teachers: dict[str, Path] | None = None, entropy_coef: float | None = None,
    revisit_p: float | None = None, realsense: float | None = None, size_jitter: float | None = None,
    track_chain: int | None = None, track_torso: str | None = None,
    realsense_share: float | None = None, seq_len: int | None = None, batch_seqs: int | None = None,
    updates_per_iter: int | None = None, learning_rate: float | None = None,
    height_map_weight: float | None = None, focus: float | None = None,
) -> TrainConfig:  # fmt: skip
    """The run's config: the checkpoint's when resuming (``steps``/``envs`` may change it), else the defaults;
    ``teacher`` (stage ``pie``, a new run) names the teacher's PPO checkpoint; ``flat_teacher`` (stage ``pie``, new
    or resumed) a blind walker's, which then labels the robots that are not on a staircase; ``step_share`` (stages
    ``teacher`` and ``pie``, new or resumed) the share of the staircase patches that are single steps instead;
    ``max_level`` (any stage, new or resumed) the highest terrain curriculum level (a resumed run's robots above it
    go down to it); ``obstacle_end_m`` (stages ``teacher`` and ``pie``, new or resumed) the distance from the spawn
    at which an episode on a staircase or step ends as a success (``TerrainConfig.obstacle_end_m``); ``step_spread``
    (stages ``teacher`` and ``pie``, new or resumed) how many tiles farther out a single step's rise may lie
    (``TerrainConfig.step_spread``); ``redraw_top`` (any stage, new or resumed) sends robots promoted from the top
    level to a random one (``TerrainConfig.redraw_top``); ``track_p`` (stages ``teacher`` and ``pie``, new or
    resumed) the share of the patches above level 0 that are tracks (``TerrainConfig.track_p``); ``recipe`` (stage
    ``teacher``, a new run) ``stairs`` (default) or ``parkour`` (`parkour_teacher_config`, with ``profile``'s
    attitude limits); ``no_next_obs`` (stage ``pie``, a new run) trains the student without its successor-state
    estimate (``DaggerConfig.w_next_obs`` 0: the paper's "PIE w/o o_hat_{t+1}" ablation); ``kinds`` (stages
    ``teacher`` and ``pie``, new or resumed) the track kinds drawn (``TerrainConfig.track_kinds``: a specialist on
    one kind, say); ``init_from`` (a new run) starts a PPO run's actor and critic from another PPO run's checkpoint
    instead of the stage's default (a recipe's new terrain from a run's weights), or a student's whole network from
    another student's exported weights (see `check_student_init`);
    ``kind_teachers`` (stage ``pie``, new or resumed: a resumed run's specialists are replaced by these, all of them,
    as ``flat_teacher`` replaces its flat teacher) a privileged specialist per track kind that labels the robots on
    that kind's tracks (`DaggerConfig.kind_teachers`; see `check_kind_teachers`); ``entropy_coef`` (stages
    ``blind`` and ``teacher``, new or resumed) PPO's entropy bonus (`PpoConfig.entropy_coef`); ``revisit_p``
    (stages ``teacher`` and ``pie``, new or resumed) the share of patches drawn below a robot's level
    (`TerrainConfig.revisit_p`); ``realsense`` (stage ``pie``, a new run) the student's depth through the RealSense
    error model with its noise times this factor (`DaggerConfig.realsense`); ``realsense_share`` (stage ``pie``
    with that camera, new or resumed) the share of the cameras that have its errors, the rest ideal
    (`DaggerConfig.realsense_share`); ``seq_len``, ``batch_seqs`` and ``updates_per_iter`` (stage ``pie``, new or
    resumed) the DAgger update's sequence length and count and the updates per iteration (`DaggerConfig`);
    ``height_map_weight`` (stage ``pie``, new or resumed) the height-map estimate's loss weight
    (`DaggerConfig.w_height_map`); ``focus`` (stage ``pie``, new or resumed) the share of the update's sequences
    drawn near an obstacle (`DaggerConfig.focus`); ``learning_rate`` (stage ``pie``, new or
    resumed) the student's Adam step size (`DaggerConfig.learning_rate`: a resumed run's optimiser keeps its moments
    and takes this rate); ``size_jitter`` (stages ``teacher`` and ``pie``, new or resumed)
    track obstacles drawn between their level's size and the level below's (`TerrainConfig.size_jitter`);
    ``track_chain`` (stages ``teacher`` and ``pie``, new or resumed) 1 to that many obstacles a track
    (`TerrainConfig.track_chain`); ``track_torso`` (stages ``teacher`` and ``pie``, new or resumed) what a torso
    contact does on a track (`TerrainConfig.track_torso`)."""
    if stage not in STAGES:
        raise UserError(f"unknown training stage {stage!r} ({', '.join(STAGES)})")
    if recipe is not None and (stage != "teacher" or resume is not None or recipe not in RECIPES):
        raise UserError(f"--recipe {recipe}: one of {', '.join(RECIPES)}, for a new train teacher run (a resumed run "
                        "keeps its own)")  # fmt: skip
    if init_from is not None:
        if resume is not None:
            raise UserError("--init-from is for a new run (a resumed run goes on from its own checkpoint)")
        source = config_from_dict(load_checkpoint(checkout_path(str(init_from)))["config"])
        if stage == "pie" and source.stage != "pie":
            raise UserError(f"--init-from {init_from}: a checkpoint of stage {source.stage!r}; a student starts from "
                            "another student's (train pie) checkpoint")  # fmt: skip
        if stage != "pie" and source.stage not in ("blind", "teacher"):
            raise UserError(f"--init-from {init_from}: a checkpoint of stage {source.stage!r}, not a PPO run's")
    if no_next_obs and (stage != "pie" or resume is not None):
        raise UserError("--no-next-obs is for a new train pie run (a resumed run keeps its own)")
    if teacher is not None and (stage != "pie" or resume is not None):
        raise UserError("--teacher is for a new train pie run (a resumed run keeps its teacher)")
    if kind_teachers and stage != "pie":
        raise UserError("--teacher-for is for train pie (a specialist labels a student's robots)")
    if flat_teacher is not None and stage != "pie":
        raise UserError("--flat-teacher is for train pie")
    if step_share is not None and stage == "blind":
        raise UserError("--step-share is for train teacher and train pie (the blind walker has no staircases)")
    if resume is not None:
        path = checkpoint_path(resume)
        if not path.is_file():
            raise UserError(f"{resume}: no checkpoint to resume from (a .pt file or a run directory with {CHECKPOINT})")
        cfg = config_from_dict(load_checkpoint(path)["config"])
        if cfg.stage != stage:
            raise UserError(f"{resume}: the checkpoint is of stage {cfg.stage!r}, not {stage!r}")
    elif stage == "pie":
        # The student trains on the teacher's own environment (terrain, randomisation, noise), with fewer robots.
        dagger = DaggerConfig() if teacher is None else DaggerConfig(teacher=str(teacher))
        if no_next_obs:
            dagger = replace(dagger, w_next_obs=0.0)
        teacher_cfg = config_from_dict(load_checkpoint(teacher_path(dagger))["config"])
        cfg = TrainConfig(stage=stage, total_steps=PIE_STEPS, dagger=dagger,
                          env=replace(teacher_cfg.env, num_envs=PIE_ENVS))  # fmt: skip
    elif stage == "teacher" and recipe == "parkour":
        cfg = parkour_teacher_config(profile or load_profile())
    elif stage == "teacher":
        cfg = teacher_config(config_from_dict(load_checkpoint(checkout_path(BLIND_CHECKPOINT))["config"]))
    else:
        cfg = TrainConfig(stage=stage)
    if flat_teacher is not None:
        cfg = replace(cfg, dagger=replace(cfg.dagger, flat_teacher=str(flat_teacher)))
    if step_share is not None:
        cfg = replace(cfg, env=replace(cfg.env, terrain=replace(cfg.env.terrain, step_share=float(step_share))))
    if obstacle_end_m is not None:
        if stage == "blind":
            raise UserError("--end-past is for train teacher and train pie (the blind walker has no staircases)")
        terrain = cfg.env.terrain
        if not terrain.stairs_promote_m <= obstacle_end_m <= terrain.size:
            raise UserError(f"--end-past {obstacle_end_m:g}: must be between the curriculum's promotion distance "
                            f"{terrain.stairs_promote_m:g} m and the patch size {terrain.size:g} m")  # fmt: skip
        cfg = replace(cfg, env=replace(cfg.env, terrain=replace(terrain, obstacle_end_m=float(obstacle_end_m))))
    if step_spread is not None:
        cfg = replace(cfg, env=replace(cfg.env, terrain=spread_steps(cfg.env.terrain, stage, int(step_spread))))
    if max_level is not None:
        cfg = replace(cfg, env=replace(cfg.env, terrain=replace(cfg.env.terrain, max_level=int(max_level))))
    if redraw_top is not None:
        cfg = replace(cfg, env=replace(cfg.env, terrain=replace(cfg.env.terrain, redraw_top=bool(redraw_top))))
    if track_p is not None:
        cfg = _obstacle_terrain(cfg, stage, "--tracks", track_p=float(track_p))
    if kinds is not None:
        try:
            cfg = _obstacle_terrain(cfg, stage, "--kinds", track_kinds=tuple(kinds))
        except ValueError as exc:
            raise UserError(f"--kinds {','.join(kinds)}: {exc}") from None
    if kind_teachers:
        pairs = check_kind_teachers(kind_teachers, cfg.dagger.teacher, cfg.env.terrain.track_kinds)
        cfg = replace(cfg, dagger=replace(cfg.dagger, kind_teachers=pairs))
    if realsense is not None:
        if stage != "pie" or resume is not None:
            raise UserError("--realsense is for a new train pie run (a resumed run keeps its camera)")
        cfg = replace(cfg, dagger=replace(cfg.dagger, realsense=float(realsense)))
    if realsense_share is not None:
        if stage != "pie" or not cfg.dagger.realsense:
            raise UserError("--realsense-share is for train pie with the RealSense camera (--realsense, or a resumed "
                            "run that has it)")  # fmt: skip
        cfg = replace(cfg, dagger=replace(cfg.dagger, realsense_share=float(realsense_share)))
    # The student's update options: (option, value, its DaggerConfig field, the field's type), each new or resumed,
    # for train pie only.
    updates = (("--seq-len", seq_len, "seq_len", int), ("--batch-seqs", batch_seqs, "batch_seqs", int),
               ("--updates-per-iter", updates_per_iter, "updates_per_iter", int),
               ("--height-map-weight", height_map_weight, "w_height_map", float),
               ("--focus", focus, "focus", float),
               ("--learning-rate", learning_rate, "learning_rate", float))  # fmt: skip
    for option, value, _, _ in updates:
        if value is not None and stage != "pie":
            raise UserError(f"{option} is for train pie (the student's DAgger updates)")
    if seq_len is not None and not 2 <= seq_len <= cfg.dagger.steps_per_iter:
        raise UserError(f"--seq-len {seq_len}: must be 2 to the rollout's {cfg.dagger.steps_per_iter} steps "
                        "(a sequence lies within one rollout)")  # fmt: skip
    given = {name: kind(value) for _, value, name, kind in updates if value is not None}
    if given:
        cfg = replace(cfg, dagger=replace(cfg.dagger, **given))
    if revisit_p is not None:
        cfg = _obstacle_terrain(cfg, stage, "--revisit", revisit_p=float(revisit_p))
    if size_jitter is not None:
        cfg = _obstacle_terrain(cfg, stage, "--size-jitter", size_jitter=float(size_jitter))
    if track_chain is not None:
        cfg = _obstacle_terrain(cfg, stage, "--track-chain", track_chain=(1, int(track_chain)))
    if track_torso is not None:
        try:
            cfg = _obstacle_terrain(cfg, stage, "--track-torso", track_torso=track_torso)
        except ValueError as exc:
            raise UserError(f"--track-torso {track_torso}: {exc}") from None
    if entropy_coef is not None:
        if stage == "pie":
            raise UserError("--entropy-coef is for train blind and train teacher (PPO; the student learns by DAgger)")
        cfg = replace(cfg, ppo=replace(cfg.ppo, entropy_coef=float(entropy_coef)))
    if init_from is not None:
        cfg = replace(cfg, init_from=str(checkout_path(str(init_from))))
        if stage == "pie":
            check_student_init(cfg)
    if steps is not None:
        cfg = replace(cfg, total_steps=steps)
    if envs is not None:
        cfg = replace(cfg, env=replace(cfg.env, num_envs=envs))
    if seed is not None and resume is None:
        cfg = replace(cfg, seed=seed)
    return cfg


def check_student_init(cfg: TrainConfig) -> None:
    """A new student may start from another student's weights (``cfg.init_from``) only where they fit its network
    exactly (the same card observation, height map and heads): one line before any work otherwise."""
    from pie_deploy.train.student.dagger import build_student, student_weights

    teacher_cfg = config_from_dict(load_checkpoint(teacher_path(cfg.dagger))["config"])
    card = card_from_dict(student_card_dict(teacher_cfg, next_obs=cfg.dagger.w_next_obs > 0), "student card")
    want = {k: tuple(v.shape) for k, v in build_student(card, cfg.seed).state_dict().items()}
    have = {k: tuple(v.shape) for k, v in student_weights(load_checkpoint(Path(str(cfg.init_from)))).items()}
    if want != have:
        differ = sorted(set(want) ^ set(have)) or sorted(k for k in want if want[k] != have[k])
        raise UserError(f"--init-from {cfg.init_from}: a student of another shape than this run's ({differ[0]} "
                        f"and {len(differ) - 1} more differ)")  # fmt: skip


def _obstacle_terrain(cfg: TrainConfig, stage: str, option: str, **fields: object) -> TrainConfig:
    """``cfg`` with its terrain's ``fields`` replaced; one line for the blind walker, whose terrain has no
    obstacles (``option`` names what was asked)."""
    if stage == "blind":
        raise UserError(f"{option} is for train teacher and train pie (the blind walker has no obstacles)")
    return replace(cfg, env=replace(cfg.env, terrain=replace(cfg.env.terrain, **fields)))


def check_kind_teachers(
    kind_teachers: dict[str, Path], teacher: str, track_kinds: tuple[str, ...]
) -> tuple[tuple[str, str], ...]:
    """``--teacher-for`` as `DaggerConfig.kind_teachers`, refused in one line before any work unless each kind is
    one the student's tracks draw (``track_kinds``, the teacher's) and each checkpoint a privileged PPO teacher that
    reads the same o_t as ``teacher`` (the same observation terms, scales and clips, and the height map)."""
    main = config_from_dict(load_checkpoint(checkout_path(teacher))["config"])
    want = blind_card_dict(main.env, main.ppo.actor_hidden)["observation"]
    pairs = []
    for kind, path in sorted(kind_teachers.items()):
        if kind not in track_kinds:
            raise UserError(f"--teacher-for {kind}: the student's tracks draw {', '.join(track_kinds)} (its "
                            f"teacher's kinds), not {kind!r}")  # fmt: skip
        cfg = config_from_dict(load_checkpoint(checkout_path(str(path)))["config"])
        if cfg.stage != "teacher" or not cfg.env.height_map:
            raise UserError(f"--teacher-for {kind}={path}: a checkpoint of stage {cfg.stage!r}"
                            f"{'' if cfg.env.height_map else ' without the height map'}; expected a privileged "
                            "teacher's (train teacher)")  # fmt: skip
        if blind_card_dict(cfg.env, cfg.ppo.actor_hidden)["observation"] != want:
            raise UserError(f"--teacher-for {kind}={path}: its observation differs from the teacher's ({teacher}): "
                            "a specialist must read the o_t the student is labelled on")  # fmt: skip
        pairs.append((kind, str(path)))
    return tuple(pairs)


def spread_steps(terrain: TerrainConfig, stage: str, spread: int) -> TerrainConfig:
    """``terrain`` with single steps up to ``spread`` tiles farther out, refused where a step's drop would lie
    beyond the curriculum's promotion distance (a promoted robot would not have to come down)."""
    if stage == "blind":
        raise UserError("--step-spread is for train teacher and train pie (the blind walker has no steps)")
    drop = STEP_RINGS.index(1) + STEP_RINGS.count(1)  # the first flat ring past the step, at spread 0
    widest = min(len(STEP_RINGS) - drop, math.floor(terrain.stairs_promote_m / terrain.tile + 1e-9) - drop)
    if not 0 <= spread <= widest:
        raise UserError(f"--step-spread {spread}: must be 0-{widest}, so that the step's drop "
                        f"({(drop + spread) * terrain.tile:g} m out) lies within the promotion distance "
                        f"{terrain.stairs_promote_m:g} m")  # fmt: skip
    return replace(terrain, step_spread=spread)


def run_stage(
    cfg: TrainConfig,
    out: Path,
    resume: Path | None = None,
    profile: RobotProfile | None = None,
    progress: bool = True,
) -> StageReport:
    """Train ``cfg`` into ``out`` (continuing ``resume``), then export the policy into ``out``."""
    profile = profile or load_profile()
    if cfg.stage == "teacher":
        card = card_from_dict(blind_card_dict(cfg.env, cfg.ppo.actor_hidden), "teacher's card")
        result, _, env = train(cfg, card, profile, out, resume=resume, progress=progress)
        env.close()
        return StageReport(result, None, None, float("nan"))
    path = out / EXPORT_NAME[cfg.stage]
    if cfg.stage == "pie":
        teacher, teacher_cfg = load_teacher(teacher_path(cfg.dagger))
        flat = None if cfg.dagger.flat_teacher is None else load_flat_teacher(cfg.dagger.flat_teacher)
        specialists = {kind: load_teacher(checkout_path(p))[0] for kind, p in cfg.dagger.kind_teachers}
        next_obs = cfg.dagger.w_next_obs > 0
        card_data = student_card_dict(teacher_cfg, profile.safety.max_target_step, next_obs=next_obs)
        card = card_from_dict(card_data, "student card")
        result, trainer = train_student(cfg, card, profile, teacher, out, resume=resume, progress=progress,
                                        flat_teacher=flat, kind_teachers=specialists)  # fmt: skip
        # The exported student (the weights' moving average) is the one the parity log rolls out.
        weights = trainer.export_state_dict()
        trainer.model.load_state_dict(weights)
        trainer.env.close()
        # The environment's own parity log: `pie-deploy parity <out>/parity_log.npz` must find no disagreement.
        record_training_log(trainer).save(out / PARITY_LOG)
    else:
        card_data = blind_card_dict(cfg.env, cfg.ppo.actor_hidden, profile.safety.max_target_step)
        card = card_from_dict(card_data, "training card")
        result, alg, env = train(cfg, card, profile, out, resume=resume, progress=progress)
        env.close()
        weights = actor_state_dict(alg)
    trained, worst = export_policy(weights, card_data, cfg, result.env_steps, result.wall_s, path, profile)
    return StageReport(result, path, trained, worst)


def checkout_path(name: str) -> Path:
    """A training checkpoint named as `committed_path` finds it; one line when it is
    not there."""
    path = committed_path(name)
    if path.is_dir():
        check_file(path, "training checkpoint")  # one line: is a directory
    if not path.is_file():
        raise UserError(f"train: no checkpoint at {name} (train the stage before it first)")
    return path


def load_flat_teacher(name: str) -> BlindMLP:
    """The blind walker that labels the patches that are not staircases: a PPO checkpoint of o_t alone (one line
    when it is not)."""
    model, cfg = load_teacher(checkout_path(name))
    if cfg.env.height_map:
        raise UserError(f"--flat-teacher {name}: a privileged checkpoint (height map); expected a blind walker's")
    return model


def teacher_path(dagger: DaggerConfig) -> Path:
    """The PIE student's teacher checkpoint (see `checkout_path`)."""
    return checkout_path(dagger.teacher)


def teacher_config(blind: TrainConfig) -> TrainConfig:
    """The privileged teacher: the blind walker's run with the height map in its observation, staircases in its
    terrain (rises up to 0.25 m, 7 m patches so the last ring steps down to the plane), starting from its weights."""
    terrain = replace(blind.env.terrain, size=7.0, stairs_p=0.7, max_level=10, initial_max_level=2,
                      promote_error=0.3, demote_error=0.4)  # fmt: skip
    env = replace(blind.env, height_map=True, terrain=terrain)
    start = str(checkout_path(BLIND_CHECKPOINT))
    return replace(blind, stage="teacher", total_steps=TEACHER_STEPS, env=env, init_from=start)


#: The parkour teacher's weights for the robots on an obstacle track (`RewardScales.on_obstacle`; each weight's
#: reason is in `pie_deploy.train.envs.rewards`).
PARKOUR_ON_OBSTACLE = (
    ("tracking_lin_vel", 0.0),
    ("tracking_progress", 1.5),
    ("base_height", 0.0),
    ("lin_vel_z", -0.5),
    ("orientation", -0.3),
    ("collision", -10.0),
    ("feet_edge", -1.0),
    ("feet_clearance", -4.0),
)


def parkour_teacher_config(profile: RobotProfile) -> TrainConfig:
    """The parkour teacher: the staircase teacher's run (``pie_teacher.pt``: its height map, randomisation and
    weights to start from) on the trials' obstacles, with the terms the parkour lineage found necessary.

    * Terrain: three patches in four above level 0 are tracks from the trials' generator (`hal.sim.terrain.chain`:
      step, gap, stairs, hurdle at the trials' size for the level, proportions drawn per patch), the rest the
      teacher's rough boxes and ring staircases. One kind per robot (``track_columns``): a per-kind curriculum from
      level 1 to 10, promoted over the finish line, demoted short of the obstacle, a robot promoted from level 10
      sent to a random level.
    * Gap floors 0.3-1 m below the track (the paper randomises gap depth; a foot slipping into a shallow pit can
      be recovered, into the trials' 1 m pit never), and a column's robots never below level 1 (at level 0 they
      would walk the rough patches, which hold no gap or hurdle).
    * Approaches of 0.5-2 m (the trials' 1.5 m within them; the teacher sees the obstacle in its height map from
      the start, so a longer run-up is only walking, which the other patches teach).
    * Commands on a track: straight ahead at 0.3-1 m/s, the yaw rate steering towards the track's heading (gain 1
      per second; the spawn's heading within +-0.3 rad of it), as a suite holding heading commands it.
    * Terminations: the deployment's own attitude cutoff (the profile's roll and pitch limits, 30 and 45 deg on the
      Lite3: a climb that needs more would be cut by the guard on the robot, so training must not learn it), a fall
      into a gap's pit, leaving the track's width (a robot beside the obstacles walks around them).
    * Rewards on a track (`PARKOUR_ON_OBSTACLE`): progress towards the finish instead of body-frame velocity
      tracking, no base-height term, relaxed vertical-speed and orientation terms, thigh and shank collisions at
      -10, feet on edges, swing-foot clearance over the terrain ahead.
    """
    base = config_from_dict(load_checkpoint(checkout_path(TEACHER_CHECKPOINT))["config"])
    env = base.env
    terrain = replace(env.terrain, track_p=0.75, track_kinds=("step", "gap", "stairs", "hurdle"),
                      track_columns=True, heading_gain=1.0, track_yaw=0.3, pit_fall_z=0.05, max_level=10,
                      initial_max_level=1, redraw_top=True, approach=(0.5, 2.0), pit_depth=(0.3, 1.0),
                      column_min_level=1)  # fmt: skip
    limits = (profile.safety.max_roll_deg, profile.safety.max_pitch_deg)
    rewards = replace(env.rewards, on_obstacle=PARKOUR_ON_OBSTACLE)
    env = replace(env, terrain=terrain, rewards=rewards, attitude_limits_deg=limits)
    return replace(base, stage="teacher", total_steps=PARKOUR_STEPS, env=env,
                   init_from=str(checkout_path(TEACHER_CHECKPOINT)))  # fmt: skip
