"""How far a PPO walker gets on the training staircases, against the blind walker on the same patches.

Both policies run in the teacher's training environment (``pie_deploy.train.stages.teacher_config``): 48 robots on
staircase patches at one curriculum level (rise ``level * 0.025`` m per 0.5 m tread, up to a landing and down), a
0.6 m/s forward command from a random heading, 300 policy steps (6 s), the actor's mean action. Figures per policy:
the share of robots that did not fall, their mean distance from the spawn (m) and the share that got 2.5 m out (past
the landing). ``--patch step``: single-step patches instead (one rise of the same height 0.5 m out, a 1 m top, a
drop; 2.5 m out is past the drop). Usage::

    python benchmarks/study_teacher_stairs.py policies/checkpoints/pie_teacher.pt --level 3
    python benchmarks/study_teacher_stairs.py policies/checkpoints/pie_teacher.pt --level 6 --patch step
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from pie_deploy.config.profile import load_profile
from pie_deploy.policy.card import card_from_dict
from pie_deploy.train.config import config_from_dict
from pie_deploy.train.envs.legged import LeggedEnv
from pie_deploy.train.export import blind_card_dict
from pie_deploy.train.stages import BLIND_CHECKPOINT, checkout_path, teacher_config
from pie_deploy.train.student.dagger import load_teacher
from pie_deploy.train.trainer import load_checkpoint

ROBOTS, STEPS, COMMAND = 48, 300, (0.6, 0.0, 0.0)


def stairs_figures(checkpoint: Path, level: int, seed: int = 3, patch: str = "stairs") -> dict[str, float]:
    policy, cfg = load_teacher(checkpoint)
    base = teacher_config(config_from_dict(load_checkpoint(checkout_path(BLIND_CHECKPOINT))["config"]))
    terrain = replace(base.env.terrain, stairs_p=1.0, initial_max_level=level, max_level=level,
                      step_share=1.0 if patch == "step" else 0.0)  # fmt: skip
    env_cfg = replace(base.env, num_envs=ROBOTS, height_map=cfg.env.height_map, terrain=terrain)
    env = LeggedEnv(card_from_dict(blind_card_dict(env_cfg, cfg.ppo.actor_hidden)), load_profile(), env_cfg, seed)
    env.levels[:] = level
    env._reset(np.arange(ROBOTS), rebuild=np.ones(ROBOTS, dtype=bool))
    env.commands[:] = COMMAND
    obs = env._obs = env._observe()
    start = env.kinematics["pos"][:, :2].copy()
    alive = np.ones(ROBOTS, dtype=bool)
    for _ in range(STEPS):
        with torch.no_grad():
            obs, _, done, _ = env.step(policy(obs["policy"]))
        env.commands[:] = COMMAND
        alive &= ~done.numpy()
    dist = np.linalg.norm(env.kinematics["pos"][:, :2] - start, axis=1)[alive]
    env.close()
    return {"survived": float(alive.mean()), "mean_distance_m": float(dist.mean()) if len(dist) else 0.0,
            "past_landing": float((dist > 2.5).mean()) if len(dist) else 0.0}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--level", type=int, default=3)
    ap.add_argument("--patch", choices=("stairs", "step"), default="stairs")
    args = ap.parse_args()
    torch.set_num_threads(1)
    for name, path in (("blind", checkout_path(BLIND_CHECKPOINT)), ("policy", args.checkpoint)):
        figures = stairs_figures(path, args.level, patch=args.patch)
        print(json.dumps({"policy": name, "patch": args.patch, "level": args.level, **figures}))


if __name__ == "__main__":
    main()
