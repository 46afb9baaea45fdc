"""The trained policy's card and its ONNX export through the project's exporter (`pie_deploy.policy.export`).

The blind walker's card is the vendor Lite3 interface (``obs [1,45] -> actions [1,12]``, kp 30 / kd 1, stand
pose (0, -0.8, 1.6) per leg, action scale 0.125 HipX / 0.25 others, 50 Hz) with legged_gym's observation scales
(angular velocity 0.25, command (2, 2, 0.25), joint velocity 0.05), the training command ranges, the training
action clip and target step limit, and a ``provenance`` block (card version 2).
"""

from __future__ import annotations

import hashlib
import subprocess
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from pie_deploy.config.profile import RobotProfile, load_profile
from pie_deploy.errors import CheckFailed
from pie_deploy.policy.card import LEGGED_GYM_TERMS, PolicyCard, card_from_dict, vendor_blind_card_dict
from pie_deploy.policy.card_check import check_card_against_graph
from pie_deploy.policy.card_facts import v3_card_dict
from pie_deploy.policy.export import PARITY_TOLERANCE, build_model, export, load_weights, parity_check, save
from pie_deploy.train.config import CHECKOUT, EnvConfig, TrainConfig, committed_path

SIM_ONLY = "trained in simulation only; never validated on hardware"
TRAINER = {
    "blind": "pie-deploy train (rsl-rl-lib PPO, MuJoCo rollout)",
    "pie": "pie-deploy train pie (DAgger from the teacher's PPO checkpoint, MuJoCo rollout, ray-cast depth)",
}


def blind_card_dict(env: EnvConfig, hidden: tuple[int, ...], max_target_step: float | None = None) -> dict[str, Any]:
    """The card a blind walker is trained under (see the module docstring); ``trained: false`` until export.
    ``max_target_step`` (rad per period, the training profile's) is what training allows the guard to pass: the
    deployment's guard holds the policy to it whatever the robot's profile says (None: left out of the card)."""
    data = vendor_blind_card_dict()
    data["name"] = "lite3-blind-sim"
    data["description"] = "Blind walker trained by pie-deploy in its own MuJoCo Lite3 (PPO)."
    data["observation"]["terms"] = [dict(t) for t in LEGGED_GYM_TERMS]
    data["control"]["action_clip"] = env.action_clip
    if max_target_step is not None:
        data["control"]["max_target_step"] = float(max_target_step)
    c = env.commands
    data["command_ranges"] = [list(c.vx), list(c.vy), list(c.wz)]
    data["model"] = {"hidden": list(hidden)}
    data["trained"] = False
    return data


def git_commit(root: Path | None = None) -> str:
    """The repository's HEAD commit (with ``+dirty`` when the tree has changes), or ``unknown``."""
    cwd = root or CHECKOUT
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd,
                               capture_output=True, text=True, check=True)  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def terrain_text(e: EnvConfig) -> str:
    """The training terrain in words, for the card's provenance."""
    t = e.terrain
    redraw = ", a robot past the top one sent to a random level" if t.redraw_top else ""
    text = (f"flat and rough box patches, tile tops up to {t.max_level * t.step_per_level:g} m ({t.tile} m tiles, "
            f"curriculum levels 0-{t.max_level}{redraw})")  # fmt: skip
    if t.stairs_p > 0:
        text = (f"{text}; staircases with probability {t.stairs_p:g}, {t.tile} m treads, rise "
                f"{t.stair_rise_per_level:g} m per level up to {t.max_level * t.stair_rise_per_level:g} m")  # fmt: skip
        if t.step_share > 0:
            text = f"{text}; a share {t.step_share:g} of them single steps (one rise, a 1 m top, one drop)"
            if t.step_spread > 0:
                text = f"{text}, the rise {t.tile:g}-{(1 + t.step_spread) * t.tile:g} m from the spawn"
        if t.obstacle_end_m is not None:
            text = f"{text}; an episode on them ends {t.obstacle_end_m:g} m from the spawn"
    return text


def provenance(cfg: TrainConfig, env_steps: int, wall_s: float) -> dict[str, Any]:
    """The card's provenance block for a run of ``cfg`` that took ``env_steps`` and ``wall_s``."""
    e = cfg.env
    return {
        "trainer": TRAINER[cfg.stage],
        "stage": cfg.stage,
        "steps": int(env_steps),
        "wall_time_s": round(float(wall_s), 1),
        "seed": cfg.seed,
        "git_commit": git_commit(),
        "terrain": terrain_text(e),
        "randomisation": {"enabled": e.randomise, "ranges": asdict(e.ranges)} if e.randomise else {"enabled": False},
        "physics": f"MuJoCo {e.physics_dt * 1000:g} ms x {e.decimation} substeps per action",
        "validation": SIM_ONLY,
        **(teachers_provenance(cfg) if cfg.stage == "pie" else {}),
    }


def teachers_provenance(cfg: TrainConfig) -> dict[str, Any]:
    """A PIE student's teachers (see `teacher_provenance`): the teacher, the flat teacher if it had one, and each
    track kind's specialist (``gap_teacher``, ...)."""
    entry = teacher_provenance(cfg.dagger.teacher)
    if cfg.dagger.flat_teacher is not None:
        entry.update(teacher_provenance(cfg.dagger.flat_teacher, "flat_teacher"))
    for kind, path in cfg.dagger.kind_teachers:
        entry.update(teacher_provenance(path, f"{kind}_teacher"))
    return entry


def teacher_provenance(teacher: str, key: str = "teacher") -> dict[str, Any]:
    """A teacher of a PIE student: its checkpoint's path (``key``) and the SHA-256 of the file (``key_sha256``; the
    committed teacher checkpoint is replaced as it trains on; the hash finds the version that taught this student
    in the history)."""
    entry: dict[str, Any] = {key: teacher}
    path = committed_path(teacher)
    if path.is_file():
        entry[f"{key}_sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    return entry


def actor_state_dict(alg: Any) -> dict[str, torch.Tensor]:
    """The rsl-rl actor's MLP weights renamed onto `pie_deploy.policy.pie_net.BlindMLP` (``mlp.`` -> ``actor.``);
    the action-noise parameters are left out (the exported policy is the mean action)."""
    state = alg.get_policy().state_dict()
    return {"actor." + k[len("mlp.") :]: v.detach().clone() for k, v in state.items() if k.startswith("mlp.")}


def export_policy(weights: dict[str, torch.Tensor], card_data: dict[str, Any], cfg: TrainConfig, env_steps: int,
                  wall_s: float, path: Path,
                  profile: RobotProfile | None = None) -> tuple[PolicyCard, float]:  # fmt: skip
    """Export ``weights`` (the card's model's state dict) to ``path`` with a ``trained: true`` card carrying
    provenance and the guard, camera and start facts of training under ``profile`` (the default one); returns
    (card, largest torch-onnxruntime action difference). Nothing is written if the graph and card disagree or
    parity fails."""
    data = dict(card_data, trained=True, provenance=provenance(cfg, env_steps, wall_s))
    # Card version 3: the guard training applied (travel check named), its camera and start protocol.
    data = v3_card_dict(card_from_dict(data, "trained card"), profile or load_profile(), travel_check=True)
    card = card_from_dict(data, "trained card")
    model = build_model(card, cfg.seed)
    load_weights(model, weights, "trained weights")
    proto = export(model, card)
    check_card_against_graph(card, proto, f"{path} (exported graph)")
    worst = parity_check(model, proto, card)
    if not worst <= PARITY_TOLERANCE:
        raise CheckFailed(f"torch and onnxruntime disagree: largest action difference {worst:.3g}")
    save(proto, path)
    return card, worst
