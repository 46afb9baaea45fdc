"""The privileged teacher: PPO from the blind walker with the height map appended to its observation, on terrain
with staircases. It starts as the blind walker exactly (the new inputs at zero weight) and trains from there."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("rsl_rl")

from hal.sim.terrain import STAIR_RINGS, STEP_RINGS, draw_patch, patch_height
from pie_deploy.errors import UserError
from pie_deploy.policy.card import HeightMapSpec
from pie_deploy.train.config import TEACHER_CHECKPOINT, TerrainConfig
from pie_deploy.train.stages import BLIND_CHECKPOINT, checkout_path, resolve_config, run_stage
from pie_deploy.train.student.dagger import load_teacher
from pie_deploy.train.trainer import CHECKPOINT, widen_inputs


def test_staircase_patch_rises_ring_by_ring_and_comes_down():
    cfg = TerrainConfig(size=7.0, stairs_p=1.0, stair_rise_per_level=0.025)
    tops, stairs = draw_patch(4, cfg, np.random.default_rng(0))
    assert stairs
    x = np.arange(0.05, 3.5, 0.1)  # points inside tiles (edges at multiples of 0.5 m)
    h = patch_height(tops[None], np.stack([x, np.zeros_like(x)], axis=-1)[None], cfg)[0]
    expected = np.asarray(STAIR_RINGS)[np.floor(x / cfg.tile).astype(int)] * 4 * 0.025
    np.testing.assert_allclose(h, expected, atol=1e-12)
    assert h.max() == pytest.approx(0.3) and h[0] == 0.0  # a flat start, a 0.3 m landing


def test_a_step_share_turns_staircases_into_single_steps_of_the_same_rise():
    """With ``step_share`` 1 every obstacle patch is the trials' step: flat spawn, one rise of level x rise 0.5 m
    out, a 1 m top, a drop back to the plane; with 0 the random stream and the staircases are those of before."""
    cfg = TerrainConfig(size=7.0, stairs_p=1.0, stair_rise_per_level=0.025, step_share=1.0)
    tops, obstacle = draw_patch(6, cfg, np.random.default_rng(0))
    assert obstacle  # labelled and commanded like a staircase
    x = np.arange(0.05, 3.5, 0.1)
    h = patch_height(tops[None], np.stack([x, np.zeros_like(x)], axis=-1)[None], cfg)[0]
    np.testing.assert_allclose(h, np.where((x > 0.5) & (x < 1.5), 0.15, 0.0), atol=1e-12)  # step level 2: 0.15 m
    assert STEP_RINGS[1:3] == (1, 1) and sum(STEP_RINGS) == 2
    # no share: a staircase patch takes one draw of the stream, as before single steps existed
    plain = TerrainConfig(size=7.0, stairs_p=1.0)
    rng, reference = np.random.default_rng(4), np.random.default_rng(4)
    for _ in range(6):
        tops, obstacle = draw_patch(3, plain, rng)
        reference.random()
        assert obstacle and tops.max() == pytest.approx(3 * 3 * 0.025)  # a staircase, never a single step
        assert rng.random() == reference.random()
    # half: both kinds occur, every one an obstacle patch
    half = replace(cfg, step_share=0.5)
    rng = np.random.default_rng(1)
    highest = [draw_patch(4, half, rng)[0].max() for _ in range(40)]
    assert {round(v, 6) for v in highest} == {0.1, 0.3}  # single step 4 x 0.025, staircase 3 rises


def test_widen_inputs_appends_zero_columns_and_refuses_other_shapes():
    old = {"w": torch.ones(4, 3), "b": torch.ones(4)}
    like = {"w": torch.empty(4, 5), "b": torch.empty(4)}
    wide = widen_inputs(old, like)
    assert torch.equal(wide["w"][:, :3], old["w"]) and torch.all(wide["w"][:, 3:] == 0)
    with pytest.raises(ValueError):
        widen_inputs({"w": torch.ones(3, 3), "b": torch.ones(4)}, like)


def test_a_step_spread_moves_the_rise_out_by_whole_tiles():
    """With ``step_spread`` 2 a single step's rise lies 0.5, 1.0 or 1.5 m out (the trials' step comes after 1.5 m of
    walking), always one 0.15 m rise at level 6, a 1 m top and a drop; at 0 no extra draw is taken."""
    cfg = TerrainConfig(size=7.0, stairs_p=1.0, stair_rise_per_level=0.025, step_share=1.0, step_spread=2)
    x = np.arange(0.05, 3.5, 0.1)
    rises = set()
    rng = np.random.default_rng(2)
    for _ in range(30):
        tops, obstacle = draw_patch(6, cfg, rng)
        h = patch_height(tops[None], np.stack([x, np.zeros_like(x)], axis=-1)[None], cfg)[0]
        raised = x[h > 0]
        assert obstacle and np.allclose(h[h > 0], 0.15) and np.ptp(raised) == pytest.approx(0.9)  # a 1 m top
        rises.add(round(float(raised.min()) - 0.05, 6))
    assert rises == {0.5, 1.0, 1.5}
    still = replace(cfg, step_spread=0)
    rng, reference = np.random.default_rng(4), np.random.default_rng(4)
    for _ in range(6):
        draw_patch(6, still, rng)
        reference.random(), reference.random()  # the staircase draw and the share's, nothing more
        assert rng.random() == reference.random()


def test_step_spread_is_for_climbers_and_keeps_the_drop_within_the_promotion_distance():
    with pytest.raises(UserError, match="--step-spread is for train teacher and train pie"):
        resolve_config("blind", None, None, None, None, step_spread=1)
    with pytest.raises(UserError, match=r"--step-spread 3: must be 0-2, so that the step's drop \(3 m out\)"):
        resolve_config("teacher", None, None, None, None, step_spread=3)
    with pytest.raises(UserError, match=r"--step-spread -1: must be 0-2"):
        resolve_config("pie", None, None, None, None, step_spread=-1)
    resumed = resolve_config("teacher", None, None, None, Path(TEACHER_CHECKPOINT), step_share=1.0, step_spread=2)
    assert resumed.env.terrain.step_spread == 2 and resumed.stage == "teacher"
    assert resolve_config("teacher", None, None, None, None).env.terrain.step_spread == 0


def test_teacher_starts_as_the_blind_walker_and_trains(tmp_path: Path):
    cfg = resolve_config("teacher", 16 * 24 * 2, 16, None, None)
    assert cfg.env.height_map and cfg.env.terrain.stairs_p > 0 and cfg.init_from is not None
    cfg = replace(cfg, env=replace(cfg.env, threads=1), checkpoint_every_s=1e9)
    report = run_stage(cfg, tmp_path, progress=False)
    assert report.onnx is None and (tmp_path / CHECKPOINT).is_file()  # privileged: a checkpoint, never an ONNX
    teacher, teacher_cfg = load_teacher(tmp_path / CHECKPOINT)
    blind, _ = load_teacher(checkout_path(BLIND_CHECKPOINT))
    assert teacher_cfg.stage == "teacher" and report.result.iterations == 2
    obs = torch.randn(64, 45)
    heights = torch.zeros(64, HeightMapSpec().size)
    # two PPO iterations moved it only a little from the blind walker it started as
    gap = (teacher(torch.cat([obs, heights], 1)) - blind(obs)).abs().mean()
    assert 0 < gap < 0.2


def test_staircase_robots_climb_straight_and_move_by_distance():
    from pie_deploy.config.profile import load_profile
    from pie_deploy.policy.card import card_from_dict
    from pie_deploy.train.envs.legged import LeggedEnv
    from pie_deploy.train.export import blind_card_dict

    cfg = resolve_config("teacher", None, 8, None, None)
    terrain = replace(cfg.env.terrain, stairs_p=1.0, initial_max_level=3)
    env_cfg = replace(cfg.env, threads=1, terrain=terrain)
    env = LeggedEnv(card_from_dict(blind_card_dict(env_cfg, cfg.ppo.actor_hidden)), load_profile(), env_cfg, seed=4)
    try:
        stairs = env._stairs
        assert stairs.any() and np.array_equal(stairs, env.levels > 0)  # every raised patch is a staircase here
        assert np.all(env.commands[stairs, 0] >= terrain.stairs_min_vx) and np.all(env.commands[stairs, 1:] == 0)
        ids = np.flatnonzero(stairs)
        env._kin["pos"][ids, :2] = [terrain.stairs_promote_m + 0.1, 0.0]  # walked over the landing
        before = env.levels[ids].copy()
        env._curriculum(ids, np.ones(len(ids), dtype=bool))
        assert np.all(env.levels[ids] == np.minimum(before + 1, terrain.max_level))
        env._kin["pos"][ids, :2] = 0.0  # timed out where it started: stood still
        before = env.levels[ids].copy()
        env._curriculum(ids, np.ones(len(ids), dtype=bool))
        assert np.all(env.levels[ids] == before - 1)
    finally:
        env.close()


def test_the_height_map_asked_again_in_the_same_state_is_the_same_and_follows_every_step_and_reset():
    """`LeggedEnv.height_map` keeps the privileged map its observation computed for the same state (a student's
    targets ask for it again): asked again it gives the same numbers in a new array, and after each step (the
    physics writes the state in place) and each reset it is the terrain under the robots' new poses."""
    from pie_deploy.config.profile import load_profile
    from pie_deploy.policy.card import card_from_dict
    from pie_deploy.train.envs.legged import LeggedEnv
    from pie_deploy.train.export import blind_card_dict

    cfg = resolve_config("teacher", None, 4, None, None)
    env_cfg = replace(cfg.env, threads=1)
    env = LeggedEnv(card_from_dict(blind_card_dict(env_cfg, cfg.ppo.actor_hidden)), load_profile(), env_cfg, seed=2)

    def fresh(spec: HeightMapSpec) -> np.ndarray:  # the map computed from the state now, no memo
        k = env.kinematics
        pts = spec.world_points(k["pos"][:, :2], k["rpy"][:, 2])
        return (spec.metres(k["pos"][:, 2], env.terrain_height(pts)) * spec.scale).astype(np.float32)

    try:
        spec = env.height_spec
        assert spec is not None
        other = replace(spec, spacing=0.2)
        for step in range(6):
            first = env.height_map(spec)
            first[:] = 99.0  # a caller's array is its own
            np.testing.assert_array_equal(env.height_map(spec), fresh(spec))
            np.testing.assert_array_equal(env.height_map(other), fresh(other))  # another grid is its own map
            np.testing.assert_array_equal(env.height_map(spec), fresh(spec))
            if step == 3:
                env._reset(np.arange(env.num_envs))  # new patches and poses, before the next observation
                np.testing.assert_array_equal(env.height_map(spec), fresh(spec))
            env.physics(env.prev_target + 0.2)  # the state moves under the same kinematics dict
            np.testing.assert_array_equal(env.height_map(spec), fresh(spec))
            env.step(torch.zeros(env.num_envs, 12) + 0.3 * step)
    finally:
        env.close()


def test_with_redraw_top_a_robot_that_solves_the_top_level_goes_to_a_random_one():
    """legged_gym's rule: promoted from ``max_level``, a robot lands on a level drawn in 0..max_level (rebuilt);
    below the top, or without ``redraw_top``, promotion is one level up and capped."""
    from pie_deploy.config.profile import load_profile
    from pie_deploy.policy.card import card_from_dict
    from pie_deploy.train.envs.legged import LeggedEnv
    from pie_deploy.train.export import blind_card_dict

    cfg = resolve_config("teacher", None, 64, None, None, max_level=5, redraw_top=True)
    assert cfg.env.terrain.redraw_top
    env_cfg = replace(cfg.env, threads=1, terrain=replace(cfg.env.terrain, stairs_p=1.0))
    env = LeggedEnv(card_from_dict(blind_card_dict(env_cfg, cfg.ppo.actor_hidden)), load_profile(), env_cfg, seed=4)
    try:
        ids = np.arange(env.num_envs)
        env._stairs[:] = True
        env._kin["pos"][:, :2] = [env_cfg.terrain.stairs_promote_m + 0.1, 0.0]  # every robot walked far enough
        env.levels[:] = np.where(ids < 32, 5, 2)
        changed = env._curriculum(ids, np.ones(len(ids), dtype=bool))
        top, below = env.levels[:32], env.levels[32:]
        assert np.all(below == 3) and np.all(changed[32:])
        assert top.min() >= 0 and top.max() <= 5 and len(set(top.tolist())) >= 4  # spread over the levels
        assert np.array_equal(changed[:32], top != 5)
        env.cfg = replace(env.cfg, terrain=replace(env.cfg.terrain, redraw_top=False))
        env.levels[:] = 5
        env._curriculum(ids, np.ones(len(ids), dtype=bool))
        assert np.all(env.levels == 5)  # the top keeps them
    finally:
        env.close()


@pytest.mark.parametrize("end_m", [None, 2.5])
def test_an_episode_on_an_obstacle_ends_as_a_success_past_end_past(end_m):
    """With ``obstacle_end_m`` a climber this far from its spawn ends its episode as a time-out and is promoted; a
    robot on flat ground there walks on, and so does every robot without it."""
    from pie_deploy.config.profile import load_profile
    from pie_deploy.policy.card import card_from_dict
    from pie_deploy.train.envs.legged import LeggedEnv
    from pie_deploy.train.export import blind_card_dict

    cfg = resolve_config("teacher", None, 8, None, None)
    if end_m is not None:
        cfg = resolve_config("teacher", None, 8, None, None, obstacle_end_m=end_m)
    terrain = replace(cfg.env.terrain, stairs_p=1.0, initial_max_level=3)
    env_cfg = replace(cfg.env, threads=1, terrain=terrain)
    env = LeggedEnv(card_from_dict(blind_card_dict(env_cfg, cfg.ppo.actor_hidden)), load_profile(), env_cfg, seed=4)
    try:
        stairs = env._stairs
        climber, flat = int(np.flatnonzero(stairs)[0]), int(np.flatnonzero(~stairs)[0])
        env._ep_len[:] = 0  # no episode near its time limit
        env.state[[climber, flat], 1] = terrain.size / 2 + 0.3  # past the patch, on the plane: 3.8 m from the spawn
        level = int(env.levels[climber])
        _, _, done, extras = env.step(torch.zeros(env.num_envs, 12))
        ended = done.numpy() & extras["time_outs"].numpy()
        if end_m is None:
            assert not done.numpy().any()
        else:
            assert ended[climber] and not done.numpy()[flat] and done.numpy().sum() == 1
            assert env.levels[climber] == min(level + 1, terrain.max_level)
    finally:
        env.close()


def test_end_past_is_for_climbers_and_at_least_the_promotion_distance():
    with pytest.raises(UserError, match="--end-past is for train teacher and train pie"):
        resolve_config("blind", None, None, None, None, obstacle_end_m=3.0)
    with pytest.raises(UserError, match=r"must be between the curriculum.s promotion distance 2\.5 m"):
        resolve_config("teacher", None, None, None, None, obstacle_end_m=2.0)
    resumed = resolve_config("teacher", None, None, None, Path(TEACHER_CHECKPOINT), obstacle_end_m=3.0)
    assert resumed.env.terrain.obstacle_end_m == 3.0
    assert resolve_config("teacher", None, None, None, None).env.terrain.obstacle_end_m is None


def test_the_cards_terrain_words_name_the_share_the_cap_and_the_end():
    from pie_deploy.train.export import terrain_text

    cfg = resolve_config("teacher", None, None, None, None, step_share=0.5, max_level=7, obstacle_end_m=2.5)
    text = terrain_text(cfg.env)
    assert "curriculum levels 0-7" in text and "up to 0.175 m" in text
    assert "a share 0.5 of them single steps" in text and "an episode on them ends 2.5 m from the spawn" in text
    assert "ends" not in terrain_text(resolve_config("teacher", None, None, None, None).env)
    spread = resolve_config("teacher", None, None, None, None, step_share=0.5, step_spread=2)
    assert "single steps (one rise, a 1 m top, one drop), the rise 0.5-1.5 m from the spawn" in terrain_text(spread.env)
    redrawn = resolve_config("teacher", None, None, None, Path(TEACHER_CHECKPOINT), max_level=7, redraw_top=True)
    assert "curriculum levels 0-7, a robot past the top one sent to a random level)" in terrain_text(redrawn.env)
    assert not resolve_config("teacher", None, None, None, None).env.terrain.redraw_top
