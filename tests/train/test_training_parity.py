"""Parity against real training: the DAgger environment's own log (raw MuJoCo quantities, the o_t and depth input
the trainer fed the student) rebuilt by the deployment's code agrees; an error injected into the trainer's
observation is named."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rsl_rl")

from typer.testing import CliRunner

from pie_deploy.cli import app
from pie_deploy.config.profile import load_profile
from pie_deploy.parity.compare import check_parity
from pie_deploy.parity.log import ParityLog
from pie_deploy.policy.card import card_from_dict
from pie_deploy.train.config import DaggerConfig, EnvConfig, TrainConfig
from pie_deploy.train.stages import teacher_path
from pie_deploy.train.student.dagger import DaggerTrainer, load_teacher, student_card_dict
from pie_deploy.train.student.parity_log import record_training_log


@pytest.fixture(scope="module")
def trainer() -> DaggerTrainer:
    dagger = DaggerConfig()
    teacher, teacher_cfg = load_teacher(teacher_path(dagger))
    cfg = TrainConfig(stage="pie", seed=2, dagger=dagger, env=EnvConfig(num_envs=2, threads=1))
    card = card_from_dict(student_card_dict(teacher_cfg))
    return DaggerTrainer(cfg, card, load_profile(), teacher)


def test_training_log_agrees_with_the_deployment(trainer: DaggerTrainer, tmp_path: Path) -> None:
    log = record_training_log(trainer, steps=120)
    log.save(tmp_path / "train_log.npz")
    result = CliRunner().invoke(app, ["parity", str(tmp_path / "train_log.npz")])
    assert result.exit_code == 0, result.output
    log = ParityLog.load(tmp_path / "train_log.npz")
    report = check_parity(log)
    assert report.ok, report.format()
    assert max(t.max_error for t in report.terms) <= 1e-5
    assert report.depth is not None and report.depth.max_error <= 1e-6
    # the log is a real walk: depth at 10 Hz, the joints moving, the base turning or moving
    assert log.depth_raw.shape[0] == 120 // 5 and np.ptp(log.joint_pos, axis=0).min() > 0.01
    assert np.abs(log.command).max() > 0


def _delayed_last_action(builder):
    build, previous = builder.build_batch, {}

    def build_batch(gyro, gravity, command, q, dq, last_action):
        prev = previous.get("a", np.zeros_like(last_action))
        previous["a"] = np.array(last_action, copy=True)
        return build(gyro, gravity, command, q, dq, prev)

    return build_batch


def _scaled_joint_vel(builder):
    build = builder.build_batch
    return lambda gyro, gravity, command, q, dq, last: build(gyro, gravity, command, q, dq * 1.5, last)


@pytest.mark.parametrize(
    ("inject", "term", "diagnosis"),
    [
        (_scaled_joint_vel, "joint_vel", "constant scale factor"),
        (_delayed_last_action, "last_action", "one-frame delay"),
    ],
)
def test_an_error_in_the_trainers_observation_is_named(
    trainer: DaggerTrainer, monkeypatch: pytest.MonkeyPatch, tmp_path: Path, inject, term: str, diagnosis: str
) -> None:
    from pie_deploy.control.observation import ObservationBuilder

    original = ObservationBuilder.__init__

    def patched(self, *args, **kwargs):
        original(self, *args, **kwargs)
        self.build_batch = inject(self)

    monkeypatch.setattr(ObservationBuilder, "__init__", patched)  # the twin environment's builder is wrong
    log = record_training_log(trainer, steps=60)
    log.save(tmp_path / "train_log.npz")
    result = CliRunner().invoke(app, ["parity", str(tmp_path / "train_log.npz")])
    assert result.exit_code == 1 and term in result.output, result.output
    report = check_parity(log)
    assert not report.ok
    name, _ = report.first_disagreement()
    assert name == term and report.diagnosis_of(term).startswith(diagnosis), report.format()
