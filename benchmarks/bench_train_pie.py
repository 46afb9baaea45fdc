"""Throughput of ``train pie`` against the bare physics of the same robots, in the same run.

Three timings over the same robots (the default 32, the blind walker's environment): the bare physics
(``LeggedEnv.physics`` towards the stand pose, no observation, no reward), a DAgger rollout (physics, rewards,
observations, depth rendered at 10 Hz for every robot, the teacher's labels and the student's inference), and a
whole iteration (rollout plus the student's updates), and the rollout again with its depth rendered serially (one
thread, as before the frames rendered on the environment's threads). Figures are env steps per second and each
one's ratio to the bare physics (this machine is shared and noisy: compare ratios, not seconds). Usage::

    python benchmarks/bench_train_pie.py [--envs 32] [--iterations 3]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from pie_deploy.config.profile import load_profile
from pie_deploy.policy.card import card_from_dict
from pie_deploy.train.stages import resolve_config, teacher_path
from pie_deploy.train.student.dagger import DaggerTrainer, load_teacher, student_card_dict


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=32)
    ap.add_argument("--iterations", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = resolve_config("pie", None, args.envs, None, None)
    teacher, teacher_cfg = load_teacher(teacher_path(cfg.dagger))
    card = card_from_dict(student_card_dict(teacher_cfg))
    tr = DaggerTrainer(cfg, card, load_profile(), teacher)
    env, steps = tr.env, cfg.dagger.steps_per_iter
    target = np.tile(env.prev_target[0], (env.num_envs, 1))
    n = env.num_envs * steps * args.iterations

    t0 = time.perf_counter()
    for _ in range(steps * args.iterations):
        env.physics(target)
    bare = n / (time.perf_counter() - t0)
    tr.rollout(1.0)  # warm up (first renderers, first frames)
    t0 = time.perf_counter()
    for _ in range(args.iterations):
        tr.buffer.append(tr.rollout(0.0))
    rollout = n / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    for _ in range(args.iterations):
        tr.buffer.append(tr.rollout(0.0))
        tr.update()
    iteration = n / (time.perf_counter() - t0)
    pool, tr.view._pool = tr.view._pool, None
    t0 = time.perf_counter()
    for _ in range(args.iterations):
        tr.buffer.append(tr.rollout(0.0))
    serial = n / (time.perf_counter() - t0)
    tr.view._pool = pool
    env.close()
    print(json.dumps({
        "robots": env.num_envs,
        "bare_physics_steps_per_s": round(bare),
        "rollout_steps_per_s": round(rollout),
        "iteration_steps_per_s": round(iteration),
        "rollout_serial_depth_steps_per_s": round(serial),
        "rollout_vs_bare": round(rollout / bare, 3),
        "iteration_vs_bare": round(iteration / bare, 3),
        "rollout_vs_serial_depth": round(rollout / serial, 3),
    }))


if __name__ == "__main__":
    main()
