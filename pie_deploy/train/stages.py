"""What ``pie-deploy train blind|pie`` runs: configure, train (or resume), export the policy with its card.

Stage ``blind``: PPO on the blind walker's card (:func:`pie_deploy.train.export.blind_card_dict`), exported to
``<out>/lite3_blind_sim.onnx``. Stage ``pie`` (privileged teacher, then the PIE student by DAgger) is not built yet.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from pie_deploy.config.profile import RobotProfile, load_profile
from pie_deploy.errors import UserError
from pie_deploy.policy.card import PolicyCard, card_from_dict
from pie_deploy.train.config import EnvConfig, PpoConfig, TrainConfig
from pie_deploy.train.export import blind_card_dict, export_policy
from pie_deploy.train.trainer import CHECKPOINT, TrainResult, checkpoint_path, load_checkpoint, train

STAGES = ("blind", "pie")
EXPORT_NAME = {"blind": "lite3_blind_sim.onnx", "pie": "pie_sim.onnx"}


@dataclass
class StageReport:
    result: TrainResult
    onnx: Path
    card: PolicyCard
    parity_max_abs: float


def config_from_dict(data: dict) -> TrainConfig:
    """A :class:`TrainConfig` back from its ``to_dict`` form (as stored in a checkpoint)."""
    from hal.sim.randomisation import RandomisationRanges
    from pie_deploy.train import config as c

    env = dict(data["env"])
    env["ranges"] = RandomisationRanges(**{k: tuple(v) for k, v in env["ranges"].items()})
    env["commands"] = c.CommandConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in env["commands"].items()})
    env["terrain"] = c.TerrainConfig(**env["terrain"])
    env["noise"] = c.NoiseConfig(**env["noise"])
    if "contact" in env:
        env["contact"] = c.ContactRanges(**{k: tuple(v) for k, v in env["contact"].items()})
    env["rewards"] = c.RewardScales(**env["rewards"])
    ppo = {k: tuple(v) if isinstance(v, list) else v for k, v in data["ppo"].items()}
    rest = {k: v for k, v in data.items() if k not in ("env", "ppo")}
    return TrainConfig(env=EnvConfig(**env), ppo=PpoConfig(**ppo), **rest)


def resolve_config(
    stage: str, steps: int | None, envs: int | None, seed: int | None, resume: Path | None
) -> TrainConfig:
    """The run's config: the checkpoint's when resuming (``steps``/``envs`` may change it), else the defaults."""
    if stage not in STAGES:
        raise UserError(f"unknown training stage {stage!r} ({', '.join(STAGES)})")
    if resume is not None:
        path = checkpoint_path(resume)
        if not path.is_file():
            raise UserError(f"{resume}: no checkpoint to resume from (a .pt file or a run directory with {CHECKPOINT})")
        cfg = config_from_dict(load_checkpoint(path)["config"])
        if cfg.stage != stage:
            raise UserError(f"{resume}: the checkpoint is of stage {cfg.stage!r}, not {stage!r}")
    else:
        cfg = TrainConfig(stage=stage)
    if steps is not None:
        cfg = replace(cfg, total_steps=steps)
    if envs is not None:
        cfg = replace(cfg, env=replace(cfg.env, num_envs=envs))
    if seed is not None and resume is None:
        cfg = replace(cfg, seed=seed)
    return cfg


def run_stage(
    cfg: TrainConfig,
    out: Path,
    resume: Path | None = None,
    profile: RobotProfile | None = None,
    progress: bool = True,
) -> StageReport:
    """Train ``cfg`` into ``out`` (continuing ``resume``), then export the policy into ``out``."""
    if cfg.stage == "pie":
        raise UserError("train pie: the PIE stage (teacher by PPO, student by DAgger) is not implemented yet")
    profile = profile or load_profile()
    card_data = blind_card_dict(cfg.env, cfg.ppo.actor_hidden)
    card = card_from_dict(card_data, "training card")
    result, alg, env = train(cfg, card, profile, out, resume=resume, progress=progress)
    env.close()
    path = out / EXPORT_NAME[cfg.stage]
    trained, worst = export_policy(alg, card_data, cfg, result.env_steps, result.wall_s, path)
    return StageReport(result, path, trained, worst)
