"""PIE stage smoke test: a few DAgger iterations on a handful of robots train the estimator heads on the
simulator's truth, and the export has exactly the PIE contract (the runner loads it and steps it with depth)."""

from __future__ import annotations

import hashlib
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

pytest.importorskip("rsl_rl")

from hal.sim.terrain import FLAT_SINK, STAIR_RINGS
from pie_deploy.config.profile import load_profile
from pie_deploy.errors import UserError
from pie_deploy.policy.card import card_from_dict
from pie_deploy.policy.runner import PolicyRunner
from pie_deploy.train.config import (
    BLIND_CHECKPOINT,
    TEACHER_CHECKPOINT,
    DaggerConfig,
    EnvConfig,
    NoiseConfig,
    TrainConfig,
    config_from_dict,
)
from pie_deploy.train.export import SIM_ONLY
from pie_deploy.train.stages import (
    EXPORT_NAME,
    PARITY_LOG,
    checkout_path,
    load_flat_teacher,
    resolve_config,
    run_stage,
    teacher_path,
)
from pie_deploy.train.student.dagger import DaggerTrainer, load_teacher, student_card_dict, train_student
from pie_deploy.train.trainer import CHECKPOINT, CURVES, LOG, load_checkpoint

ENVS, STEPS = 4, 30


def tiny_pie_config(iterations: int, init_actor: bool = True) -> TrainConfig:
    env = EnvConfig(num_envs=ENVS, randomise=False, noise=NoiseConfig(0.0, 0.0, 0.0, 0.0), threads=1)
    dagger = DaggerConfig(steps_per_iter=STEPS, seq_len=10, updates_per_iter=2, batch_seqs=4, beta_iters=2,
                          learning_rate=1e-3, init_actor_from_teacher=init_actor)  # fmt: skip
    return TrainConfig(stage="pie", total_steps=ENVS * STEPS * iterations, seed=5, env=env, dagger=dagger,
                       checkpoint_every_s=1e9, log_every=1)  # fmt: skip


def test_dagger_iterations_train_the_estimator_and_export_the_pie_contract(tmp_path: Path):
    cfg = tiny_pie_config(8)
    cfg = replace(cfg, dagger=replace(cfg.dagger, flat_teacher=BLIND_CHECKPOINT))  # both teachers the blind walker
    report = run_stage(cfg, tmp_path, progress=False)
    h = report.result.history
    assert len(h.env_steps) == 8
    assert np.mean(h.v_hat_rmse[-3:]) < 0.8 * np.mean(h.v_hat_rmse[:2])  # the velocity head learns the truth
    # the actor started as the teacher (a from-scratch student's action MSE is ~1) and stays near it
    assert h.action_loss[0] < 1e-4 and max(h.action_loss) < 0.2
    for name in (CHECKPOINT, LOG, CURVES, PARITY_LOG):
        assert (tmp_path / name).is_file()
    assert report.onnx.name == EXPORT_NAME["pie"]
    card = report.card
    assert card.kind == "pie" and card.trained and card.provenance["stage"] == "pie"
    assert card.provenance["validation"] == SIM_ONLY and card.provenance["steps"] == report.result.env_steps
    teacher = checkout_path(card.provenance["teacher"])  # the teacher's file, found by the hash recorded
    assert card.provenance["teacher_sha256"] == hashlib.sha256(teacher.read_bytes()).hexdigest()
    assert card.provenance["flat_teacher_sha256"] == card.provenance["teacher_sha256"]
    policy = PolicyRunner.load(report.onnx)
    assert policy.card.io.depth_features is not None  # the CNN runs only when a depth frame arrives
    depth = np.zeros(card.depth.input_shape, dtype=np.float32)
    out = policy.step(np.zeros(card.proprio_input_shape, dtype=np.float32), depth, True)
    assert out.action.shape == (12,) and np.all(np.isfinite(out.action))
    assert set(out.estimates) >= {"v_hat", "foot_clearance", "height_map", "next_obs", "z"}


def test_a_student_from_scratch_learns_the_teacher_and_resumes(tmp_path: Path):
    cfg = tiny_pie_config(3, init_actor=False)
    first = run_stage(cfg, tmp_path, progress=False)
    again = run_stage(replace(cfg, total_steps=ENVS * STEPS * 6), tmp_path, resume=tmp_path, progress=False)
    h = again.result.history
    assert first.result.iterations == 3 and again.result.iterations == 6
    assert h.env_steps == [ENVS * STEPS * i for i in range(1, 7)]
    assert h.action_loss[0] > 0 and np.mean(h.action_loss[-2:]) < np.mean(h.action_loss[:2])
    # the curriculum's mean level, one per iteration through the resume, in the log line and on the curves
    assert len(h.terrain_level) == 6 and all(0 <= v <= cfg.env.terrain.max_level for v in h.terrain_level)
    logged = [line for line in (tmp_path / LOG).read_text().splitlines() if line[9:].startswith("it ")]
    assert len(logged) == 6 and all(f" level {v:.2f} " in line for v, line in zip(h.terrain_level, logged))
    # the weights' moving average goes on across the resume: one update per iteration, six in all
    ckpt = torch.load(tmp_path / CHECKPOINT, weights_only=False)
    assert int(ckpt["average_state_dict"]["n_averaged"]) == 6


def test_a_resumed_student_goes_on_at_its_curriculum_levels(tmp_path: Path):
    """The checkpoint keeps each robot's terrain level; a resume puts the robots back on them (clipped to a lowered
    ``max_level``), each on a patch drawn at its level."""
    cfg = tiny_pie_config(1)
    cfg = replace(cfg, env=replace(cfg.env, terrain=replace(cfg.env.terrain, max_level=9, stairs_p=1.0)))
    run_stage(cfg, tmp_path, progress=False)
    ckpt = torch.load(tmp_path / CHECKPOINT, weights_only=False)
    ckpt["levels"] = np.array([0, 3, 6, 9])
    torch.save(ckpt, tmp_path / CHECKPOINT)
    card = card_from_dict(student_card_dict(config_from_dict(load_checkpoint(teacher_path(cfg.dagger))["config"])))
    teacher, _ = load_teacher(teacher_path(cfg.dagger))
    for max_level, expected in ((9, [0, 3, 6, 9]), (5, [0, 3, 5, 5])):
        resumed = replace(cfg, total_steps=cfg.total_steps * 2,
                          env=replace(cfg.env, terrain=replace(cfg.env.terrain, max_level=max_level)))  # fmt: skip
        _, trainer = train_student(resumed, card, load_profile(), teacher, tmp_path / str(max_level), resume=tmp_path,
                                   progress=False)  # fmt: skip
        env = trainer.env
        # one iteration ran: a robot's level moves at most one from where the resume put it
        assert np.all(np.abs(env.levels - np.array(expected)) <= 1) and env.levels.max() <= max_level
        for level, tops in zip(env.levels, env._tops):  # each robot's patch is a staircase of its own level
            top = max(STAIR_RINGS) * level * resumed.env.terrain.stair_rise_per_level if level > 0 else FLAT_SINK
            assert tops.max() == pytest.approx(top)
        saved = torch.load(tmp_path / str(max_level) / CHECKPOINT, weights_only=False)
        assert saved["levels"].tolist() == env.levels.tolist()
        env.close()


def test_the_export_is_the_moving_average_of_the_weights(tmp_path: Path):
    """The student exported is the exponential moving average of its weights over the iterations: with decay 0.5,
    weights A then B export as (A + B) / 2; without an average, the last weights."""
    cfg = tiny_pie_config(1)
    teacher, _ = load_teacher(teacher_path(cfg.dagger))
    card = card_from_dict(student_card_dict(config_from_dict(load_checkpoint(teacher_path(cfg.dagger))["config"])))
    for decay in (0.5, 0.0):
        tr = DaggerTrainer(replace(cfg, dagger=replace(cfg.dagger, weight_average=decay)), card, load_profile(),
                           teacher)  # fmt: skip
        try:
            a = {k: v.clone() for k, v in tr.model.state_dict().items()}
            tr.average_weights()
            with torch.no_grad():
                for p in tr.model.parameters():
                    p.add_(1.0)
            tr.average_weights()
            out = tr.export_state_dict()
            for k, v in tr.model.state_dict().items():
                expected = (a[k] + v) / 2 if decay and v.is_floating_point() else v
                torch.testing.assert_close(out[k], expected)
        finally:
            tr.env.close()


def test_the_flat_teacher_labels_all_but_the_staircases(tmp_path: Path):
    """With a flat teacher, robots on staircases get the teacher's action, the others (flat or rough boxes at any
    level) the flat teacher's."""
    cfg = tiny_pie_config(1)
    teacher, _ = load_teacher(teacher_path(cfg.dagger))
    flat = load_flat_teacher(BLIND_CHECKPOINT)
    with torch.no_grad():  # a flat teacher that differs from the teacher everywhere
        for p in flat.parameters():
            p.add_(0.05)
    card = card_from_dict(student_card_dict(config_from_dict(load_checkpoint(teacher_path(cfg.dagger))["config"])))
    tr = DaggerTrainer(cfg, card, load_profile(), teacher, flat_teacher=flat)
    try:
        tr.env.levels[:] = [0, 8, 1, 2]
        tr.env._stairs[:] = [False, False, True, True]
        obs = tr.env.get_observations()["policy"]
        with torch.no_grad():
            got, want_teacher, want_flat = tr.label(obs), teacher(obs), flat(obs[:, :45])
        torch.testing.assert_close(got[:2], want_flat[:2])  # flat, rough boxes at level 8
        torch.testing.assert_close(got[2:], want_teacher[2:])  # staircases
        assert not torch.allclose(want_flat, want_teacher)
    finally:
        tr.env.close()


def test_flat_teacher_must_be_a_blind_walker_and_is_for_train_pie():
    with pytest.raises(UserError, match="a privileged checkpoint"):
        load_flat_teacher(TEACHER_CHECKPOINT)
    with pytest.raises(UserError, match="--flat-teacher is for train pie"):
        resolve_config("blind", None, None, None, None, flat_teacher=Path(BLIND_CHECKPOINT))
    cfg = resolve_config("pie", None, None, None, None, flat_teacher=Path(BLIND_CHECKPOINT))
    assert cfg.dagger.flat_teacher == BLIND_CHECKPOINT


def test_step_share_sets_the_terrain_of_a_new_or_resumed_run_and_is_refused_for_the_blind_walker():
    with pytest.raises(UserError, match="--step-share is for train teacher and train pie"):
        resolve_config("blind", None, None, None, None, step_share=0.5)
    assert resolve_config("pie", None, None, None, None).env.terrain.step_share == 0.0
    assert resolve_config("teacher", None, None, None, None, step_share=0.3).env.terrain.step_share == 0.3
    resumed = resolve_config("teacher", None, None, None, Path(TEACHER_CHECKPOINT), step_share=0.5)
    assert resumed.env.terrain.step_share == 0.5 and resumed.stage == "teacher"


def test_max_level_caps_the_curriculum_of_a_new_or_resumed_run():
    assert resolve_config("blind", None, None, None, None, max_level=2).env.terrain.max_level == 2
    resumed = resolve_config("pie", None, None, None, Path("policies/checkpoints/pie_sim.pt"), max_level=7)
    assert resumed.env.terrain.max_level == 7 and resumed.stage == "pie"
    new = resolve_config("pie", None, None, None, None, teacher=Path(TEACHER_CHECKPOINT))
    teacher = config_from_dict(load_checkpoint(Path(TEACHER_CHECKPOINT))["config"])
    assert new.env.terrain.max_level == teacher.env.terrain.max_level  # the teacher's own


def test_depth_rendered_on_threads_is_the_serial_rendering():
    """The student's frames render on the environment's thread count; each robot's renderer draws its own errors,
    so two threads give the very frames of one, robot by robot, step by step."""
    from pie_deploy.train.student.perception import StudentView

    cfg = tiny_pie_config(1)
    card = card_from_dict(student_card_dict(config_from_dict(load_checkpoint(teacher_path(cfg.dagger))["config"])))
    runs = []
    for threads in (1, 2):
        env_cfg = replace(cfg.env, threads=threads, num_envs=6)
        tr = DaggerTrainer(replace(cfg, env=env_cfg), card, load_profile(), load_teacher(teacher_path(cfg.dagger))[0])
        view = StudentView(tr.env, card)
        assert (view.batch._pool is None) == (threads == 1)
        view.reset(np.arange(6))
        depths, frames = [], 0
        obs = tr.env.get_observations()["policy"]
        for _ in range(12):  # 0.24 s: every robot renders at the start and again after the card's period
            view.observe(obs[:, :45].numpy())
            depths.append(view.depth.copy())
            frames += sum(f is not None for f in view.frames)
            obs = tr.env.step(torch.zeros(6, 12))[0]["policy"]
        tr.env.close()
        runs.append((np.stack(depths), frames))
    assert runs[0][1] == runs[1][1] >= 12
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert len({robot.tobytes() for robot in runs[0][0][-1]}) > 1  # robots see different frames: no mix-up hides


def test_the_students_depth_input_is_what_each_robots_stack_presents_through_resets():
    """`StudentView.observe` copies a robot's stack only when it moved (`DepthInput.changed`): its `depth` is still
    every robot's presented stack at every step, reset robots included (their stack zeroed, then their first
    frame in every slot)."""
    from pie_deploy.train.student.perception import StudentView

    cfg = tiny_pie_config(1)
    card = card_from_dict(student_card_dict(config_from_dict(load_checkpoint(teacher_path(cfg.dagger))["config"])))
    tr = DaggerTrainer(replace(cfg, env=replace(cfg.env, num_envs=4)), card, load_profile(),
                       load_teacher(teacher_path(cfg.dagger))[0])  # fmt: skip
    try:
        view = StudentView(tr.env, card)
        obs = tr.env.get_observations()["policy"]
        moved = 0
        for step in range(20):
            view.observe(obs[:, :45].numpy())
            now = tr.env.episode_time_s
            for i, stack in enumerate(view.stacks):
                np.testing.assert_array_equal(view.depth[i], stack.update(None, float(now[i])).array[0])
            moved += int(view.changed.sum())
            obs = tr.env.step(torch.zeros(4, 12))[0]["policy"]
            if step == 7:  # an episode start for two robots mid-way (not aligned to their frames)
                view.reset(np.array([1, 3]))
        assert 4 < moved < 4 * 20  # frames came, and not every step
    finally:
        tr.env.close()


def test_the_students_frames_are_the_trials_mujoco_cast_frames(monkeypatch):
    """The student's renderers cast with the compiled grid caster, its frames started before the step's labels and
    taken after them (`StudentView.start_frames`): its depth inputs, RealSense errors on half the cameras, are those
    of renderers casting with ``mj_multiRay`` as the trials do, step by step, bit for bit."""
    from hal.sim import camera
    from pie_deploy.train.student import perception
    from pie_deploy.train.student.perception import StudentView

    cfg = tiny_pie_config(1)
    card = card_from_dict(student_card_dict(config_from_dict(load_checkpoint(teacher_path(cfg.dagger))["config"])))
    errors = camera.CameraErrors(realsense=1.0)
    runs = []
    for grid in (True, False):
        if not grid:
            monkeypatch.setattr(perception, "DepthRenderer",
                                lambda *a, **k: camera.DepthRenderer(*a, **{**k, "grid_caster": False}))  # fmt: skip
        env_cfg = replace(cfg.env, threads=2, num_envs=6)
        tr = DaggerTrainer(replace(cfg, env=env_cfg), card, load_profile(), load_teacher(teacher_path(cfg.dagger))[0])
        view = StudentView(tr.env, card, errors=errors, errors_share=0.5)
        view.reset(np.arange(6))
        depths = []
        obs = tr.env.get_observations()["policy"]
        for _ in range(12):
            view.start_frames()
            view.observe(obs[:, :45].numpy())
            depths.append(view.depth.copy())
            obs = tr.env.step(torch.zeros(6, 12))[0]["policy"]
        assert all((r._grid is not None) == grid for r in view._renderers)
        tr.env.close()
        runs.append(np.stack(depths))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert len({robot.tobytes() for robot in runs[0][-1]}) > 1


def test_the_student_may_see_depth_as_a_realsense_gives_it():
    """DaggerConfig.realsense puts the D435's errors on every robot's frames (the invalid band along the left edge,
    where the right imager does not look, is the plainest sign); 0 keeps the ideal camera."""
    cfg = tiny_pie_config(1)
    card = card_from_dict(student_card_dict(config_from_dict(load_checkpoint(teacher_path(cfg.dagger))["config"])))
    teacher = load_teacher(teacher_path(cfg.dagger))[0]
    firsts = {}
    for realsense in (0.0, 1.0):
        run = replace(cfg, env=replace(cfg.env, num_envs=3), dagger=replace(cfg.dagger, realsense=realsense))
        tr = DaggerTrainer(run, card, load_profile(), teacher)
        tr.view.observe(tr.env.get_observations()["policy"][:, :45].numpy())
        firsts[realsense] = [f.depth for f in tr.view.frames if f is not None]
        tr.env.close()
    assert len(firsts[0.0]) == len(firsts[1.0]) == 3
    assert all((d[:, 0] > 0).any() for d in firsts[0.0])  # the ideal camera sees the ground at the left edge
    assert all((d[:, 0] == 0).all() for d in firsts[1.0])
    assert all((d > 0).sum() > 1000 for d in firsts[1.0])


def test_a_share_of_the_students_cameras_has_the_realsense_errors_the_rest_the_ideal_camera():
    """DaggerConfig.realsense_share: each robot's camera for a new patch has the D435's errors with that chance (the
    frame shows it: the left-edge band is invalid exactly where the camera has them), drawn apart from the
    environment's random stream (the robots' patches are the same whatever the share)."""
    cfg = tiny_pie_config(1)
    card = card_from_dict(student_card_dict(config_from_dict(load_checkpoint(teacher_path(cfg.dagger))["config"])))
    teacher = load_teacher(teacher_path(cfg.dagger))[0]
    drawn, patches = {}, {}
    for share in (1.0, 0.5):
        run = replace(cfg, env=replace(cfg.env, num_envs=12),
                      dagger=replace(cfg.dagger, realsense=1.0, realsense_share=share))  # fmt: skip
        tr = DaggerTrainer(run, card, load_profile(), teacher)
        tr.view.observe(tr.env.get_observations()["policy"][:, :45].numpy())
        frames = tr.view.frames
        assert all(f is not None for f in frames)
        invalid_edge = np.array([(f.depth[:, 0] == 0).all() for f in frames])
        np.testing.assert_array_equal(invalid_edge, tr.view.with_errors)
        drawn[share] = tr.view.with_errors.copy()
        patches[share] = [t.boxes for t in tr.env.terrains]
        tr.env.close()
    assert drawn[1.0].all() and 0 < drawn[0.5].sum() < 12
    assert patches[1.0] == patches[0.5]


def test_the_realsense_share_is_for_a_student_with_that_camera():
    mixed = resolve_config("pie", None, None, None, None, realsense=1.0, realsense_share=0.5)
    assert mixed.dagger.realsense_share == 0.5
    assert resolve_config("pie", None, None, None, None, realsense=1.0).dagger.realsense_share == 1.0
    for stage, realsense in (("pie", None), ("teacher", None)):
        with pytest.raises(UserError, match="--realsense-share is for train pie with the RealSense camera"):
            resolve_config(stage, None, None, None, None, realsense=realsense, realsense_share=0.5)


def test_the_students_updates_may_back_propagate_through_a_whole_rollout(tmp_path: Path):
    """--seq-len up to the rollout's length (the longest memory the GRU can learn), --batch-seqs, new or resumed:
    the update then runs every sequence from the rollout's first step."""
    cfg = resolve_config("pie", None, None, None, None, seq_len=50, batch_seqs=8)
    assert (cfg.dagger.seq_len, cfg.dagger.batch_seqs) == (50, 8)
    for stage, kwargs, match in (("pie", {"seq_len": 51}, "--seq-len 51: must be 2 to the rollout's 50"),
                                 ("pie", {"seq_len": 1}, "--seq-len 1"),
                                 ("teacher", {"seq_len": 10}, "--seq-len is for train pie"),
                                 ("blind", {"batch_seqs": 4}, "--batch-seqs is for train pie")):  # fmt: skip
        with pytest.raises(UserError, match=match):
            resolve_config(stage, None, None, None, None, **kwargs)
    tiny = tiny_pie_config(2)
    whole = replace(tiny, dagger=replace(tiny.dagger, seq_len=STEPS, batch_seqs=3))
    report = run_stage(whole, tmp_path, progress=False)
    assert report.result.iterations == 2 and all(np.isfinite(report.result.history.action_loss))
    resumed = resolve_config("pie", ENVS * STEPS * 3, None, None, tmp_path, seq_len=STEPS // 2)
    assert resumed.dagger.seq_len == STEPS // 2 and resumed.dagger.batch_seqs == 3
    more = resolve_config("pie", ENVS * STEPS * 3, None, None, tmp_path, updates_per_iter=8)
    assert more.dagger.updates_per_iter == 8 and resumed.dagger.updates_per_iter == tiny.dagger.updates_per_iter
    with pytest.raises(UserError, match="--updates-per-iter is for train pie"):
        resolve_config("teacher", None, None, None, None, updates_per_iter=8)
    weighted = resolve_config("pie", ENVS * STEPS * 3, None, None, tmp_path, height_map_weight=1.0)
    assert weighted.dagger.w_height_map == 1.0 and resumed.dagger.w_height_map == tiny.dagger.w_height_map
    with pytest.raises(UserError, match="--height-map-weight is for train pie"):
        resolve_config("teacher", None, None, None, None, height_map_weight=1.0)
    # A resume at a lower rate: the optimiser's moments go on, at the new rate (not the checkpoint's own).
    slower = resolve_config("pie", ENVS * STEPS * 3, None, None, tmp_path, learning_rate=1e-4)
    assert slower.dagger.learning_rate == 1e-4 and resumed.dagger.learning_rate == tiny.dagger.learning_rate != 1e-4
    report = run_stage(slower, tmp_path, resume=tmp_path, progress=False)
    ckpt = load_checkpoint(tmp_path / "checkpoint.pt")
    assert report.result.iterations == 3 and ckpt["iteration"] == 3
    assert [g["lr"] for g in ckpt["optimizer_state_dict"]["param_groups"]] == [1e-4]
    assert config_from_dict(ckpt["config"]).dagger.learning_rate == 1e-4
    with pytest.raises(UserError, match="--learning-rate is for train pie"):
        resolve_config("teacher", None, None, None, None, learning_rate=1e-4)


def test_focused_sequences_are_centred_on_steps_near_an_obstacle_the_rest_uniform(tmp_path: Path):
    """DaggerConfig.focus: that share of each update's sequences is drawn around a step a robot was near its
    track's obstacle (its start clipped into the rollout), the rest as before; --focus sets it, new or resumed."""
    cfg = tiny_pie_config(1)
    card = card_from_dict(student_card_dict(config_from_dict(load_checkpoint(teacher_path(cfg.dagger))["config"])))
    teacher = load_teacher(teacher_path(cfg.dagger))[0]
    run = replace(cfg, dagger=replace(cfg.dagger, focus=0.5, seq_len=10, batch_seqs=8))
    tr = DaggerTrainer(run, card, load_profile(), teacher)
    tr.env.close()
    t_len = STEPS  # the sampler reads a rollout's step count and `near` only
    near = np.zeros((t_len, ENVS), dtype=bool)
    near[2, 1] = near[27, 3] = True  # near the rollout's start and end: the sequence is clipped into it
    r = SimpleNamespace(history=np.zeros((t_len, ENVS, 1, 1)), near=near)
    tr.buffer.extend([r])
    drawn = [tr._sequence(focused=True) for _ in range(40)]
    assert {(t0, i) for _, t0, i in drawn} == {(0, 1), (t_len - 10, 3)}
    uniform = {(t0, i) for _, t0, i in (tr._sequence(focused=False) for _ in range(200))}
    assert len(uniform) > 20 and all(0 <= t0 <= t_len - 10 for t0, _ in uniform)
    r.near[:] = False  # no step near an obstacle: uniform
    assert len({(t0, i) for _, t0, i in (tr._sequence(focused=True) for _ in range(200))}) > 20
    assert resolve_config("pie", None, None, None, None, focus=0.25).dagger.focus == 0.25
    assert resolve_config("pie", None, None, None, None).dagger.focus == 0.0
    with pytest.raises(UserError, match="--focus is for train pie"):
        resolve_config("teacher", None, None, None, None, focus=0.5)
    report = run_stage(run, tmp_path, progress=False)  # a whole iteration with it: the flag reaches the sampler
    assert report.result.iterations == 1 and np.isfinite(report.result.history.action_loss).all()
    assert load_checkpoint(tmp_path / CHECKPOINT)["config"]["dagger"]["focus"] == 0.5


def test_the_ablation_without_the_successor_state_estimate_trains_no_next_obs_head(tmp_path: Path):
    cfg = resolve_config("pie", None, None, None, None, no_next_obs=True)
    assert cfg.dagger.w_next_obs == 0.0 and resolve_config("pie", None, None, None, None).dagger.w_next_obs > 0
    for stage, resume in (("teacher", None), ("pie", tmp_path)):
        with pytest.raises(UserError, match="--no-next-obs"):
            resolve_config(stage, None, None, None, resume, no_next_obs=True)
    tiny = tiny_pie_config(1)
    report = run_stage(replace(tiny, dagger=replace(tiny.dagger, w_next_obs=0.0)), tmp_path, progress=False)
    assert report.card is not None and report.card.name == "pie-sim-no-next-obs"
    assert "w/o o_hat_{t+1}" in report.card.description
    teacher_cfg = config_from_dict(load_checkpoint(teacher_path(tiny.dagger))["config"])
    assert student_card_dict(teacher_cfg)["name"] == "pie-sim"


def test_the_batched_update_losses_are_the_model_stepped_through_each_sequence():
    """`DaggerTrainer.losses` runs everything but the GRU's recurrence over all steps at once: the losses and their
    gradients are those of stepping the deployed `PieModel.estimate` through each sequence (episode starts zero the
    state, next_obs counts only where the episode went on, per step). A student from scratch: an actor started as
    the teacher matches its labels exactly, and the action term would test nothing."""
    cfg = tiny_pie_config(1, init_actor=False)
    card = card_from_dict(student_card_dict(config_from_dict(load_checkpoint(teacher_path(cfg.dagger))["config"])))
    tr = DaggerTrainer(cfg, card, load_profile(), load_teacher(teacher_path(cfg.dagger))[0])
    r = tr.rollout(beta=0.5)
    tr.env.close()
    rng = np.random.default_rng(3)
    r.h_in[:] = rng.normal(0.0, 0.5, r.h_in.shape).astype(np.float32)  # a state to carry, and to zero at starts
    r.start[rng.random(r.start.shape) < 0.1] = True
    r.next_valid[rng.random(r.next_valid.shape) < 0.2] = False
    r.next_valid[:, 0] = False  # a robot whose whole sequence has no valid successor counts zero, not NaN
    length = tr.d.seq_len
    batch = [(r, 0, 0), (r, 3, 1), (r, STEPS - length, 2), (r, 7, 3), (r, 5, 0)]
    model = tr.model

    def stepped() -> dict[str, torch.Tensor]:
        sums: dict[str, torch.Tensor] = {}
        h = torch.from_numpy(np.stack([x.h_in[t0, i] for x, t0, i in batch]))[None]
        for s in range(length):
            rows = [(x, t0 + s, i) for x, t0, i in batch]
            hist = torch.from_numpy(np.stack([x.history[t, i] for x, t, i in rows]))
            depth = torch.from_numpy(np.stack([x.frames[x.frame_index[t, i]] for x, t, i in rows]))
            starts = torch.tensor([bool(x.start[t, i]) for x, t, i in rows])
            h = torch.where(starts[None, :, None], torch.zeros_like(h), h)
            est = model.estimate(hist, model.visual_tokens(depth), h)
            h = est["h_out"]
            action = model.act(hist[:, -1], est)
            label = torch.from_numpy(np.stack([x.action[t, i] for x, t, i in rows]))
            terms = {"action": ((action - label) ** 2).mean()}
            for k in ("v_hat", "foot_clearance", "height_map"):
                truth = torch.from_numpy(np.stack([x.targets[k][t, i] for x, t, i in rows]))
                terms[k] = ((est[k] - truth) ** 2).mean()
            valid = torch.tensor([float(x.next_valid[t, i]) for x, t, i in rows])
            err = ((est["next_obs"] - torch.from_numpy(np.stack([x.next_obs[t, i] for x, t, i in rows]))) ** 2).mean(1)
            terms["next_obs"] = (err * valid).sum() / valid.sum().clamp(min=1.0)
            mu, logvar = est["z"], est["z_logvar"]
            terms["kl"] = (0.5 * (mu**2 + logvar.exp() - 1.0 - logvar).sum(1)).mean()
            for k, v in terms.items():
                sums[k] = sums[k] + v if k in sums else v
        return {k: v / length for k, v in sums.items()}

    def with_grads(losses: dict[str, torch.Tensor]) -> tuple[dict[str, float], list[torch.Tensor]]:
        model.zero_grad()
        sum(losses.values()).backward()
        return {k: float(v.detach()) for k, v in losses.items()}, [p.grad.clone() for p in model.parameters()]

    batched, grads = with_grads(tr.losses(batch))
    reference, ref_grads = with_grads(stepped())
    assert set(batched) == set(reference) and all(v > 0 for v in reference.values()), reference
    for k, v in reference.items():
        assert batched[k] == pytest.approx(v, rel=1e-5), k
    for g, ref in zip(grads, ref_grads, strict=True):
        torch.testing.assert_close(g, ref, rtol=1e-4, atol=1e-6)


def test_the_update_runs_on_its_own_thread_count_and_gives_the_rollout_back_its_one(monkeypatch):
    """torch's threads are `UPDATE_THREADS` inside the update (the environment idles then) and the rollout's count
    after it, also when the update raises."""
    import pie_deploy.train.student.dagger as dagger_module
    from pie_deploy.train.trainer import UPDATE_THREADS, torch_threads

    assert 1 <= UPDATE_THREADS <= 2
    before = torch.get_num_threads()
    seen: list[int] = []
    cfg = tiny_pie_config(1)
    card = card_from_dict(student_card_dict(config_from_dict(load_checkpoint(teacher_path(cfg.dagger))["config"])))
    tr = DaggerTrainer(cfg, card, load_profile(), load_teacher(teacher_path(cfg.dagger))[0])
    tr.buffer.append(tr.rollout(beta=1.0))
    tr.env.close()
    losses = tr.losses
    monkeypatch.setattr(dagger_module, "UPDATE_THREADS", 2)
    monkeypatch.setattr(tr, "losses", lambda batch: seen.append(torch.get_num_threads()) or losses(batch))
    tr.update()
    assert seen == [2] * tr.d.updates_per_iter and torch.get_num_threads() == before
    with pytest.raises(RuntimeError, match="boom"), torch_threads(2):
        assert torch.get_num_threads() == 2
        raise RuntimeError("boom")
    assert torch.get_num_threads() == before
