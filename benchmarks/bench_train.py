"""Training throughput: env steps per second of :class:`~pie_deploy.train.envs.legged.LeggedEnv` (physics, guard,
rewards, resets, observations) and of a full PPO iteration, against the bare physics of the same robots
(``mujoco.rollout`` of the same models with a fixed target) measured in the same run, alternating so that a
loaded machine affects both alike.

    python benchmarks/bench_train.py [--envs 512] [--steps 48] [--threads 2]

One env step = one 50 Hz policy step of one robot (4 physics steps of 5 ms).
"""

from __future__ import annotations

import argparse
import time

import torch

from pie_deploy.config.profile import load_profile
from pie_deploy.policy.card import card_from_dict
from pie_deploy.train.config import EnvConfig, TrainConfig
from pie_deploy.train.envs.legged import LeggedEnv
from pie_deploy.train.export import blind_card_dict
from pie_deploy.train.trainer import build_ppo


def bare(env: LeggedEnv, steps: int) -> float:
    """Wall seconds for ``steps`` policy periods of physics alone (rollout to the previous targets)."""
    t0 = time.perf_counter()
    for _ in range(steps):
        env.physics(env.prev_target)
    return time.perf_counter() - t0


def env_only(env: LeggedEnv, steps: int) -> float:
    """Wall seconds for ``steps`` full environment steps under small random actions."""
    actions = torch.randn(env.num_envs, 12) * 0.3
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(actions)
    return time.perf_counter() - t0


def ppo_iteration(env: LeggedEnv, alg: object, steps: int) -> float:
    """Wall seconds for a PPO iteration of ``steps`` steps per robot: sampling, stepping, returns, update."""
    obs = env.get_observations()
    t0 = time.perf_counter()
    with torch.inference_mode():
        for _ in range(steps):
            actions = alg.act(obs)  # type: ignore[attr-defined]
            obs, rew, dones, extras = env.step(actions)
            alg.process_env_step(obs, rew, dones, extras)  # type: ignore[attr-defined]
        alg.compute_returns(obs)  # type: ignore[attr-defined]
    alg.update()  # type: ignore[attr-defined]
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", type=int, default=512)
    parser.add_argument("--steps", type=int, default=48, help="policy steps per measurement (PPO: per iteration)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    base = TrainConfig()
    cfg = TrainConfig(env=EnvConfig(num_envs=args.envs, threads=args.threads),
                      ppo=type(base.ppo)(num_steps_per_env=args.steps))  # fmt: skip
    card = card_from_dict(blind_card_dict(cfg.env, cfg.ppo.actor_hidden), "training card")
    env = LeggedEnv(card, load_profile(), cfg.env, seed=0)
    alg = build_ppo(env, cfg)
    n = args.envs * args.steps
    results: dict[str, list[float]] = {"bare physics": [], "env": [], "PPO iteration": []}
    for _ in range(args.repeats):
        results["bare physics"].append(n / bare(env, args.steps))
        results["env"].append(n / env_only(env, args.steps))
        results["PPO iteration"].append(n / ppo_iteration(env, alg, args.steps))
    env.close()
    physics = max(results["bare physics"])
    print(f"{args.envs} robots, {args.threads} rollout threads, {args.steps} steps per measurement, best of "
          f"{args.repeats} (env steps/s = 50 Hz policy steps x robots)")  # fmt: skip
    for name, values in results.items():
        best = max(values)
        print(f"  {name:14s} {best:10,.0f} env steps/s   ratio to bare physics {best / physics:5.2f}")


if __name__ == "__main__":
    main()
