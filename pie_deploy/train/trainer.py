"""The PPO training loop (rsl-rl-lib's PPO), with checkpoints that survive a kill, a log, curves and a progress bar.

Files in the run directory ``out``:

* ``checkpoint.pt``: the latest compact checkpoint (actor, critic, optimiser state, iteration, env steps, wall time,
  the run's config, curriculum levels, history). Written atomically every ``checkpoint_every_s`` and at every
  stop (end, Ctrl-C, SIGTERM), replacing the previous one; `train` with ``resume`` continues from it.
* ``train.log``: one line per ``log_every`` iterations (and the start/stop lines).
* ``curves.png``: episode return, tracking error, episode length and terrain level against env steps.

One iteration: ``num_steps_per_env`` policy steps of all robots (actions sampled by PPO, stepped by
`LeggedEnv`), returns computed, then PPO's update epochs.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sys
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pie_deploy.config.profile import RobotProfile
from pie_deploy.policy.card import PolicyCard
from pie_deploy.train.config import TrainConfig
from pie_deploy.train.envs.legged import LeggedEnv

CHECKPOINT = "checkpoint.pt"
LOG = "train.log"
CURVES = "curves.png"


@dataclass
class History:
    """Per-iteration figures for the curves (lists of equal length)."""

    env_steps: list[int] = field(default_factory=list)
    #: Mean reward per robot per policy step over the iteration's rollout.
    step_reward: list[float] = field(default_factory=list)
    mean_return: list[float] = field(default_factory=list)
    tracking_error: list[float] = field(default_factory=list)
    episode_length_s: list[float] = field(default_factory=list)
    terrain_level: list[float] = field(default_factory=list)
    steps_per_s: list[float] = field(default_factory=list)
    #: Per-kind curriculum (``track_columns``): each track kind's mean level, per iteration from the first with it.
    kind_levels: dict[str, list[float]] = field(default_factory=dict)


@dataclass
class TrainResult:
    out: Path
    iterations: int
    env_steps: int
    wall_s: float
    history: Any  #: the stage's per-iteration figures (History for PPO)
    stopped: bool  #: True when a signal ended the run before ``total_steps``


class _StopFlag:
    """Set by SIGTERM/SIGINT; the loop finishes its iteration, checkpoints and returns."""

    def __init__(self) -> None:
        self.set = False
        self._old: dict[int, Any] = {}

    def __enter__(self) -> _StopFlag:
        for sig in (signal.SIGTERM, signal.SIGINT):
            with contextlib.suppress(ValueError):  # not the main thread (tests): no handler
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        self.set = True

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


#: torch's intra-op threads in training. Both stages alternate between torch (inference, the update) and the
#: environment's thread pool (physics, depth rays), never both at once, so torch could use every core; but its
#: OpenMP workers spin for a while after each parallel region and take the cores from the pool's threads that run
#: next (two torch threads beside the rollout threads on a loaded 2-core machine slowed iterations tenfold). The
#: networks are small: one thread, and ``benchmarks/bench_train.py --torch-threads`` to measure another count. The
#: updates (PPO's and the student's) and a large student rollout's CNN and core are the exception (`UPDATE_THREADS`).
TORCH_THREADS = 1


def configure_torch_threads(threads: int = TORCH_THREADS) -> None:
    """Set torch's intra-op threads (`TORCH_THREADS`) and its inter-op pool to one thread: training runs no
    concurrent torch ops, and the default pool (one thread per core) only adds idle threads. The inter-op count can
    be set once per process, before torch's first parallel work; later calls leave it as it is."""
    torch.set_num_threads(threads)
    with contextlib.suppress(RuntimeError):  # already set, or parallel work has started
        torch.set_num_interop_threads(1)


#: torch's intra-op threads in the student's update (set by `torch_threads`): the environment's threads are idle then,
#: and the update's batched products and convolutions (`DaggerTrainer.losses`) are big enough to share, 1.3x
#: faster on two threads (0.53-0.65 s against 0.63-0.92 s an update); at most the machine's cores. A large
#: rollout's CNN and core take them too (`dagger.SHARED_ROLLOUT_ROBOTS`), and so does PPO's update: 512 robots'
#: 24 steps, 5 epochs of 4 minibatches, took 0.78-1.27 s on two threads against 1.28-1.83 s on one.
UPDATE_THREADS = min(2, os.cpu_count() or 1)


@contextlib.contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """torch's intra-op thread count set to ``threads`` inside the block, restored after it (blocking phases only:
    nothing else may run torch meanwhile)."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def build_ppo(env: LeggedEnv, cfg: TrainConfig) -> Any:
    """rsl-rl-lib's PPO (actor and critic MLPs, Gaussian action noise) for ``env``."""
    from rsl_rl.algorithms import PPO

    rsl_cfg = cfg.ppo.rsl_rl_cfg()
    return PPO.construct_algorithm(env.get_observations(), env, rsl_cfg, "cpu")


def save_checkpoint(path: Path, alg: Any, meta: dict[str, Any]) -> None:
    """Write PPO's state and ``meta`` to ``path`` atomically (see `save_checkpoint_dict`)."""
    save_checkpoint_dict(path, {**alg.save(), **meta})


def save_checkpoint_dict(path: Path, data: dict[str, Any]) -> None:
    """Write ``path`` atomically (a kill during the write leaves the previous checkpoint intact)."""
    tmp = path.with_suffix(".tmp")
    torch.save(data, tmp)
    os.replace(tmp, path)


def widen_inputs(state: dict[str, torch.Tensor], like: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``state`` with each weight matrix widened to ``like``'s shape by zero columns on the right (new inputs
    appended after the old ones start with no influence): the first layer of a network given more inputs."""
    out = {}
    for key, value in state.items():
        target = like[key]
        if value.shape != target.shape:
            if value.ndim != 2 or value.shape[0] != target.shape[0] or value.shape[1] > target.shape[1]:
                raise ValueError(f"{key}: cannot widen {tuple(value.shape)} to {tuple(target.shape)}")
            wide = torch.zeros_like(target)
            wide[:, : value.shape[1]] = value
            value = wide
        out[key] = value
    return out


def warm_start(alg: Any, ckpt: dict[str, Any]) -> None:
    """Start PPO's actor and critic from another run's (``ckpt``), inputs it lacked at zero weight; the action
    noise is the checkpoint's, the optimiser new."""
    own = alg.save()
    loaded = {
        "actor_state_dict": widen_inputs(ckpt["actor_state_dict"], own["actor_state_dict"]),
        "critic_state_dict": widen_inputs(ckpt["critic_state_dict"], own["critic_state_dict"]),
    }
    alg.load(loaded, {"actor": True, "critic": True}, True)


def checkpoint_path(resume: Path) -> Path:
    """``resume`` itself when it is a file (a committed checkpoint), else the run directory's checkpoint."""
    return resume if resume.is_file() else resume / CHECKPOINT


def load_checkpoint(path: Path) -> dict[str, Any]:
    """A training checkpoint (a dict with the run's ``config``); anything else is one `UserError` line."""
    from pie_deploy.errors import UserError, check_file

    check_file(path, "checkpoint")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch raises many kinds (pickle, zip, EOF) for a file that is not a checkpoint
        raise UserError(f"{path}: not a training checkpoint ({type(exc).__name__})") from None
    if not isinstance(ckpt, dict) or "config" not in ckpt:
        raise UserError(f"{path}: not a training checkpoint of pie-deploy train (no config in it)")
    return ckpt


def _log(out: Path, line: str) -> None:
    with open(out / LOG, "a") as f:
        f.write(time.strftime("%H:%M:%S ") + line + "\n")


def plot_curves(history: History, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.asarray(history.env_steps) / 1e6
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    for ax, (values, label) in zip(
        axes.ravel(),
        [
            (history.mean_return, "mean episode return"),
            (history.tracking_error, "planar tracking error (m/s)"),
            (history.episode_length_s, "mean episode length (s)"),
            (history.terrain_level, "mean terrain level"),
        ],
    ):
        ax.plot(x, values, label="all robots")
        ax.set_xlabel("env steps (millions)")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    plot_kind_levels(axes[1, 1], x, history.kind_levels)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def record_levels(env: LeggedEnv, terrain_level: list[float], kind_levels: dict[str, list[float]]) -> None:
    """Append this iteration's mean curriculum level, and each track kind's (per-kind curriculum only)."""
    terrain_level.append(float(env.levels.mean()))
    for kind, level in env.column_levels().items():
        kind_levels.setdefault(kind, []).append(level)


def levels_text(terrain_level: list[float], kind_levels: dict[str, list[float]]) -> str:
    """The last iteration's levels as a log line shows them: ``level 3.12 step=3.50 gap=2.00 ...``."""
    kinds = "".join(f" {kind}={levels[-1]:.2f}" for kind, levels in kind_levels.items())
    return f"level {terrain_level[-1]:.2f}{kinds}"


def plot_kind_levels(ax: Any, x: np.ndarray, kind_levels: dict[str, list[float]]) -> None:
    """Each track kind's mean level on the level plot ``ax``, against the last of the env steps ``x`` (a kind's
    series starts at the first iteration that had it)."""
    for kind, levels in kind_levels.items():
        ax.plot(x[len(x) - len(levels) :], levels, label=kind)
    if kind_levels:
        ax.legend(fontsize=8)


def train(
    cfg: TrainConfig,
    card: PolicyCard,
    profile: RobotProfile,
    out: Path,
    resume: Path | None = None,
    progress: bool = True,
) -> tuple[TrainResult, Any, LeggedEnv]:
    """Train (or continue training) until ``cfg.total_steps`` env steps; returns the result, the PPO object and the
    environment (for export)."""
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    configure_torch_threads()  # one thread: the physics thread pool (cfg.env.threads) gets the cores
    env = LeggedEnv(card, profile, cfg.env, seed=cfg.seed)
    alg = build_ppo(env, cfg)
    history, iteration, env_steps, wall0 = History(), 0, 0, 0.0
    if resume is None and cfg.init_from is not None:
        warm_start(alg, load_checkpoint(Path(cfg.init_from)))
        _log(out, f"# actor and critic start from {cfg.init_from}")
    if resume is not None:
        ckpt = load_checkpoint(checkpoint_path(resume))
        alg.load(ckpt, None, True)
        iteration, env_steps, wall0 = int(ckpt["iteration"]), int(ckpt["env_steps"]), float(ckpt["wall_s"])
        history = History(**ckpt["history"])
        levels = np.asarray(ckpt["levels"])
        if len(levels) == env.num_envs:
            env.set_levels(levels)
        # Seed the continuation from where the run stood, so a resumed run does not replay the first draws.
        torch.manual_seed(cfg.seed + iteration)
    per_iter = env.num_envs * cfg.ppo.num_steps_per_env
    remaining = max(0, math.ceil((cfg.total_steps - env_steps) / per_iter))
    _log(out, f"# start: iteration {iteration}, env steps {env_steps}, {remaining} iterations to go, "
              f"{env.num_envs} robots, config {json.dumps(cfg.to_dict(), default=str)}")  # fmt: skip
    returns: deque[float] = deque(maxlen=400)
    track: deque[float] = deque(maxlen=400)
    lengths: deque[float] = deque(maxlen=400)
    t_start = time.monotonic()
    last_ckpt = t_start
    obs = env.get_observations()
    alg.train_mode()

    def meta() -> dict[str, Any]:
        return {
            "iteration": iteration,
            "env_steps": env_steps,
            "wall_s": wall0 + time.monotonic() - t_start,
            "config": cfg.to_dict(),
            "levels": env.levels.copy(),
            "history": history.__dict__,
            "stage": cfg.stage,
        }

    bar = _Progress(remaining * per_iter, enabled=progress)
    stopped = False
    with _StopFlag() as stop, bar:
        for _ in range(remaining):
            t0 = time.monotonic()
            reward_sum = 0.0
            with torch.inference_mode():
                for _ in range(cfg.ppo.num_steps_per_env):
                    actions = alg.act(obs)
                    obs, rew, dones, extras = env.step(actions)
                    alg.process_env_step(obs, rew, dones, extras)
                    reward_sum += float(rew.mean())
                alg.compute_returns(obs)
            with torch_threads(UPDATE_THREADS):  # (the environment's threads idle during the update)
                losses = alg.update()
            iteration += 1
            env_steps += per_iter
            stats = env.pop_stats()
            returns.extend(stats.returns)
            track.extend(stats.tracking_error)
            lengths.extend(np.asarray(stats.lengths) * cfg.env.policy_dt)
            sps = per_iter / (time.monotonic() - t0)
            history.env_steps.append(env_steps)
            history.step_reward.append(reward_sum / cfg.ppo.num_steps_per_env)
            history.mean_return.append(float(np.mean(returns)) if returns else float("nan"))
            history.tracking_error.append(float(np.mean(track)) if track else env.step_tracking_error)
            history.episode_length_s.append(float(np.mean(lengths)) if lengths else float("nan"))
            record_levels(env, history.terrain_level, history.kind_levels)
            history.steps_per_s.append(sps)
            bar.update(per_iter, sps, history.mean_return[-1], history.tracking_error[-1])
            if iteration % cfg.log_every == 0:
                _log(out, _log_line(iteration, env_steps, history, stats, losses, env, alg))
            now = time.monotonic()
            if now - last_ckpt >= cfg.checkpoint_every_s:
                save_checkpoint(out / CHECKPOINT, alg, meta())
                plot_curves(history, out / CURVES)
                last_ckpt = now
            if stop.set:
                stopped = True
                break
    save_checkpoint(out / CHECKPOINT, alg, meta())
    if history.env_steps:
        plot_curves(history, out / CURVES)
    wall = wall0 + time.monotonic() - t_start
    _log(out, f"# stop: iteration {iteration}, env steps {env_steps}, wall {wall:.0f} s, "
              f"{'signal' if stopped else 'done'}")  # fmt: skip
    return TrainResult(out, iteration, env_steps, wall, history, stopped), alg, env


def _log_line(
    iteration: int, env_steps: int, h: History, stats: Any, losses: dict[str, float], env: LeggedEnv, alg: Any
) -> str:
    parts = " ".join(f"{k}={v:+.4f}" for k, v in env.reward_parts.items())
    std = float(alg.get_policy().output_std.detach().mean())
    loss = " ".join(f"{k}={v:.4f}" for k, v in losses.items() if v is not None)
    return (
        f"it {iteration} steps {env_steps} sps {h.steps_per_s[-1]:.0f} step_rew {h.step_reward[-1]:.4f} "
        f"return {h.mean_return[-1]:.3f} "
        f"track_err {h.tracking_error[-1]:.3f} ep_len_s {h.episode_length_s[-1]:.2f} "
        f"{levels_text(h.terrain_level, h.kind_levels)} "
        f"falls {stats.falls} timeouts {stats.timeouts} std {std:.3f} lr {alg.learning_rate:.2e} {loss} | {parts}"
    )


#: Seconds between the plain progress lines of a training run whose output is not a terminal.
PLAIN_EVERY_S = 10.0


class _Progress:
    """A rich progress bar over env steps with steps/s, ETA, mean return and tracking error (no-op if disabled)."""

    def __init__(self, total: int, enabled: bool) -> None:
        from rich.console import Console

        # Not on a terminal (a log file, CI): a plain line on stderr every PLAIN_EVERY_S instead of the bar.
        self.plain = enabled and not Console().is_terminal
        self.enabled = enabled and not self.plain
        self._total, self._done, self._t0, self._last = total, 0, time.monotonic(), 0.0
        if self.enabled:
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            self._p = Progress(
                TextColumn("[bold]train"),
                BarColumn(),
                TextColumn("{task.completed:,.0f}/{task.total:,.0f} steps"),
                TextColumn("{task.fields[sps]:,.0f} steps/s"),
                TimeRemainingColumn(),
                TextColumn("return {task.fields[ret]:.2f}  track err {task.fields[err]:.3f} m/s"),
            )
            self._task = self._p.add_task("train", total=total, sps=0.0, ret=float("nan"), err=float("nan"))

    def __enter__(self) -> _Progress:
        if self.enabled:
            self._p.start()
        return self

    def update(self, steps: int, sps: float, ret: float, err: float) -> None:
        if self.enabled:
            self._p.update(self._task, advance=steps, sps=sps, ret=ret, err=err)
        elif self.plain:
            from pie_deploy.output import duration_text, eta_s

            self._done += steps
            now = time.monotonic()
            if now - self._last >= PLAIN_EVERY_S or self._done >= self._total:
                self._last = now
                eta = duration_text(eta_s(self._done, self._total, now - self._t0))
                print(f"train: {self._done:,}/{self._total:,} steps, {sps:,.0f} steps/s, ETA {eta}, return "
                      f"{ret:.2f}, track err {err:.3f} m/s", file=sys.stderr, flush=True)  # fmt: skip

    def __exit__(self, *exc: object) -> None:
        if self.enabled:
            self._p.stop()
