"""Stage ``pie``: the PIE network (`PieModel`, the deployed graph) trained by
DAgger from a teacher (see `DaggerConfig` for every number).

The teacher is the blind walker's PPO checkpoint (its actor, o_t -> action); both see the same o_t, built by the
deployment's `ObservationBuilder` under the student's card, whose control and observation are the teacher's.
The student gets what the runner gives it on the robot (`StudentView`: H1
history, rendered 10 Hz depth through the deployment's depth stack, its GRU state carried from step to step and
zeroed at episode starts) and its visual tokens are recomputed only when a depth frame arrives, as the runner does.

Files in the run directory: ``checkpoint.pt`` (student weights, optimiser state, iteration, env steps, wall time,
config, history; atomic, every ``checkpoint_every_s`` and at every stop), ``train.log`` and ``curves.png``.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from hal.sim.camera import CameraErrors
from pie_deploy.config.profile import RobotProfile
from pie_deploy.policy.card import HeightMapSpec, PolicyCard
from pie_deploy.policy.export import reference_pie_card_dict
from pie_deploy.policy.net_config import PieConfig
from pie_deploy.policy.pie_net import BlindMLP, PieModel
from pie_deploy.train.config import TrainConfig, config_from_dict
from pie_deploy.train.envs.legged import LeggedEnv
from pie_deploy.train.export import blind_card_dict
from pie_deploy.train.student.perception import StudentView
from pie_deploy.train.trainer import (
    CHECKPOINT,
    CURVES,
    UPDATE_THREADS,
    TrainResult,
    _log,
    _Progress,
    _StopFlag,
    checkpoint_path,
    configure_torch_threads,
    levels_text,
    load_checkpoint,
    plot_kind_levels,
    record_levels,
    save_checkpoint_dict,
    torch_threads,
)

ESTIMATE_TARGETS = ("v_hat", "foot_clearance", "height_map")
#: A rollout of at least this many robots runs the student's CNN and core on `UPDATE_THREADS` torch threads (the
#: physics and ray pools wait meanwhile), a smaller one on one: 512 robots' core and CNN on two threads took 160-163
#: ms a step against 177-203 ms on one, but 64 robots' core took 25-36 ms on two against 6 ms on one with the other
#: core busy (each parallel region waits for a thread the machine gives to other work).
SHARED_ROLLOUT_ROBOTS = 256
#: ``on_step(t, action)``: called at every rollout step with the actions (N, 12) about to be taken.
StepHook = Callable[[int, np.ndarray], None]


def load_teacher(path: Path) -> tuple[BlindMLP, TrainConfig]:
    """A PPO checkpoint's actor (the mean action) and the config it was trained under: the blind walker
    (o_t -> action) or the privileged teacher ([o_t, height map] -> action)."""
    ckpt = load_checkpoint(path)
    cfg = config_from_dict(ckpt["config"])
    inputs = 45 + (HeightMapSpec().size if cfg.env.height_map else 0)
    model = BlindMLP(inputs, list(cfg.ppo.actor_hidden))
    state = {"actor." + k[len("mlp.") :]: v for k, v in ckpt["actor_state_dict"].items() if k.startswith("mlp.")}
    model.load_state_dict(state)
    return model.eval(), cfg


def student_card_dict(
    teacher: TrainConfig, max_target_step: float | None = None, next_obs: bool = True
) -> dict[str, Any]:
    """The PIE card (``policies/README.md``'s contract) with the teacher's control, observation terms and command
    ranges, so that both read the same o_t and their actions mean the same joint targets (``max_target_step``: the
    training profile's, as in `blind_card_dict`); ``next_obs`` False: the ablation without the successor-state
    estimate (`DaggerConfig.w_next_obs` 0), named so."""
    blind = blind_card_dict(teacher.env, teacher.ppo.actor_hidden, max_target_step)
    data = reference_pie_card_dict()
    data["name"] = "pie-sim" if next_obs else "pie-sim-no-next-obs"
    data["description"] = (
        "PIE network trained by pie-deploy in its own MuJoCo Lite3: actor by DAgger from the blind walker, "
        "estimator heads on simulator ground truth, depth from the trials' ray-casting camera."
    )
    if not next_obs:
        data["description"] += (
            " Ablation: no successor-state estimate (the paper's PIE w/o o_hat_{t+1}): the next_obs head is never "
            "trained, so the latent z is not shaped by predicting o_{t+1}."
        )
    data["control"] = dict(blind["control"])
    data["command_ranges"] = blind["command_ranges"]
    data["observation"]["terms"] = [dict(t) for t in blind["observation"]["terms"]]
    data["trained"] = False
    return data


@dataclass
class DaggerHistory:
    """One entry per iteration (curves and log)."""

    env_steps: list[int] = field(default_factory=list)
    action_loss: list[float] = field(default_factory=list)
    v_hat_rmse: list[float] = field(default_factory=list)
    tracking_error: list[float] = field(default_factory=list)
    episode_length_s: list[float] = field(default_factory=list)
    beta: list[float] = field(default_factory=list)
    steps_per_s: list[float] = field(default_factory=list)
    #: Mean curriculum level, and each track kind's (per-kind curriculum), per iteration from the first that
    #: recorded it (a run resumed from an older checkpoint starts them there).
    terrain_level: list[float] = field(default_factory=list)
    kind_levels: dict[str, list[float]] = field(default_factory=dict)


@dataclass
class Rollout:
    """``T`` steps of ``N`` robots: the student's inputs, the labels, and where episodes ended."""

    history: np.ndarray  # (T, N, H1, 45)
    frames: np.ndarray  # (F, H2, H, W): every depth stack that entered, in order
    frame_index: np.ndarray  # (T, N) into frames: the stack in force at each step
    h_in: np.ndarray  # (T, N, G): the GRU state the student started each step with
    action: np.ndarray  # (T, N, 12) the teacher's
    targets: dict[str, np.ndarray]  # (T, N, k) ground truth
    next_obs: np.ndarray  # (T, N, 45) the noise-free o_{t+1}
    next_valid: np.ndarray  # (T, N) the episode went on after step t (next_obs is its own)
    start: np.ndarray  # (T, N) step t begins an episode (the GRU state is zero)
    near: np.ndarray  # (T, N) the robot was near its track's obstacle at step t (`DaggerConfig.focus_window_m`)


def cnn_input(stacks: np.ndarray) -> torch.Tensor:
    """Depth stacks (B, H2, H, W) as the CNN's input tensor, channels-last: oneDNN's convolutions are faster on it
    (on one thread: 13-100 stacks forward 12-27 % faster, 96 forward and backward about 1.5x), the same sums to float
    rounding."""
    return torch.from_numpy(stacks).contiguous(memory_format=torch.channels_last)


def build_student(card: PolicyCard, seed: int) -> PieModel:
    torch.manual_seed(seed)
    return PieModel(PieConfig.from_card(card))


def init_actor_from_teacher(student: PieModel, teacher: BlindMLP) -> None:
    """Copy the teacher's MLP into the student's actor, whose input is [o_t, estimates]: the first layer's o_t
    columns get the teacher's o_t weights and the estimate columns zero. A blind teacher and the student then
    compute the same action; a privileged teacher's height-map columns have no counterpart (the student learns
    to use its estimates instead)."""
    src = [m for m in teacher.actor if isinstance(m, nn.Linear)]
    dst = [m for m in student.actor if isinstance(m, nn.Linear)]
    obs = student.cfg.obs_dim
    # Every layer alike but the first one's inputs (the student's has the estimates after o_t).
    if len(src) != len(dst) or any(a.weight.shape[0] != b.weight.shape[0] for a, b in zip(src, dst)) or any(
        a.weight.shape != b.weight.shape for a, b in zip(src[1:], dst[1:])
    ):
        raise ValueError("the student's actor and the teacher's MLP have different layer sizes")
    with torch.no_grad():
        for k, (a, b) in enumerate(zip(src, dst)):
            if k == 0:
                b.weight.zero_()
                b.weight[:, :obs] = a.weight[:, :obs]
            else:
                b.weight.copy_(a.weight)
            b.bias.copy_(a.bias)


class DaggerTrainer:
    """Rollouts with the teacher's labels and truncated-BPTT updates of the student (see the module docstring)."""

    def __init__(
        self, cfg: TrainConfig, card: PolicyCard, profile: RobotProfile, teacher: BlindMLP,
        model: PieModel | None = None, flat_teacher: BlindMLP | None = None,
        kind_teachers: dict[str, BlindMLP] | None = None,
    ) -> None:  # fmt: skip
        self.cfg, self.d = cfg, cfg.dagger
        self.card = card
        self.env = LeggedEnv(card, profile, cfg.env, seed=cfg.seed)
        errors = CameraErrors(realsense=self.d.realsense) if self.d.realsense else None
        self.view = StudentView(self.env, card, errors, self.d.realsense_share)
        self.teacher = teacher
        self.flat_teacher = flat_teacher
        self.kind_teachers = dict(kind_teachers or {})  # track kind -> its specialist (DaggerConfig.kind_teachers)
        if model is not None:  # a student trained elsewhere (e.g. to roll it out in another environment)
            self.model = model
        else:
            self.model = build_student(card, cfg.seed)
            if self.d.init_actor_from_teacher:
                init_actor_from_teacher(self.model, teacher)
        self.optim = torch.optim.Adam(self.model.parameters(), lr=self.d.learning_rate)
        self.average: AveragedModel | None = None
        if self.d.weight_average > 0:
            # Parameters and buffers alike; the first update copies the weights, so it may start at any iteration.
            ema = get_ema_multi_avg_fn(self.d.weight_average)
            self.average = AveragedModel(self.model, multi_avg_fn=ema, use_buffers=True)
        self.buffer: deque[Rollout] = deque(maxlen=self.d.buffer_iters)
        self.rng = np.random.default_rng(cfg.seed)
        n, g = self.env.num_envs, self.model.cfg.gru_hidden
        self.h = torch.zeros(1, n, g)
        self.tokens: torch.Tensor | None = None
        self.start = np.ones(n, dtype=bool)
        self.ep_track: deque[float] = deque(maxlen=200)
        self.ep_len: deque[float] = deque(maxlen=200)

    # ------------------------------------------------------------------------------------------- rollout
    def rollout(self, beta: float, steps: int | None = None, on_step: StepHook | None = None) -> Rollout:
        """``steps`` (default ``steps_per_iter``) policy steps of every robot; ``on_step(t, action)`` sees each
        step before it is taken (the student's inputs in `view`, the state behind them in `env`)."""
        env, view, d = self.env, self.view, self.d
        t_len, n = steps or d.steps_per_iter, env.num_envs
        hist = np.zeros((t_len, n, *view.history.shape[1:]), dtype=np.float32)
        frames: list[np.ndarray] = []
        index = np.zeros((t_len, n), dtype=np.int64)
        h_in = np.zeros((t_len, n, self.h.shape[-1]), dtype=np.float32)
        labels = np.zeros((t_len, n, 12), dtype=np.float32)
        targets = {k: [] for k in ESTIMATE_TARGETS}
        next_obs = np.zeros((t_len, n, 45), dtype=np.float32)
        next_valid = np.zeros((t_len, n), dtype=bool)
        start = np.zeros((t_len, n), dtype=bool)
        near = np.zeros((t_len, n), dtype=bool)
        current = np.zeros(n, dtype=np.int64)
        obs = env.get_observations()
        net_threads = UPDATE_THREADS if n >= SHARED_ROLLOUT_ROBOTS else 1
        with torch.inference_mode():
            for t in range(t_len):
                # The frames due now are cast on the renderer pool while this thread labels the step and takes the
                # estimator's targets (neither needs them).
                view.start_frames()
                near[t] = env.near_obstacle(*d.focus_window_m)
                for k, v in view.targets().items():
                    targets[k].append(v)
                teacher_action = self.label(obs["policy"])
                labels[t] = teacher_action.numpy()
                # The env's policy observation is the teacher's: o_t, then (a privileged teacher) the height map.
                view.observe(obs["policy"].numpy()[:, : self.card.obs_size])
                new = np.flatnonzero(view.changed | (self.tokens is None))
                if len(new):
                    with torch_threads(net_threads):
                        tok = self.model.depth.forward_inference(cnn_input(view.depth[new]))
                    if self.tokens is None:
                        self.tokens = torch.zeros(n, *tok.shape[1:])
                    self.tokens[new] = tok
                    current[new] = len(frames) + np.arange(len(new))
                    frames.extend(view.depth[new])
                index[t] = current
                hist[t] = view.history
                h_in[t] = self.h[0].numpy()
                start[t] = self.start
                with torch_threads(net_threads):
                    out = self.model.core(torch.from_numpy(view.history), self.tokens, self.h)
                use_teacher = torch.from_numpy(self.rng.random(n) < beta)[:, None]
                action = torch.where(use_teacher, teacher_action, out[0])
                if on_step is not None:
                    on_step(t, action.numpy())
                self.h = out[1]
                obs, _, dones, _ = env.step(action)
                done = dones.numpy()
                next_obs[t] = obs["critic"][:, :45].numpy()
                next_valid[t] = ~done
                ids = np.flatnonzero(done)
                self.start = done.copy()
                if len(ids):
                    view.reset(ids)
                    self.h[:, ids] = 0.0
        stats = env.pop_stats()
        self.ep_track.extend(stats.tracking_error)
        self.ep_len.extend(np.asarray(stats.lengths) * self.cfg.env.policy_dt)
        return Rollout(hist, np.stack(frames), index, h_in, labels,
                       {k: np.stack(v) for k, v in targets.items()}, next_obs, next_valid, start, near)  # fmt: skip

    def label(self, policy_obs: torch.Tensor) -> torch.Tensor:
        """(N, 12) the teachers' actions for the env's policy observation: the teacher's on staircases, the flat
        teacher's (from o_t alone) everywhere else when there is one, and on a track of a kind with a specialist
        (`DaggerConfig.kind_teachers`) that specialist's."""
        action = self.teacher(policy_obs)
        if self.flat_teacher is not None:
            stairs = torch.from_numpy(self.env.on_stairs)[:, None]
            action = torch.where(stairs, action, self.flat_teacher(policy_obs[:, : self.card.obs_size]))
        for kind, specialist in self.kind_teachers.items():
            here = torch.from_numpy(self.env.on_track(kind))
            if here.any():  # (its robots only: a specialist's forward pass over robots it does not label is waste)
                action[here] = specialist(policy_obs[here])
        return action

    # ------------------------------------------------------------------------------------------- learning
    def losses(self, batch: list[tuple[Rollout, int, int]]) -> dict[str, torch.Tensor]:
        """Mean losses over ``batch``: (rollout, first step, robot) sequences of ``seq_len`` steps, run through the
        GRU from the state the rollout had there. Each depth stack goes through the CNN once (it stays in force for
        several steps, as on the robot).

        Everything but the GRU's recurrence is independent of the recurrent state, so the proprio encoder, the
        transformer, the GRU's input gates, the heads and the actor run once over all ``seq_len`` x batch steps;
        only `GRU.recur` (one matrix product and the gates) runs step by step. The same sums as stepping
        `PieModel.estimate` (``tests/train/test_train_pie.py``): per-op overhead of small per-step batches was most
        of an update, and the update most of a 64-robot iteration."""
        length, count = self.d.seq_len, len(batch)

        def seq(get) -> torch.Tensor:  # (L * B, ...) of one field, step-major
            return torch.from_numpy(np.stack([get(r)[t0 : t0 + length, i] for r, t0, i in batch], axis=1)).flatten(0, 1)

        keys: dict[tuple[int, int], int] = {}
        frames: list[np.ndarray] = []
        where = np.zeros((length, count), dtype=np.int64)
        for b, (r, t0, i) in enumerate(batch):
            for s, f in enumerate(r.frame_index[t0 : t0 + length, i]):
                key = (id(r), int(f))
                if key not in keys:
                    keys[key] = len(frames)
                    frames.append(r.frames[f])
                where[s, b] = keys[key]
        model = self.model
        tokens = model.visual_tokens(cnn_input(np.stack(frames)))
        hist, start, label = seq(lambda r: r.history), seq(lambda r: r.start), seq(lambda r: r.action)
        truth = {k: seq(lambda r, k=k: r.targets[k]) for k in ESTIMATE_TARGETS}
        nxt, valid = seq(lambda r: r.next_obs), seq(lambda r: r.next_valid).float().view(length, count)
        gates = model.gru.input_gates(model.features(hist, tokens[torch.from_numpy(where.reshape(-1))]))
        gates, start = gates.view(length, count, -1), start.view(length, count, 1)
        h = torch.from_numpy(np.stack([r.h_in[t0, i] for r, t0, i in batch]))
        outputs = []
        for s in range(length):
            h = model.gru.recur(gates[s], torch.where(start[s], torch.zeros_like(h), h))
            outputs.append(h)
        est = model.readout(torch.cat(outputs))
        action = model.act(hist[:, -1], est)
        terms = {"action": ((action - label) ** 2).mean()}
        for k in ESTIMATE_TARGETS:
            terms[k] = ((est[k] - truth[k]) ** 2).mean()
        err = ((est["next_obs"] - nxt) ** 2).mean(1).view(length, count)
        terms["next_obs"] = ((err * valid).sum(1) / valid.sum(1).clamp(min=1.0)).mean()  # per step, as stepped
        mu, logvar = est["z"], est["z_logvar"]
        terms["kl"] = (0.5 * (mu**2 + logvar.exp() - 1.0 - logvar).sum(1)).mean()
        return terms

    def update(self) -> dict[str, float]:
        d = self.d
        weights = {"action": d.w_action, "v_hat": d.w_v_hat, "foot_clearance": d.w_foot_clearance,
                   "height_map": d.w_height_map, "next_obs": d.w_next_obs, "kl": d.kl}  # fmt: skip
        last: dict[str, float] = {}
        focused = round(d.focus * d.batch_seqs)  # the first `focused` sequences of each batch
        with torch_threads(UPDATE_THREADS):  # (the rollout's one thread leaves the cores to the physics pool)
            for _ in range(d.updates_per_iter):
                batch = [self._sequence(focused=s < focused) for s in range(d.batch_seqs)]
                terms = self.losses(batch)
                loss = sum(weights[k] * v for k, v in terms.items())
                self.optim.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(self.model.parameters(), d.max_grad_norm)
                self.optim.step()
                last = {k: float(v.detach()) for k, v in terms.items()}
        return last

    def _sequence(self, focused: bool) -> tuple[Rollout, int, int]:
        """One (rollout, first step, robot) of the buffer: uniformly, or (``focused``) centred on a step drawn from
        those near an obstacle (uniformly when the drawn rollout has none)."""
        length = self.d.seq_len
        r = self.buffer[int(self.rng.integers(len(self.buffer)))]
        steps = r.history.shape[0]
        if focused:
            t_near, i_near = np.nonzero(r.near)
            if len(t_near):
                k = int(self.rng.integers(len(t_near)))
                t0 = min(max(int(t_near[k]) - length // 2, 0), steps - length)
                return r, t0, int(i_near[k])
        return r, int(self.rng.integers(0, steps - length + 1)), int(self.rng.integers(r.history.shape[1]))

    def average_weights(self) -> None:
        """Fold this iteration's weights into the moving average (no-op without one)."""
        if self.average is not None:
            self.average.update_parameters(self.model)

    def export_state_dict(self) -> dict[str, torch.Tensor]:
        """The weights to export: the moving average's when there is one with an update in it, else the model's."""
        if self.average is not None and int(self.average.n_averaged) > 0:
            return {k: v.detach().clone() for k, v in self.average.module.state_dict().items()}
        return self.model.state_dict()

    def beta(self, iteration: int) -> float:
        return max(0.0, 1.0 - iteration / max(1, self.d.beta_iters))


def student_weights(ckpt: dict[str, Any]) -> dict[str, torch.Tensor]:
    """A DAgger checkpoint's student as it was exported: the moving average of its weights where it has one with an
    update in it (`DaggerTrainer.export_state_dict`), else its last weights."""
    average = ckpt.get("average_state_dict")
    if average is not None and int(average.get("n_averaged", torch.tensor(0))) > 0:
        prefix = "module."
        return {k[len(prefix) :]: v for k, v in average.items() if k.startswith(prefix)}
    return ckpt["student_state_dict"]


def train_student(
    cfg: TrainConfig, card: PolicyCard, profile: RobotProfile, teacher: BlindMLP, out: Path,
    resume: Path | None = None, progress: bool = True, flat_teacher: BlindMLP | None = None,
    kind_teachers: dict[str, BlindMLP] | None = None,
) -> tuple[TrainResult, DaggerTrainer]:  # fmt: skip
    """Run DAgger from ``teacher`` (``flat_teacher`` off the staircases, ``kind_teachers`` on their tracks) until
    ``cfg.total_steps`` env steps (continuing ``resume``); returns (result, trainer)."""
    out.mkdir(parents=True, exist_ok=True)
    configure_torch_threads()  # as in PPO: the physics and depth pool gets the cores
    tr = DaggerTrainer(cfg, card, profile, teacher, flat_teacher=flat_teacher, kind_teachers=kind_teachers)
    history, iteration, env_steps, wall0 = DaggerHistory(), 0, 0, 0.0
    if resume is not None:
        ckpt = load_checkpoint(checkpoint_path(resume))
        tr.model.load_state_dict(ckpt["student_state_dict"])
        tr.optim.load_state_dict(ckpt["optimizer_state_dict"])
        for group in tr.optim.param_groups:  # the run's rate, which a resume may lower (Adam's moments stay)
            group["lr"] = cfg.dagger.learning_rate
        iteration, env_steps, wall0 = int(ckpt["iteration"]), int(ckpt["env_steps"]), float(ckpt["wall_s"])
        history = DaggerHistory(**ckpt["history"])
        if tr.average is not None and "average_state_dict" in ckpt:
            tr.average.load_state_dict(ckpt["average_state_dict"])
        levels = np.asarray(ckpt.get("levels", ()))
        if len(levels) == tr.env.num_envs:  # the curriculum goes on where it stood (older checkpoints: from the start)
            tr.env.set_levels(levels)
        tr.rng = np.random.default_rng(cfg.seed + iteration)
    elif cfg.init_from is not None:
        tr.model.load_state_dict(student_weights(load_checkpoint(Path(cfg.init_from))))
        _log(out, f"# the student starts from {cfg.init_from} (its exported weights)")
    per_iter = tr.env.num_envs * cfg.dagger.steps_per_iter
    remaining = max(0, math.ceil((cfg.total_steps - env_steps) / per_iter))
    _log(out, f"# start pie (DAgger): iteration {iteration}, env steps {env_steps}, {remaining} iterations to go, "
              f"{tr.env.num_envs} robots, teacher {cfg.dagger.teacher}"
              + (f", flat teacher {cfg.dagger.flat_teacher}" if flat_teacher is not None else "")
              + "".join(f", {kind} teacher {path}" for kind, path in cfg.dagger.kind_teachers))  # fmt: skip
    t_start = time.monotonic()
    last_ckpt = t_start

    def save() -> None:
        save_checkpoint_dict(out / CHECKPOINT, {
            "student_state_dict": tr.model.state_dict(), "optimizer_state_dict": tr.optim.state_dict(),
            "iteration": iteration, "env_steps": env_steps, "wall_s": wall0 + time.monotonic() - t_start,
            "config": cfg.to_dict(), "history": history.__dict__, "stage": cfg.stage, "levels": tr.env.levels.copy(),
            **({"average_state_dict": tr.average.state_dict()} if tr.average is not None else {}),
        })  # fmt: skip
        plot_dagger(history, out / CURVES)

    stopped = False
    with _StopFlag() as stop, _Progress(remaining * per_iter, enabled=progress) as bar:
        for _ in range(remaining):
            t0 = time.monotonic()
            beta = tr.beta(iteration)
            tr.buffer.append(tr.rollout(beta))
            losses = tr.update()
            tr.average_weights()
            iteration += 1
            env_steps += per_iter
            sps = per_iter / (time.monotonic() - t0)
            r = tr.buffer[-1]
            history.env_steps.append(env_steps)
            history.action_loss.append(losses["action"])
            history.v_hat_rmse.append(math.sqrt(losses["v_hat"]))
            history.tracking_error.append(float(np.mean(tr.ep_track)) if tr.ep_track else float("nan"))
            history.episode_length_s.append(float(np.mean(tr.ep_len)) if tr.ep_len else float("nan"))
            history.beta.append(beta)
            history.steps_per_s.append(sps)
            record_levels(tr.env, history.terrain_level, history.kind_levels)
            bar.update(per_iter, sps, -losses["action"], history.tracking_error[-1])
            if iteration % cfg.log_every == 0:
                loss = " ".join(f"{k}={v:.4f}" for k, v in losses.items())
                _log(out, f"it {iteration} steps {env_steps} sps {sps:.0f} beta {beta:.2f} "
                          f"track_err {history.tracking_error[-1]:.3f} ep_len_s {history.episode_length_s[-1]:.2f} "
                          f"{levels_text(history.terrain_level, history.kind_levels)} "
                          f"frames {len(r.frames)} {loss}")  # fmt: skip
            if time.monotonic() - last_ckpt >= cfg.checkpoint_every_s:
                save()
                last_ckpt = time.monotonic()
            if stop.set:
                stopped = True
                break
    save()
    wall = wall0 + time.monotonic() - t_start
    _log(out, f"# stop: iteration {iteration}, env steps {env_steps}, wall {wall:.0f} s, "
              f"{'signal' if stopped else 'done'}")  # fmt: skip
    return TrainResult(out, iteration, env_steps, wall, history, stopped), tr


def plot_dagger(h: DaggerHistory, path: Path) -> None:
    """Action loss, v_hat RMSE, tracking error, episode length and the curriculum levels against env steps."""
    if not h.env_steps:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 2, figsize=(10, 8.5), sharex=True)
    x = np.asarray(h.env_steps)
    series = [("action MSE (vs teacher)", h.action_loss), ("v_hat RMSE (m/s)", h.v_hat_rmse),
              ("tracking error (m/s)", h.tracking_error), ("episode length (s)", h.episode_length_s),
              ("mean terrain level", h.terrain_level), ("env steps / s", h.steps_per_s)]  # fmt: skip
    for ax, (title, ys) in zip(axes.ravel(), series):
        ax.plot(x[len(x) - len(ys) :], ys, label="all robots")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    plot_kind_levels(axes[2, 0], x, h.kind_levels)
    for ax in axes[2]:
        ax.set_xlabel("env steps")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
