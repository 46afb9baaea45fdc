"""Specialists by track kind (``train pie --teacher-for KIND=CHECKPOINT``): each labels the robots on its kind's
tracks, the teacher the rest; the run's config keeps them (resume, provenance)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("rsl_rl")

from hal.sim.terrain import KINDS
from pie_deploy.config.profile import load_profile
from pie_deploy.errors import UserError
from pie_deploy.policy.card import card_from_dict
from pie_deploy.train.config import BLIND_CHECKPOINT, config_from_dict
from pie_deploy.train.export import teachers_provenance
from pie_deploy.train.stages import checkout_path, resolve_config, run_stage
from pie_deploy.train.student.dagger import DaggerTrainer, load_teacher, student_card_dict
from pie_deploy.train.trainer import LOG, load_checkpoint

TEACHER = "policies/checkpoints/parkour_teacher_2.pt"
GAP = "policies/checkpoints/parkour_gap_1.pt"


def _config():
    cfg = resolve_config("pie", None, 4, 5, None, teacher=Path(TEACHER), kind_teachers={"gap": Path(GAP)})
    return replace(cfg, env=replace(cfg.env, threads=1))


def test_the_config_keeps_the_specialists_through_a_checkpoint_and_names_them_in_provenance():
    cfg = _config()
    assert cfg.dagger.kind_teachers == (("gap", GAP),)
    assert config_from_dict(cfg.to_dict()).dagger.kind_teachers == (("gap", GAP),)
    prov = teachers_provenance(cfg)
    assert prov["teacher"] == TEACHER and prov["gap_teacher"] == GAP and len(prov["gap_teacher_sha256"]) == 64


def test_a_resumed_student_takes_the_specialists_it_is_given_in_place_of_its_own(tmp_path: Path):
    cfg = replace(_config(), total_steps=4 * 50, log_every=1)
    run_stage(cfg, tmp_path, progress=False)
    kept = resolve_config("pie", None, None, None, tmp_path)
    assert kept.dagger.kind_teachers == (("gap", GAP),)  # without --teacher-for: the run's own
    swapped = resolve_config("pie", None, None, None, tmp_path, kind_teachers={"step": Path(TEACHER)})
    assert swapped.dagger.kind_teachers == (("step", TEACHER),)  # all of them replaced
    with pytest.raises(UserError, match=r"tracks draw .* not 'ramp'"):  # checked as for a new run
        resolve_config("pie", None, None, None, tmp_path, kind_teachers={"ramp": Path(GAP)})
    # the resumed run labels with the new specialist and names it in its log line
    run_stage(replace(swapped, total_steps=2 * 4 * 50), tmp_path, resume=tmp_path, progress=False)
    start = [x for x in (tmp_path / LOG).read_text().splitlines() if "# start pie" in x]
    assert "gap teacher" in start[0] and f"step teacher {TEACHER}" in start[1] and "gap teacher" not in start[1]


def test_a_specialist_labels_the_robots_on_its_kinds_tracks_and_only_those():
    cfg = _config()
    teacher, teacher_cfg = load_teacher(checkout_path(TEACHER))
    gap, _ = load_teacher(checkout_path(GAP))
    card = card_from_dict(student_card_dict(teacher_cfg))
    tr = DaggerTrainer(cfg, card, load_profile(), teacher, kind_teachers={"gap": gap})
    try:
        env = tr.env
        # what the environment says of each robot is the kind of the track it drew
        for i in range(env.num_envs):
            drawn = env.terrains[i].segments[0].kind if env._track[i] else None
            assert [k for k in KINDS if env.on_track(k)[i]] == ([drawn] if drawn else [])
        env._track_kind[:] = [KINDS.index("gap"), KINDS.index("step"), -1, KINDS.index("gap")]
        obs = env.get_observations()["policy"]
        with torch.inference_mode():
            got, want_teacher, want_gap = tr.label(obs), teacher(obs), gap(obs)
        # (the specialist runs on its robots' rows alone: float32 sums in another order, within rounding)
        torch.testing.assert_close(got[[0, 3]], want_gap[[0, 3]])
        torch.testing.assert_close(got[[1, 2]], want_teacher[[1, 2]])
        assert not torch.allclose(want_gap, want_teacher)
        env._track_kind[:] = -1  # no robot on a gap: the teacher labels all
        with torch.inference_mode():
            torch.testing.assert_close(tr.label(obs), teacher(obs))
    finally:
        tr.env.close()


def test_a_students_run_logs_each_track_kinds_level(tmp_path: Path):
    """The student's curriculum has the teacher's per-kind columns: each kind's mean level per iteration, in the
    checkpoint's history (the curves) and on the log line, as a teacher's run logs them."""
    cfg = _config()
    cfg = replace(cfg, total_steps=cfg.env.num_envs * cfg.dagger.steps_per_iter, log_every=1)
    run_stage(cfg, tmp_path, progress=False)
    history = load_checkpoint(tmp_path / "checkpoint.pt")["history"]
    kinds = history["kind_levels"]
    assert kinds and set(kinds) <= set(cfg.env.terrain.track_kinds) and all(len(v) == 1 for v in kinds.values())
    line = next(x for x in (tmp_path / LOG).read_text().splitlines() if x[9:].startswith("it 1 "))
    assert all(f" {kind}={levels[0]:.2f}" in line for kind, levels in kinds.items())


def test_specialists_are_refused_where_they_cannot_label():
    with pytest.raises(UserError, match="is for train pie"):
        resolve_config("teacher", None, None, None, None, kind_teachers={"gap": Path(GAP)})
    with pytest.raises(UserError, match=r"tracks draw .* not 'ramp'"):
        resolve_config("pie", None, None, None, None, teacher=Path(TEACHER), kind_teachers={"ramp": Path(GAP)})
    with pytest.raises(UserError, match="stage 'blind' without the height map"):
        resolve_config("pie", None, None, None, None, teacher=Path(TEACHER),
                       kind_teachers={"gap": Path(BLIND_CHECKPOINT)})  # fmt: skip
    # the kinds the student draws decide: a student on steps alone has no gap tracks to label
    with pytest.raises(UserError, match="tracks draw step"):
        resolve_config("pie", None, None, None, None, teacher=Path(TEACHER), kinds=("step",),
                       kind_teachers={"gap": Path(GAP)})  # fmt: skip
    assert np.isin(list(dict(_config().dagger.kind_teachers)), KINDS).all()
    ckpt = load_checkpoint(checkout_path(GAP))
    assert config_from_dict(ckpt["config"]).env.height_map


def test_the_entropy_bonus_is_set_for_a_ppo_run_new_or_resumed_and_refused_for_the_student(tmp_path: Path):
    cfg = resolve_config("teacher", None, None, None, None, recipe="parkour", entropy_coef=0.004)
    assert cfg.ppo.entropy_coef == 0.004 and cfg.ppo.rsl_rl_cfg()["algorithm"]["entropy_coef"] == 0.004
    resumed = resolve_config("teacher", None, None, None, Path(GAP), entropy_coef=0.002)
    assert resumed.ppo.entropy_coef == 0.002
    assert resolve_config("teacher", None, None, None, Path(GAP)).ppo.entropy_coef == 0.01  # the run's own
    with pytest.raises(UserError, match="--entropy-coef is for train blind and train teacher"):
        resolve_config("pie", None, None, None, None, entropy_coef=0.004)


def test_the_students_realsense_camera_is_set_for_a_new_run_only():
    assert resolve_config("pie", None, None, None, None, realsense=1.0).dagger.realsense == 1.0
    assert resolve_config("pie", None, None, None, None).dagger.realsense == 0.0
    with pytest.raises(UserError, match="--realsense is for a new train pie run"):
        resolve_config("teacher", None, None, None, None, realsense=1.0)


def test_a_new_student_may_start_from_another_students_exported_weights(tmp_path: Path):
    from pie_deploy.train.student.dagger import student_weights, train_student

    source = "policies/checkpoints/pie_sim.pt"
    cfg = resolve_config("pie", 0, 4, 5, None, teacher=Path(TEACHER), init_from=Path(source))
    cfg = replace(cfg, env=replace(cfg.env, threads=1), total_steps=0)  # no iteration: the weights as loaded
    teacher, teacher_cfg = load_teacher(checkout_path(TEACHER))
    card = card_from_dict(student_card_dict(teacher_cfg))
    _, tr = train_student(cfg, card, load_profile(), teacher, tmp_path, progress=False)
    try:
        want = student_weights(load_checkpoint(checkout_path(source)))
        got = tr.model.state_dict()
        assert set(got) == set(want) and all(torch.equal(got[k], want[k]) for k in want)
        assert "starts from policies/checkpoints/pie_sim.pt" in (tmp_path / "train.log").read_text()
    finally:
        tr.env.close()
    with pytest.raises(UserError, match="a student starts from another student's"):
        resolve_config("pie", None, None, None, None, teacher=Path(TEACHER), init_from=Path(GAP))


def test_a_student_of_another_shape_is_refused_in_one_line(tmp_path: Path):
    ckpt = load_checkpoint(checkout_path("policies/checkpoints/pie_sim.pt"))
    ckpt.pop("average_state_dict", None)
    weights = dict(ckpt["student_state_dict"])
    name = sorted(weights)[0]
    weights[name] = torch.zeros(3, 3)  # one tensor of another shape
    ckpt["student_state_dict"] = weights
    path = tmp_path / "other.pt"
    torch.save(ckpt, path)
    with pytest.raises(UserError, match=rf"a student of another shape than this run's \({name} and 0 more differ\)"):
        resolve_config("pie", None, None, None, None, teacher=Path(TEACHER), init_from=path)
