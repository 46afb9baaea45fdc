"""Parity with training, end to end: the simulator writes a reference log, the deployment pipeline rebuilds it.

A clean log agrees to 1e-6 on every proprioceptive term; each known deployment mistake, injected into a log, is
detected, named as the first disagreeing term, and diagnosed.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hal.geometry import quat_to_rpy, rpy_to_matrix
from pie_deploy.cli import app
from pie_deploy.errors import UserError
from pie_deploy.parity.compare import check_parity
from pie_deploy.parity.log import ParityLog
from pie_deploy.parity.sim_log import record_sim_log, training_depth_inputs
from pie_deploy.policy.card import card_from_dict, pie_reference_card_dict

REPO = Path(__file__).resolve().parents[2]
CARD = card_from_dict(pie_reference_card_dict())
SLICES = CARD.observation.slices()
LEG_SWAP = {"FL": "FR", "FR": "FL", "HL": "HR", "HR": "HL"}


@pytest.fixture(scope="module")
def clean() -> ParityLog:
    return record_sim_log(CARD, steps=100, seed=0)


def injected(log: ParityLog) -> ParityLog:
    return copy.deepcopy(log)


def columns(log: ParityLog, mapping: dict[str, str]) -> list[int]:
    """For each logged column, the column whose data it gets under a leg renaming."""
    names = log.joint_names
    return [names.index(mapping.get(n[:2], n[:2]) + n[2:]) for n in names]


def first(log: ParityLog, **kwargs):
    report = check_parity(log, **kwargs)
    assert not report.ok
    name, _step = report.first_disagreement()
    return report, name, report.diagnosis_of(name) or ""


def test_clean_sim_log_agrees_to_1e6(clean: ParityLog, tmp_path: Path) -> None:
    path = tmp_path / "clean.npz"
    clean.save(path)
    log = ParityLog.load(path)  # round trip through the file format
    report = check_parity(log)
    assert report.ok, report.format()
    for term in report.terms:
        assert term.max_error <= 1e-6, term
    assert report.depth is not None and report.depth.max_error <= 1e-6
    # the log really moves: turning base, every joint different, depth frames at 10 Hz
    rpy = quat_to_rpy(log.base_quat)
    assert np.ptp(rpy[:, 2]) > 0.05 and np.ptp(log.base_ang_vel, axis=0).min() > 0.1
    assert np.unique(np.round(log.joint_pos[-20:].std(axis=0), 6)).size == 12
    assert log.depth_raw.shape[0] == 20 and log.depth_raw.dtype == np.uint16


def test_clean_log_in_another_joint_order_agrees() -> None:
    order = [f"{leg}_{j}_joint" for leg in ("FR", "FL", "HR", "HL") for j in ("HipX", "HipY", "Knee")]
    log = record_sim_log(CARD, steps=40, depth=False, joint_order=order)
    assert log.joint_names[0] == "FR_HipX"
    report = check_parity(log)
    assert report.ok and max(t.max_error for t in report.terms) <= 1e-6


def test_joint_permutation(clean: ParityLog) -> None:
    log = injected(clean)
    perm = columns(log, {"FL": "HL", "HL": "FL", "FR": "HR", "HR": "FR"})  # front and hind legs exchanged
    log.joint_pos, log.joint_vel = log.joint_pos[:, perm], log.joint_vel[:, perm]
    report, name, diagnosis = first(log)
    assert name == "joint_pos"
    assert diagnosis.startswith("joint permutation") and "FL_HipX<-HL_HipX" in diagnosis
    assert report.diagnosis_of("joint_vel").startswith("joint permutation")


def test_left_right_mirror(clean: ParityLog) -> None:
    log = injected(clean)
    perm = columns(log, LEG_SWAP)
    hipx = [i for i, n in enumerate(log.joint_names) if n.endswith("HipX")]
    for key in ("joint_pos", "joint_vel"):
        values = getattr(log, key)[:, perm]
        values[:, hipx] *= -1.0  # a mirror image: the abduction angle changes sign
        setattr(log, key, values)
    _, name, diagnosis = first(log)
    assert name == "joint_pos" and diagnosis.startswith("left/right mirror")
    assert "sign flipped" in diagnosis and "HipX" in diagnosis


def test_degrees_for_radians(clean: ParityLog) -> None:
    log = injected(clean)
    log.base_ang_vel = np.degrees(log.base_ang_vel)  # the deployment is handed deg/s
    _, name, diagnosis = first(log)
    assert name == "base_ang_vel" and diagnosis.startswith("degrees for radians")


def test_gyro_frame(clean: ParityLog) -> None:
    log = injected(clean)
    rot = rpy_to_matrix(quat_to_rpy(log.base_quat))
    log.base_ang_vel = np.einsum("tij,tj->ti", rot, log.base_ang_vel)  # world-frame gyro
    _, name, diagnosis = first(log)
    assert name == "base_ang_vel" and diagnosis.startswith("gyro frame")
    assert "world frame" in diagnosis


def test_quaternion_order(clean: ParityLog) -> None:
    log = injected(clean)
    log.base_quat = np.roll(log.base_quat, -1, axis=1)  # stored xyzw, but the log still says wxyz
    _, name, diagnosis = first(log)
    assert name == "projected_gravity"
    assert diagnosis.startswith("quaternion order") and "xyzw" in diagnosis


def test_constant_scale_factor(clean: ParityLog) -> None:
    log = injected(clean)
    log.obs[:, SLICES["joint_vel"]] *= 2.0  # training scaled dq by 0.1, the card says 0.05
    _, name, diagnosis = first(log)
    assert name == "joint_vel" and diagnosis.startswith("constant scale factor") and "2 x" in diagnosis


def test_one_frame_delay_in_proprio(clean: ParityLog) -> None:
    log = injected(clean)
    sl = SLICES["last_action"]
    log.obs[1:, sl] = log.obs[:-1, sl]  # training's "last action" was the one before
    log.obs[0, sl] = 0.0
    _, name, diagnosis = first(log)
    assert name == "last_action" and diagnosis.startswith("one-frame delay")


def _redo_depth(log: ParityLog, **changes) -> ParityLog:
    out = injected(log)
    spec = dataclasses.replace(CARD.depth, **changes)
    out.depth_input = training_depth_inputs(log.depth_raw, log.depth_scale, log.depth_frame, spec)
    return out


def test_depth_clip_range(clean: ParityLog) -> None:
    log = _redo_depth(clean, far=3.0, norm_scale=1 / 3.0)  # training: [0, 3] m into [-0.5, 0.5]; the card: 2 m
    report, name, diagnosis = first(log)
    assert all(t.ok for t in report.terms)
    assert name == "depth" and diagnosis.startswith("depth clip range") and "3.00 m" in diagnosis
    assert report.depth.fraction_over > 0


def test_depth_normalisation(clean: ParityLog) -> None:
    log = _redo_depth(clean, norm_scale=1.0, norm_offset=0.0)  # training fed metres
    _, name, diagnosis = first(log)
    assert name == "depth" and diagnosis.startswith("depth normalisation") and "d * 1 + " in diagnosis


def test_depth_one_frame_delay(clean: ParityLog) -> None:
    log = _redo_depth(clean, delay_frames=CARD.depth.delay_frames + 1)
    _, name, diagnosis = first(log)
    assert name == "depth" and diagnosis.startswith("one-frame delay") and "older" in diagnosis


def test_policy_actions_compared(tmp_path: Path) -> None:
    onnxruntime = pytest.importorskip("onnxruntime")
    from pie_deploy.policy.runner import PolicyRunner

    path = REPO / "policies" / "blind_reference.onnx"
    runner = PolicyRunner.load(path)
    card = runner.card
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    inp, out = card.io.proprio, card.io.action

    def policy(step: int, obs: np.ndarray, depth: None) -> np.ndarray:  # the training side runs the graph itself
        return session.run([out], {inp: obs.astype(np.float32)[None]})[0][0]

    log = record_sim_log(card, steps=40, depth=False, actor=policy)
    report = check_parity(log, runner=runner)
    assert report.ok, report.format()
    assert [a.label for a in report.actions] == ["actions (log's inputs)", "actions (deployed)"]
    assert all(a.max_error <= 1e-5 for a in report.actions)
    bad = injected(log)
    bad.action = bad.action * 1.1
    report = check_parity(bad, runner=runner)
    assert not report.ok and all(not a.ok for a in report.actions) and all(t.ok for t in report.terms)

    good, wrong = tmp_path / "good.npz", tmp_path / "bad.npz"
    log.save(good)
    bad.save(wrong)
    cli = CliRunner()
    assert cli.invoke(app, ["parity", str(good), "--policy", str(path)]).exit_code == 0
    assert cli.invoke(app, ["parity", str(wrong), "--policy", str(path)]).exit_code == 1


def test_pie_policy_with_depth_and_memory(tmp_path: Path) -> None:
    """The PIE reference graph (history, depth stack, GRU state) run plainly by the training side; the deployment's
    runner (depth-feature reuse, its own history and recurrent state) reproduces every action."""
    onnxruntime = pytest.importorskip("onnxruntime")
    from pie_deploy.policy.runner import PolicyRunner

    path = REPO / "policies" / "pie_reference.onnx"
    runner = PolicyRunner.load(path)
    card = runner.card
    spec = card.observation
    assert (spec.history_order, spec.history_reset) == ("oldest_first", "first_observation")
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    io = card.io
    history: list[np.ndarray] = []
    state = {"h": np.zeros(io.recurrent_shape, dtype=np.float32)}

    def policy(step: int, obs: np.ndarray, depth: np.ndarray | None) -> np.ndarray:
        history[:] = [obs] * spec.history_length if not history else [*history[1:], obs]
        feeds = {
            io.proprio: np.array(history, dtype=np.float32)[None],
            io.depth: depth[None],
            io.recurrent_in: state["h"],
        }
        action, state["h"] = session.run([io.action, io.recurrent_out], feeds)
        return action[0]

    log = record_sim_log(card, steps=30, actor=policy)
    report = check_parity(log, runner=runner)
    assert report.ok, report.format()
    assert report.depth is not None and report.depth.max_error == 0.0
    assert all(a.max_error <= 1e-5 for a in report.actions)
    # a card whose history order differs from training's: the observations agree, the actions from step 1 do not
    override = tmp_path / "newest_first.yaml"
    override.write_text("observation: {history_order: newest_first}\n")
    report = check_parity(log, runner=PolicyRunner.load(path, card_yaml=override))
    assert all(t.ok for t in report.terms) and report.depth.ok
    assert [a.first_step for a in report.actions] == [1, 1]
    assert "observations agree, actions do not" in report.format()


def test_cli_exit_codes_and_report(clean: ParityLog, tmp_path: Path, monkeypatch, capsys) -> None:
    from pie_deploy.cli import run

    good = tmp_path / "good.npz"
    clean.save(good)
    bad = injected(clean)
    bad.base_quat = np.roll(bad.base_quat, -1, axis=1)
    bad_path = tmp_path / "bad.npz"
    bad.save(bad_path)
    cli = CliRunner()
    result = cli.invoke(app, ["parity", str(good)])
    assert result.exit_code == 0, result.output
    assert "parity OK" in result.output and "projected_gravity" in result.output
    result = cli.invoke(app, ["parity", str(bad_path)])
    assert result.exit_code == 1
    assert "first disagreement: projected_gravity at step 0: quaternion order" in result.output
    result = cli.invoke(app, ["parity", str(bad_path), "--json"])
    doc = json.loads(result.stdout[result.stdout.index("{") :])
    assert result.exit_code == 1 and doc["ok"] is False
    assert doc["first_disagreement"] == {"name": "projected_gravity", "step": 0}
    assert "quaternion order" in next(t["diagnosis"] for t in doc["terms"] if t["name"] == "projected_gravity")
    # a card given on the command line replaces the log's: far 3 m against a log trained at 2 m
    card_file = tmp_path / "card.yaml"
    card_file.write_text("depth: {far: 3.0}\n")
    result = cli.invoke(app, ["parity", str(good), "--card", str(card_file)])
    assert result.exit_code == 1 and "depth clip range" in result.output
    # user errors: one line, exit 2
    broken = tmp_path / "broken.npz"
    np.savez(broken, format=np.array("pie-deploy-parity-log/1"), dt=np.array(0.02))
    for argv, message in (([str(tmp_path / "missing.npz")], "log file not found"), ([str(broken)], "base_quat")):
        monkeypatch.setattr(sys, "argv", ["pie-deploy", "parity", *argv])
        with pytest.raises(SystemExit) as exc:
            run()
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1
    with pytest.raises(UserError, match=r"broken\.npz: base_quat: missing"):
        ParityLog.load(broken)


def test_log_checks_shapes(clean: ParityLog, tmp_path: Path) -> None:
    log = injected(clean)
    log.joint_vel = log.joint_vel[:, :11]
    with pytest.raises(UserError, match=r"joint_vel: expected shape \(100, 12\)"):
        log.validate()
    assert math.isclose(clean.dt, 0.02)
