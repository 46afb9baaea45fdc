"""How far a walker gets on the training staircases or single steps: a PPO checkpoint (teacher or blind walker) or a
PIE student's DAgger checkpoint, against the blind walker on the same patches.

Every policy runs in its training environment (``pie_deploy.train.stages.teacher_config``; a student in its DAgger
environment with its depth rendered as in training): robots on staircase patches at one curriculum level (rise
``level * 0.025`` m per 0.5 m tread, up to a landing and down), a 0.6 m/s forward command from a random heading,
300 policy steps (6 s), the actor's mean action (a student's moving-average weights). Figures per policy: the share
of robots that did not fall, their mean distance from the spawn (m) and the share of those standing that got
2.5 m out (past the landing). ``--patch step``: single-step patches instead (one rise of the same height, a 1 m top,
a drop); ``--rise-out K`` puts the rise K tiles of 0.5 m from the spawn (default 1; 3 is the trials' 1.5 m of
walking), and 2.5 m out is then past the drop.

``--patch track --kind KIND``: per terrain kind, the trials' own obstacle (`hal.sim.terrain.chain` with the
trials' proportions: 1.5 m approach, a 1 m step block, 3 stairs of 0.3 m treads, a 2 m wide track) of KIND at the
trials' level, the robots starting on the track facing along it (heading within the run's ``track_yaw``, steered by
the run's heading command where it has one), 0.6 m/s ahead, the deployment's attitude cutoff (the profile's roll and
pitch limits) as a fall, 500 policy steps (10 s). Figures: the share of robots that crossed the finish line (1 m past
the obstacle) without a fall first, the share that fell, and the mean progress along the track of the others (m).
The obstacle is the trials' size for the level exactly (a run's ``size_jitter`` is off here; before 2026-12-25 a
checkpoint trained with ``--size-jitter`` was studied on obstacles drawn between its level's size and the level
below's), and so is its ``revisit_p`` (before 2026-12-25 11:30 UTC a checkpoint trained with ``--revisit P`` had
that share of its robots studied on a level below, level 0 included, where no track is drawn); a torso contact
ends a robot's run as a fall whatever the run's ``track_torso`` (as a body collision ends a trial). ``--chain N
--landing M``: N such obstacles one after another, M m of flat ground after each and no run-up before the later
ones (the ``proportions`` suite's gap chain: ``--kind gap --level 3 --chain 3 --landing 0.5``).
Usage::

    python benchmarks/study_teacher_stairs.py policies/checkpoints/pie_teacher.pt --level 3
    python benchmarks/study_teacher_stairs.py policies/checkpoints/pie_teacher.pt --level 6 --patch step
    python benchmarks/study_teacher_stairs.py policies/checkpoints/pie_sim.pt --level 6 --patch step --rise-out 3
    python benchmarks/study_teacher_stairs.py runs/parkour/checkpoint.pt --patch track --kind gap --level 2
    python benchmarks/study_teacher_stairs.py runs/gap1/checkpoint.pt --patch track --kind gap --level 4 --no-blind
    python benchmarks/study_teacher_stairs.py runs/gapchain1/checkpoint.pt --patch track --kind gap --level 3 \
        --chain 3 --landing 0.5 --no-blind
    python benchmarks/study_teacher_stairs.py --short

``--short`` (CI): 4 robots for 50 policy steps at level 3, the blind walker and the shipped teacher
(``pie_teacher.pt``) on staircases, the teacher on single steps and on the trials' stairs track, the shipped student
(``pie_sim.pt``) on staircases and on the trials' gap track; it checks that each ran what it names (every robot
stepped the steps) and that the figures are finite, the shares within [0, 1] and the distances not negative. Exit 1
and a FAILED line when not.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from hal.sim import terrain as training_terrain
from pie_deploy.config.profile import load_profile
from pie_deploy.policy.card import card_from_dict
from pie_deploy.train.config import TEACHER_CHECKPOINT, TerrainConfig, TrainConfig, committed_path, config_from_dict
from pie_deploy.train.envs.legged import LeggedEnv
from pie_deploy.train.export import blind_card_dict
from pie_deploy.train.stages import BLIND_CHECKPOINT, checkout_path, teacher_config, teacher_path
from pie_deploy.train.student.dagger import DaggerTrainer, build_student, load_teacher, student_card_dict
from pie_deploy.train.trainer import load_checkpoint

ROBOTS, STEPS, COMMAND, SEED = 48, 300, (0.6, 0.0, 0.0), 3
TRACK_STEPS = 500  #: policy steps on a track (10 s: 4-5 m at 0.6 m/s, the longest track is 4.1 m to its finish)
STEP_TOP_TILES = 2  #: a single step's top (training terrain: 1 m of 0.5 m tiles)


def track_terrain(base: TerrainConfig, level: int, kind: str, chain: int = 1, landing: float = 1.5) -> TerrainConfig:
    """Every robot on a track of ``kind`` at ``level`` with the trials' proportions (see the module docstring);
    ``chain`` obstacles one after another, ``landing`` m of flat ground after each (the trials': 1.5)."""
    tr = training_terrain
    fixed = {"stair_count": (tr.STAIR_COUNT, tr.STAIR_COUNT), "tread": (tr.STAIR_TREAD, tr.STAIR_TREAD),
             "block_length": (tr.STEP_LENGTH, tr.STEP_LENGTH), "landing": (landing, landing), "approach": (1.5, 1.5),
             "width": (2.0, 2.0), "track_chain": (chain, chain), "size_jitter": 0.0, "revisit_p": 0.0,
             "track_torso": "end"}  # fmt: skip
    return replace(base, track_p=1.0, track_kinds=(kind,), track_columns=False, initial_max_level=level,
                   max_level=level, redraw_top=False, **fixed)  # fmt: skip


def cross(env: LeggedEnv, act: Callable[[], tuple[np.ndarray, np.ndarray]], level: int) -> dict[str, float]:
    """Put every robot on a fresh track at ``level`` and run ``act`` (policy steps of all robots, returning which
    ended at each and which of those were time-outs, each (steps, robots)) for `TRACK_STEPS` steps."""
    n = env.num_envs
    env.levels[:] = level
    env._reset(np.arange(n), rebuild=np.ones(n, dtype=bool))
    kind = env.cfg.terrain.track_kinds[0]
    if not env.on_track(kind).all() or env._revisit.any():  # every robot on the named track, at the named level
        raise RuntimeError(f"the study's robots are not all on a level-{level} {kind} track")
    env.commands[:] = COMMAND
    env._obs = env._observe()
    outcome = np.zeros(n, dtype=np.int64)  # 0 running, 1 crossed, -1 fell (the first end of each robot)
    progress = np.zeros(n)
    taken = 0
    while taken < TRACK_STEPS:
        x_before = env.kinematics["pos"][:, 0].copy()
        done, timeout = act()
        for d, t in zip(done, timeout):
            first = d & (outcome == 0)
            outcome[first & t] = 1
            outcome[first & ~t] = -1
        running = outcome == 0
        progress[running] = np.maximum(progress[running], x_before[running])
        taken += len(done)
        env.commands[:, :2] = COMMAND[:2]
    running = outcome == 0
    return {"crossed": float((outcome == 1).mean()), "fell": float((outcome == -1).mean()),
            "mean_progress_m": float(progress[running].mean()) if running.any() else 0.0}  # fmt: skip


def study_terrain(base: TerrainConfig, level: int, patch: str) -> TerrainConfig:
    return replace(base, stairs_p=1.0, initial_max_level=level, max_level=level,
                   step_share=1.0 if patch == "step" else 0.0, step_spread=0, obstacle_end_m=None)  # fmt: skip


def walk(env: LeggedEnv, act: Callable[[], np.ndarray], level: int) -> dict[str, float]:
    """Put every robot on a fresh patch at ``level``, command ``COMMAND``, and run ``act`` (policy steps of all
    robots, returning which ended at each: (steps, robots)) for ``STEPS`` steps."""
    n = env.num_envs
    env.levels[:] = level
    env._reset(np.arange(n), rebuild=np.ones(n, dtype=bool))
    env.commands[:] = COMMAND
    env._obs = env._observe()
    start = env.kinematics["pos"][:, :2].copy()
    alive = np.ones(n, dtype=bool)
    taken = 0
    while taken < STEPS:
        done = act()
        alive &= ~done.any(axis=0)
        taken += len(done)
        env.commands[:] = COMMAND
    dist = np.linalg.norm(env.kinematics["pos"][:, :2] - start, axis=1)[alive]
    return {"survived": float(alive.mean()), "mean_distance_m": float(dist.mean()) if len(dist) else 0.0,
            "past_landing": float((dist > 2.5).mean()) if len(dist) else 0.0}  # fmt: skip


def ppo_figures(checkpoint: Path, level: int, patch: str, kind: str | None = None, chain: int = 1,
                landing: float = 1.5) -> dict[str, float]:  # fmt: skip
    policy, cfg = load_teacher(checkpoint)
    profile = load_profile()
    if patch == "track":  # the policy's own training environment (its heading command), on the study's track
        limits = (profile.safety.max_roll_deg, profile.safety.max_pitch_deg)
        env_cfg = replace(cfg.env, num_envs=ROBOTS, terrain=track_terrain(cfg.env.terrain, level, kind, chain, landing),
                          attitude_limits_deg=limits)  # fmt: skip
    else:
        base = teacher_config(config_from_dict(load_checkpoint(checkout_path(BLIND_CHECKPOINT))["config"]))
        env_cfg = replace(base.env, num_envs=ROBOTS, height_map=cfg.env.height_map,
                          terrain=study_terrain(base.env.terrain, level, patch))  # fmt: skip
    env = LeggedEnv(card_from_dict(blind_card_dict(env_cfg, cfg.ppo.actor_hidden)), profile, env_cfg, SEED)
    state = {"obs": None}

    def step() -> tuple[np.ndarray, np.ndarray]:
        obs = state["obs"] if state["obs"] is not None else env._obs
        with torch.no_grad():
            state["obs"], _, done, extras = env.step(policy(obs["policy"]))
        return done.numpy()[None], extras["time_outs"].numpy()[None]

    figures = cross(env, step, level) if patch == "track" else walk(env, lambda: step()[0], level)
    env.close()
    return figures


def student_figures(checkpoint: Path, level: int, patch: str, kind: str | None = None, chain: int = 1,
                    landing: float = 1.5) -> dict[str, float]:  # fmt: skip
    ckpt = load_checkpoint(checkpoint)
    cfg: TrainConfig = config_from_dict(ckpt["config"])
    teacher, teacher_cfg = load_teacher(teacher_path(cfg.dagger))
    profile = load_profile()
    card = card_from_dict(student_card_dict(teacher_cfg, profile.safety.max_target_step), "student card")
    if patch == "track":
        terrain = track_terrain(cfg.env.terrain, level, kind, chain, landing)
    else:
        terrain = study_terrain(cfg.env.terrain, level, patch)
    cfg = replace(cfg, seed=SEED, env=replace(cfg.env, num_envs=ROBOTS, terrain=terrain))
    model = build_student(card, 0)
    weights = ckpt["student_state_dict"]
    if "average_state_dict" in ckpt:  # the export's weights: the moving average (AveragedModel's "module." keys)
        weights = {k[len("module."):]: v for k, v in ckpt["average_state_dict"].items() if k.startswith("module.")}
    model.load_state_dict(weights)
    trainer = DaggerTrainer(cfg, card, profile, teacher, model=model)
    trainer.view.reset(np.arange(ROBOTS))

    def command(t: int, action: np.ndarray) -> None:
        trainer.env.commands[:] = COMMAND

    env, ends = trainer.env, []
    env_step = env.step

    def recorded_step(actions: torch.Tensor) -> tuple:  # the rollout keeps the ends, not which were time-outs
        result = env_step(actions)
        ends.append((result[2].numpy(), result[3]["time_outs"].numpy()))
        return result

    env.step = recorded_step  # type: ignore[method-assign]

    def act() -> tuple[np.ndarray, np.ndarray]:  # ten steps a call: a rollout needs a depth frame in it (10 Hz)
        ends.clear()
        trainer.rollout(0.0, steps=10, on_step=command)
        return np.stack([d for d, _ in ends]), np.stack([t for _, t in ends])

    figures = cross(env, act, level) if patch == "track" else walk(env, lambda: act()[0], level)
    env.close()
    return figures


def place_step(rise_out: int) -> None:
    """The study's one placement of the step: the training terrain's ring pattern moved out (the run's own spread
    off), the rise ``rise_out`` tiles from the spawn."""
    rings = training_terrain.STEP_RINGS
    training_terrain.STEP_RINGS = tuple(np.roll(rings, rise_out - rings.index(1)).tolist())


SHARES = ("survived", "past_landing", "crossed", "fell")
DISTANCES = ("mean_distance_m", "mean_progress_m")


@contextlib.contextmanager
def robot_steps() -> Iterator[list[int]]:
    """[robot steps] taken by every `LeggedEnv` inside (its ``step`` wrapped: the short mode only)."""
    counts = [0]
    step = LeggedEnv.step

    def counted(env: LeggedEnv, actions: torch.Tensor) -> tuple:
        counts[0] += env.num_envs
        return step(env, actions)

    LeggedEnv.step = counted  # type: ignore[method-assign]
    try:
        yield counts
    finally:
        LeggedEnv.step = step  # type: ignore[method-assign]


def figure_problems(what: str, figures: dict[str, float]) -> list[str]:
    """Figures that are not finite, shares outside [0, 1], negative distances."""
    problems = [f"{what}: {k} = {v}" for k, v in figures.items() if not math.isfinite(v)]
    problems += [f"{what}: share {k} = {figures[k]} outside [0, 1]" for k in SHARES
                 if k in figures and not 0.0 <= figures[k] <= 1.0]  # fmt: skip
    problems += [f"{what}: {k} = {figures[k]} m" for k in DISTANCES if k in figures and figures[k] < 0.0]
    if figures.get("crossed", 0.0) + figures.get("fell", 0.0) > 1.0:
        problems.append(f"{what}: crossed + fell = {figures['crossed'] + figures['fell']} > 1")
    return problems


def short_check() -> int:
    """See the module docstring (``--short``)."""
    global ROBOTS, STEPS, TRACK_STEPS
    ROBOTS, STEPS, TRACK_STEPS = 4, 50, 50
    level = 3
    place_step(1)
    teacher, student = committed_path(TEACHER_CHECKPOINT), committed_path("policies/checkpoints/pie_sim.pt")
    runs = [("blind", checkout_path(BLIND_CHECKPOINT), "stairs", None), ("teacher", teacher, "stairs", None),
            ("teacher", teacher, "step", None), ("teacher", teacher, "track", "stairs"),
            ("student", student, "stairs", None), ("student", student, "track", "gap")]  # fmt: skip
    problems, done = [], []
    for name, path, patch, kind in runs:
        what = f"{name} on {patch}" + (f" ({kind})" if kind else "")
        with robot_steps() as steps:
            if name == "student":
                figures = student_figures(path, level, patch, kind)
            else:
                figures = ppo_figures(path, level, patch, kind)
        want = ROBOTS * (TRACK_STEPS if patch == "track" else STEPS)
        if steps[0] != want:
            problems.append(f"{what}: {steps[0]} robot steps, expected {want}")
        problems += figure_problems(what, figures)
        done.append(f"{what} " + " ".join(f"{k} {v:.2f}" for k, v in figures.items()))
    for p in problems:
        print(f"FAILED: {p}")
    if problems:
        return 1
    print(f"short: {ROBOTS} robots x {STEPS} steps at level {level}, figures finite, shares in [0, 1]: "
          + "; ".join(done) + ": ok")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path, nargs="?", help="a PPO or DAgger checkpoint (.pt)")
    ap.add_argument("--level", type=int, default=3)
    ap.add_argument("--patch", choices=("stairs", "step", "track"), default="stairs")
    ap.add_argument("--kind", choices=("step", "gap", "stairs", "hurdle"), help="track: the obstacle's kind")
    ap.add_argument("--chain", type=int, default=1, choices=range(1, training_terrain.MAX_TRACK_CHAIN + 1),
                    help="track: obstacles one after another, each with no run-up after the previous one's landing")
    ap.add_argument("--landing", type=float, default=1.5, help="track: flat ground after each obstacle, m (0-20)")
    ap.add_argument("--rise-out", type=int, default=1, choices=range(1, 4), help="single step: tiles to the rise")
    ap.add_argument("--short", action="store_true", help="CI: 4 robots, 50 steps, the shipped policies; checks only")
    ap.add_argument("--no-blind", action="store_true", help="the checkpoint alone, without the blind walker's row")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.short:
        return short_check()
    if args.checkpoint is None:
        ap.error("the checkpoint is required (or --short)")
    if (args.patch == "track") != (args.kind is not None):
        ap.error("--kind goes with --patch track (and --patch track needs it)")
    if args.patch == "track" and not 1 <= args.level <= 10:
        ap.error("--patch track: --level 1-10 (the trials' levels)")
    if not (0.0 <= args.landing <= 20.0) or ((args.chain != 1 or args.landing != 1.5) and args.patch != "track"):
        ap.error("--chain and --landing go with --patch track; --landing 0-20 m")
    place_step(args.rise_out)
    extra = {"rise_out_m": args.rise_out * 0.5} if args.patch == "step" else {}
    if args.patch == "track":
        extra = {"kind": args.kind, "size_m": training_terrain.size_for_level(args.kind, args.level),
                 "chain": args.chain, "landing_m": args.landing}
    runs = [("policy", args.checkpoint)] if args.no_blind else [("blind", checkout_path(BLIND_CHECKPOINT)),
                                                                 ("policy", args.checkpoint)]  # fmt: skip
    for name, path in runs:
        stage = load_checkpoint(path)["stage"]
        study = student_figures if stage == "pie" else ppo_figures
        figures = study(path, args.level, args.patch, args.kind, args.chain, args.landing)
        row = {"policy": name, "stage": stage, "patch": args.patch, "level": args.level, **extra, **figures}
        print(json.dumps(row))
    return 0


if __name__ == "__main__":
    sys.exit(main())
