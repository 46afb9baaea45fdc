"""Training throughput of both stages against the bare physics of the same robots, measured in the same run.

Stages (``--stage``):

* ``teacher`` (default): PPO as ``train teacher`` runs it, on the shipped teacher's environment (the config and
  curriculum levels of ``policies/checkpoints/pie_teacher.pt``: its staircase/step/rough mix, privileged height map)
  with its weights;
* ``pie``: DAgger as ``train pie`` runs it for the shipped student (teacher ``pie_teacher.pt``, flat teacher
  ``lite3_blind_sim.pt``, the teacher's environment, depth rendered at 10 Hz for every robot);
* ``blind``: PPO on the blind walker's default environment.

Per repeat, alternating so that a loaded machine affects all alike: the bare physics (``LeggedEnv.physics`` of the
same robots towards their previous targets: ``mujoco.rollout`` and nothing else), then one whole iteration timed in
two parts: the rollout (environment stepping with policy inference: PPO's ``act``/``process_env_step``, or DAgger's
rendering, teacher labels and student inference; no update) and the update. Figures are env steps per second (one
env step = one 50 Hz policy step of one robot) and each one's ratio to the bare physics of the same repeat; the
ratios' median over the repeats is printed (this machine is shared and noisy: compare ratios, not seconds). The
same ratios are also given in CPU time (the process's, all threads): env steps per CPU-second, which a loaded
machine distorts far less than wall time (wall-time ratios also count the serial phases that leave a core idle)::

    python benchmarks/bench_train.py [--stage teacher|pie|blind] [--envs 512] [--threads 2] [--repeats 3] [--short]

``--short`` (CI) runs each measured phase once on 4 robots, for every stage (or the one ``--stage`` names), and
checks that it ran what it names: the bare physics advanced every robot one policy period per step, the rollout
took the iteration's steps of every robot, the update changed the learner's weights and left them finite. It prints
no figure; exit 1 and a FAILED line when a check fails.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pie_deploy.config.profile import load_profile
from pie_deploy.policy.card import card_from_dict
from pie_deploy.train.config import TEACHER_CHECKPOINT, TrainConfig, committed_path
from pie_deploy.train.envs.legged import LeggedEnv

TEACHER = committed_path(TEACHER_CHECKPOINT)
BLIND = committed_path("policies/checkpoints/lite3_blind_sim.pt")


def _configure_threads(threads: int | None) -> None:
    try:  # the trainer's own setting, where the package has one
        from pie_deploy.train.trainer import TORCH_THREADS, configure_torch_threads
    except ImportError:
        torch.set_num_threads(threads or 1)  # what the trainer of 3f931ab set in both stages
        return
    configure_torch_threads(threads or TORCH_THREADS)


def _set_levels(env: LeggedEnv, levels: np.ndarray) -> None:
    """The shipped run's curriculum levels, repeated to the number of robots (its terrain mix as it trained)."""
    env.set_levels(np.resize(np.asarray(levels), env.num_envs))


def bare(env: LeggedEnv, steps: int) -> tuple[float, float]:
    """(wall s, CPU s) for ``steps`` policy periods of physics alone (rollout towards the previous targets)."""
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        env.physics(env.prev_target)
    return time.perf_counter() - t0, time.process_time() - c0


class PpoBench:
    """A PPO run (rsl-rl-lib, as `pie_deploy.train.trainer.train`) on ``stage``'s environment."""

    def __init__(self, stage: str, envs: int, threads: int) -> None:
        from pie_deploy.train.export import blind_card_dict
        from pie_deploy.train.trainer import UPDATE_THREADS, build_ppo, load_checkpoint, torch_threads

        ckpt = load_checkpoint(TEACHER if stage == "teacher" else BLIND)
        from pie_deploy.train.config import config_from_dict

        cfg: TrainConfig = config_from_dict(ckpt["config"]) if stage == "teacher" else TrainConfig()
        cfg = replace(cfg, env=replace(cfg.env, num_envs=envs, threads=threads))
        card = card_from_dict(blind_card_dict(cfg.env, cfg.ppo.actor_hidden), "training card")
        self.env = LeggedEnv(card, load_profile(), cfg.env, seed=0)
        if stage == "teacher":
            _set_levels(self.env, ckpt["levels"])
        self.alg = build_ppo(self.env, cfg)
        if stage == "teacher":
            self.alg.load(ckpt, None, True)
        self.alg.train_mode()
        self.steps = cfg.ppo.num_steps_per_env
        self.obs = self.env.get_observations()
        self.learner: torch.nn.Module = self.alg.actor  #: what the update trains (the short mode's check)
        self._update_threads = lambda: torch_threads(UPDATE_THREADS)

    def iteration(self) -> tuple[float, float, float, float]:
        """(rollout wall s, update wall s, rollout CPU s, update CPU s) of one PPO iteration."""
        alg, env = self.alg, self.env
        t0, c0 = time.perf_counter(), time.process_time()
        with torch.inference_mode():
            for _ in range(self.steps):
                actions = alg.act(self.obs)
                self.obs, rew, dones, extras = env.step(actions)
                alg.process_env_step(self.obs, rew, dones, extras)
            t1, c1 = time.perf_counter(), time.process_time()
            alg.compute_returns(self.obs)
        with self._update_threads():  # as `pie_deploy.train.trainer.train` updates
            alg.update()
        return t1 - t0, time.perf_counter() - t1, c1 - c0, time.process_time() - c1


class DaggerBench:
    """A DAgger run (`DaggerTrainer`) as the shipped student's."""

    def __init__(self, envs: int, threads: int) -> None:
        from pie_deploy.train.stages import load_flat_teacher
        from pie_deploy.train.student.dagger import DaggerTrainer, load_teacher, student_card_dict
        from pie_deploy.train.trainer import load_checkpoint

        teacher, teacher_cfg = load_teacher(TEACHER)
        student = load_checkpoint(committed_path("policies/checkpoints/pie_sim.pt"))
        cfg = TrainConfig(stage="pie", env=replace(teacher_cfg.env, num_envs=envs, threads=threads))
        # two rollouts in the buffer (the run's 16 of 512 robots would hold about 4 GB of frames)
        cfg = replace(cfg, dagger=replace(cfg.dagger, buffer_iters=2))
        card = card_from_dict(student_card_dict(teacher_cfg))
        self.tr = DaggerTrainer(cfg, card, load_profile(), teacher, flat_teacher=load_flat_teacher(str(BLIND)))
        self.tr.model.load_state_dict(student["student_state_dict"])
        self.env = self.tr.env
        _set_levels(self.env, student["levels"])
        self.steps = cfg.dagger.steps_per_iter
        self.learner: torch.nn.Module = self.tr.model
        self.tr.rollout(0.0, steps=5)  # warm up: the first renderers, the first frames

    def iteration(self) -> tuple[float, float, float, float]:
        t0, c0 = time.perf_counter(), time.process_time()
        self.tr.buffer.append(self.tr.rollout(0.0))
        t1, c1 = time.perf_counter(), time.process_time()
        self.tr.update()
        return t1 - t0, time.perf_counter() - t1, c1 - c0, time.process_time() - c1


STAGES = ("teacher", "pie", "blind")
SHORT_ROBOTS = 4


def make_bench(stage: str, envs: int, threads: int) -> PpoBench | DaggerBench:
    return DaggerBench(envs, threads) if stage == "pie" else PpoBench(stage, envs, threads)


def count_steps(env: LeggedEnv) -> list[int]:
    """[env.step calls, robot steps] from now on (``env.step`` wrapped: the short mode only, never timed)."""
    counts = [0, 0]
    step = env.step

    def counted(actions: torch.Tensor) -> Any:
        counts[0] += 1
        counts[1] += len(actions)
        return step(actions)

    env.step = counted  # type: ignore[method-assign]
    return counts


def short_stage(stage: str, threads: int) -> list[str]:
    """One repeat of ``stage``'s measured phases on `SHORT_ROBOTS` robots; what did not run as named."""
    bench = make_bench(stage, SHORT_ROBOTS, threads)
    env, steps = bench.env, bench.steps
    problems = []
    clock = env.state[:, 0].copy()  # each robot's simulated time (MuJoCo state: time, qpos, qvel)
    bare(env, steps)
    advanced = env.state[:, 0] - clock
    if not np.allclose(advanced, steps * env.cfg.policy_dt, atol=1e-9):
        problems.append(f"{stage}: the bare physics advanced {advanced.min():.4f}-{advanced.max():.4f} s, "
                        f"expected {steps} periods ({steps * env.cfg.policy_dt:.4f} s)")  # fmt: skip
    before = [p.detach().clone() for p in bench.learner.parameters()]
    calls = count_steps(env)
    bench.iteration()
    if calls != [steps, steps * env.num_envs]:
        problems.append(f"{stage}: the rollout took {calls[0]} steps of {calls[1]} robot steps, expected {steps} "
                        f"of {steps * env.num_envs}")  # fmt: skip
    after = list(bench.learner.parameters())
    if not any(not torch.equal(a, b) for a, b in zip(after, before)):
        problems.append(f"{stage}: the update left the {type(bench.learner).__name__}'s weights as they were")
    if not all(bool(torch.isfinite(a).all()) for a in after):
        problems.append(f"{stage}: the update left weights that are not finite")
    env.close()
    if not problems:
        print(f"short: {stage}: {env.num_envs} robots, bare physics {steps} periods, rollout {steps} steps of every "
              f"robot, update changed the {type(bench.learner).__name__}'s weights: ok")  # fmt: skip
    return problems


def short_check(stages: tuple[str, ...], threads: int) -> int:
    problems = [p for stage in stages for p in short_stage(stage, threads)]
    for p in problems:
        print(f"FAILED: {p}")
    return 1 if problems else 0


def main(argv: list[str] | None = None) -> dict[str, Any] | int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stage", choices=STAGES, help="default: teacher (--short: every stage)")
    ap.add_argument("--envs", type=int, default=512)
    ap.add_argument("--threads", type=int, default=2, help="rollout threads (EnvConfig.threads)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--torch-threads", type=int, help="torch's intra-op threads (default: the trainer's)")
    ap.add_argument("--json", type=Path, help="also write the figures to this file")
    ap.add_argument("--short", action="store_true", help="CI: each phase once on 4 robots, checks only, no timing")
    args = ap.parse_args(argv)
    _configure_threads(args.torch_threads)
    if args.short:
        return short_check((args.stage,) if args.stage else STAGES, args.threads)
    args.stage = args.stage or "teacher"
    bench = make_bench(args.stage, args.envs, args.threads)
    env, steps = bench.env, bench.steps
    n = env.num_envs * steps
    runs: dict[str, list[float]] = {k: [] for k in ("bare", "rollout", "iteration", "bare_cpu", "rollout_cpu",
                                                     "iteration_cpu", "update_s", "update_cpu_s")}  # fmt: skip
    for _ in range(args.repeats):
        wall, cpu = bare(env, steps)
        runs["bare"].append(n / wall)
        runs["bare_cpu"].append(n / cpu)
        roll, upd, roll_cpu, upd_cpu = bench.iteration()
        runs["rollout"].append(n / roll)
        runs["iteration"].append(n / (roll + upd))
        runs["rollout_cpu"].append(n / roll_cpu)
        runs["iteration_cpu"].append(n / (roll_cpu + upd_cpu))
        runs["update_s"].append(upd)
        runs["update_cpu_s"].append(upd_cpu)
    env.close()

    def ratio(key: str, base: str) -> float:
        return float(statistics.median(np.asarray(runs[key]) / np.asarray(runs[base])))

    result = {
        "stage": args.stage,
        "robots": env.num_envs,
        "threads": args.threads,
        "torch_threads": torch.get_num_threads(),
        "torch_interop_threads": torch.get_num_interop_threads(),
        "steps_per_iteration": steps,
        "repeats": args.repeats,
        "bare_physics_steps_per_s": round(statistics.median(runs["bare"])),
        "rollout_steps_per_s": round(statistics.median(runs["rollout"])),
        "iteration_steps_per_s": round(statistics.median(runs["iteration"])),
        "rollout_vs_bare": round(ratio("rollout", "bare"), 3),
        "iteration_vs_bare": round(ratio("iteration", "bare"), 3),
        "cpu_rollout_vs_bare": round(ratio("rollout_cpu", "bare_cpu"), 3),
        "cpu_iteration_vs_bare": round(ratio("iteration_cpu", "bare_cpu"), 3),
        "update_s": round(statistics.median(runs["update_s"]), 3),  # one iteration's update, wall (median)
        "update_cpu_s": round(statistics.median(runs["update_cpu_s"]), 3),
        "per_repeat": {k: [round(v, 3) if k.endswith("_s") else round(v) for v in vs] for k, vs in runs.items()},
    }
    print(json.dumps(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    done = main()
    sys.exit(done if isinstance(done, int) else 0)
