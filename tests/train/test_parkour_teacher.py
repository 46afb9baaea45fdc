"""The parkour teacher's recipe: the reward terms the parkour lineage added (progress along the track, feet on edges,
swing clearance), the weights robots on an obstacle take instead of a walker's, a per-kind curriculum, the
heading command turned into a yaw rate, the deployment's attitude cutoff and a gap's pit as falls; and a CI smoke
run of ``train teacher --recipe parkour`` with its resume (well under 60 s)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("rsl_rl")

from hal.geometry import rpy_to_quat
from pie_deploy.config.profile import load_profile
from pie_deploy.errors import UserError
from pie_deploy.policy.card import card_from_dict
from pie_deploy.train.config import TERM_NAMES, RewardScales, TerrainConfig, config_from_dict
from pie_deploy.train.envs import rewards
from pie_deploy.train.envs.legged import LeggedEnv
from pie_deploy.train.export import blind_card_dict
from pie_deploy.train.stages import PARKOUR_ON_OBSTACLE, parkour_teacher_config, resolve_config, run_stage
from pie_deploy.train.trainer import load_checkpoint


def _quantities(n: int, **fields) -> rewards.StepQuantities:
    z = np.zeros((n, 12))
    base = dict(command=np.tile([0.5, 0.0, 0.0], (n, 1)), lin_vel=np.zeros((n, 3)), ang_vel=np.zeros((n, 3)),
                gravity=np.tile([0.0, 0.0, -1.0], (n, 1)), base_height=np.full(n, 0.3), torque=z, dq=z, dq_prev=z,
                q=z, q_soft_lo=np.full(12, -1.0), q_soft_hi=np.full(12, 1.0), action=z, action_prev=z,
                first_contact=np.zeros((n, 4), dtype=bool), air_time=np.zeros((n, 4)), collisions=np.zeros(n),
                policy_dt=0.02)  # fmt: skip
    base.update(fields)
    return rewards.StepQuantities(**base)


def test_the_terms_are_the_configs_weights_in_order():
    assert tuple(rewards.TERMS) == TERM_NAMES
    assert all(hasattr(RewardScales(), name) for name in TERM_NAMES)


def test_progress_is_speed_along_the_track_capped_at_the_command():
    s = _quantities(4, track_speed=np.array([0.0, 0.25, 0.5, 2.0]))
    np.testing.assert_allclose(rewards.tracking_progress(s, RewardScales()), [0.0, 0.5, 1.0, 1.0])
    backwards = _quantities(1, track_speed=np.array([-0.5]))
    assert rewards.tracking_progress(backwards, RewardScales())[0] == pytest.approx(-1.0)
    off_track = _quantities(2)  # no track speed: nothing earned
    np.testing.assert_array_equal(rewards.tracking_progress(off_track, RewardScales()), 0.0)


def test_robots_on_an_obstacle_take_its_weights_and_the_others_keep_theirs():
    scales = RewardScales(collision=-1.0, on_obstacle=(("collision", -10.0), ("base_height", 0.0)))
    on = np.array([True, False])
    s = _quantities(2, collisions=np.array([2.0, 2.0]), base_height=np.array([0.1, 0.1]), on_obstacle=on)
    _, parts = rewards.compute(s, scales)
    np.testing.assert_allclose(parts["collision"], [-10.0 * 2 * 0.02, -1.0 * 2 * 0.02])
    np.testing.assert_allclose(parts["base_height"], [0.0, -10.0 * 0.2**2 * 0.02])
    # without robots on an obstacle the sum is the walker's, term for term
    plain = _quantities(2, collisions=np.array([2.0, 2.0]), base_height=np.array([0.1, 0.1]))
    total_with, _ = rewards.compute(plain, scales)
    total_without, _ = rewards.compute(plain, RewardScales(collision=-1.0))
    np.testing.assert_array_equal(total_with, total_without)


@pytest.mark.parametrize("bad", [(("no_such_term", 1.0),), (("collision", float("nan")),),
                                 (("collision", float("inf")),)])  # fmt: skip
def test_an_unknown_term_or_a_non_finite_weight_is_refused(bad):
    with pytest.raises(ValueError, match="on_obstacle"):
        RewardScales(on_obstacle=bad)


@pytest.mark.parametrize(("field", "value"), [("heading_gain", -1.0), ("heading_gain", math.nan),
                                              ("pit_fall_z", 0.5), ("pit_fall_z", -2.0), ("revisit_p", -0.1),
                                              ("revisit_p", 1.5), ("revisit_p", math.nan), ("size_jitter", -0.1),
                                              ("size_jitter", 2.0), ("track_chain", (0, 1)),
                                              ("track_chain", (1, 5)), ("track_chain", (3, 2)),
                                              ("track_torso", "graze"), ("track_torso", "")])  # fmt: skip
def test_terrain_fields_of_the_recipe_are_range_checked(field, value):
    with pytest.raises(ValueError, match=field):
        TerrainConfig(**{field: value})


def _env(n: int, seed: int = 5, level: int | None = None, **terrain) -> LeggedEnv:
    """``n`` robots in the recipe's environment (``terrain`` fields replaced), all at ``level`` when given."""
    cfg = parkour_teacher_config(load_profile())
    env_cfg = replace(cfg.env, num_envs=n, threads=1, terrain=replace(cfg.env.terrain, **terrain))
    env = LeggedEnv(card_from_dict(blind_card_dict(env_cfg, cfg.ppo.actor_hidden)), load_profile(), env_cfg, seed)
    if level is not None:
        env.set_levels(np.full(n, level))
    return env


def test_each_robot_keeps_its_kind_and_climbs_its_own_levels():
    env = _env(8, track_p=1.0, initial_max_level=3)
    try:
        env.set_levels(np.array([1, 2, 3, 4, 5, 6, 7, 8]))
        kinds = env.cfg.terrain.track_kinds
        for i, t in enumerate(env.terrains):
            assert t.segments[0].kind == kinds[i % len(kinds)]
            assert t.segments[0].level == env.levels[i]
        assert env.column_levels() == {"step": 3.0, "gap": 4.0, "stairs": 5.0, "hurdle": 6.0}
    finally:
        env.close()


def test_the_heading_command_steers_towards_the_track_in_the_yaw_rate():
    env = _env(4, level=2, track_p=1.0)
    try:
        assert env._track.all()
        yaws = np.array([0.3, -0.3, 0.0, 2.0])
        env.state[:, 4:8] = rpy_to_quat(np.stack([np.zeros(4), np.zeros(4), yaws], axis=-1))
        env._obs = env._observe()
        lo, hi = env.cfg.commands.wz
        np.testing.assert_allclose(env.commands[:, 2], np.clip(-env.cfg.terrain.heading_gain * yaws, lo, hi))
        assert env.commands[0, 2] < 0 < env.commands[1, 2] and env.commands[3, 2] == lo
        # the policy sees it: o_t's command term carries the steered yaw rate
        assert not np.allclose(env._obs["policy"][:, :45].numpy()[0], env._obs["policy"][:, :45].numpy()[2])
    finally:
        env.close()


def test_the_attitude_cutoff_and_a_gaps_pit_end_an_episode_as_a_fall():
    cfg = parkour_teacher_config(load_profile())
    assert cfg.env.attitude_limits_deg == (load_profile().safety.max_roll_deg, load_profile().safety.max_pitch_deg)
    env = _env(3, level=2, track_p=1.0)
    try:
        import torch

        pitch = math.radians(cfg.env.attitude_limits_deg[1] + 5)
        env.state[0, 4:8] = rpy_to_quat(np.array([0.0, pitch, 0.0]))
        env.state[1, 3] = cfg.env.terrain.pit_fall_z - 0.2  # base below the pit line
        falls_before = env._stats.falls
        _, _, done, extras = env.step(torch.zeros(3, 12))
        assert done[0] and done[1] and not extras["time_outs"][0] and not extras["time_outs"][1]
        assert env._stats.falls - falls_before >= 2
    finally:
        env.close()


def test_a_foot_on_an_edge_and_a_low_swinging_foot_are_counted():
    env = _env(2, level=4, track_p=1.0)
    try:
        env._kin = env._kinematic_state()
        feet = env.feet_world()
        edges = env._edges[0][np.isfinite(env._edges[0])]
        # move robot 0 along x so that its first foot sits 1 cm from the obstacle's first edge
        shift = edges[0] - 0.01 - feet[0, 0, 0]
        env.state[0, 1] += shift
        k = env._kinematic_state()
        contact = np.zeros((2, 4), dtype=bool)
        contact[0, 0] = True
        env._feet_prev = None
        on_edge, _ = env._feet_quantities(contact, k)
        assert on_edge[0] == 1.0 and on_edge[1] == 0.0
        # all feet swinging fast and at the stand height's few cm: a deficit; in contact: none
        env._feet_prev = env.feet_world(k) - np.array([0.02, 0.0, 0.0])  # 1 m/s along x
        _, deficit = env._feet_quantities(np.zeros((2, 4), dtype=bool), k)
        assert np.all(deficit > 0)
        _, none = env._feet_quantities(np.ones((2, 4), dtype=bool), k)
        np.testing.assert_array_equal(none, 0.0)
    finally:
        env.close()


def test_the_recipe_round_trips_through_a_checkpoints_config():
    cfg = parkour_teacher_config(load_profile())
    assert config_from_dict(cfg.to_dict()) == cfg
    assert dict(cfg.env.rewards.on_obstacle) == dict(PARKOUR_ON_OBSTACLE)
    t = cfg.env.terrain
    assert t.track_columns and t.max_level == 10 and t.heading_gain > 0 and t.track_p > 0


def test_the_recipe_is_for_a_new_teacher_run():
    for stage, resume, recipe in (("pie", None, "parkour"), ("teacher", None, "bogus"),
                                  ("teacher", Path("runs/x"), "parkour")):  # fmt: skip
        with pytest.raises(UserError, match="--recipe"):
            resolve_config(stage, None, None, None, resume, recipe=recipe)


def test_a_parkour_teacher_trains_and_resumes(tmp_path: Path):
    cfg = resolve_config("teacher", 4 * 24, 4, None, None, recipe="parkour")
    cfg = replace(cfg, env=replace(cfg.env, threads=1), log_every=1)
    run_stage(cfg, tmp_path, progress=False)
    first = load_checkpoint(tmp_path / "checkpoint.pt")
    assert first["iteration"] == 1 and set(first["history"]["kind_levels"]) == {"step", "gap", "stairs", "hurdle"}
    log = (tmp_path / "train.log").read_text()
    assert "tracking_progress=" in log and "feet_clearance=" in log and "hurdle=" in log
    resumed = replace(config_from_dict(first["config"]), total_steps=2 * 4 * 24)
    run_stage(resumed, tmp_path, resume=tmp_path, progress=False)
    second = load_checkpoint(tmp_path / "checkpoint.pt")
    assert second["iteration"] == 2 and len(second["history"]["kind_levels"]["gap"]) == 2


def test_kinds_make_a_specialist_and_an_unknown_kind_is_one_line():
    cfg = resolve_config("teacher", None, None, None, None, recipe="parkour", kinds=("gap",))
    assert cfg.env.terrain.track_kinds == ("gap",)
    for stage, kinds in (("teacher", ("jump",)), ("teacher", ()), ("blind", ("gap",))):
        with pytest.raises(UserError, match="--kinds"):
            resolve_config(stage, None, None, None, None, kinds=kinds)


def test_a_columns_robots_stay_at_its_lowest_level_or_above():
    env = _env(8, level=1, track_p=1.0)
    try:
        assert env.cfg.terrain.column_min_level == 1 and np.all(env.levels >= 1)
        env.set_levels(np.zeros(8, dtype=np.int64))  # asked for level 0: the column's lowest instead
        assert np.all(env.levels == 1) and env._track.all()
        fell = np.zeros(8, dtype=bool)  # every episode a fall: demoted, but not below the column's lowest
        env._kin = env._kinematic_state()
        env._curriculum(np.arange(8), fell)
        assert np.all(env.levels == 1)
    finally:
        env.close()


def test_a_column_robots_episodes_off_its_tracks_move_no_level():
    """A column robot's level is its kind's: an episode on a rough patch or ring staircase (no track: track_p 0
    here), walked far out or ended by a fall, leaves it; the same episodes on tracks move it."""
    off = _env(8, level=4, track_p=0.0)
    try:
        assert not off._track.any() and np.all(off.columns >= 0)
        off._kin = off._kinematic_state()
        off._kin["pos"][:, 0] = 100.0  # far out: a promotion on a staircase patch without columns
        timed_out = np.array([True, False] * 4)  # half walked out, half fell
        changed = off._curriculum(np.arange(8), timed_out)
        assert not changed.any() and np.all(off.levels == 4)
    finally:
        off.close()
    on = _env(8, level=4, track_p=1.0)
    try:
        on._kin = on._kinematic_state()
        on._kin["pos"][:, 0] = 100.0  # past every finish line
        on._curriculum(np.arange(8), np.array([True, False] * 4))
        assert list(on.levels) == [5, 3] * 4
    finally:
        on.close()


def test_revisits_draw_patches_below_the_robots_level_and_leave_its_level_alone():
    """With revisits every patch of a robot above its column's lowest level lies below its own level; an episode
    there, even one over the finish line, moves no level, and the next reset draws a new patch; without them every
    patch is at the robot's level."""
    env = _env(8, level=4, track_p=1.0, revisit_p=1.0)
    try:
        assert np.all(env.levels == 4)
        drawn = np.array([t.segments[0].level for t in env.terrains])
        assert np.all((drawn >= 1) & (drawn < 4)) and env._revisit.all()
        env._kin = env._kinematic_state()
        env._kin["pos"][:, 0] = 100.0  # every robot far past its finish line: a promotion on its own level
        changed = env._curriculum(np.arange(8), np.ones(8, dtype=bool))
        assert not changed.any() and np.all(env.levels == 4)
        before = list(env.terrains)
        env._reset(np.arange(8))
        assert all(a is not b for a, b in zip(before, env.terrains))  # a revisited patch is never kept
        env.set_levels(np.ones(8, dtype=np.int64))  # at the column's lowest level there is nothing below
        assert all(t.segments[0].level == 1 for t in env.terrains) and not env._revisit.any()
    finally:
        env.close()
    plain = _env(8, level=4, track_p=1.0)
    try:
        assert all(t.segments[0].level == 4 for t in plain.terrains) and not plain._revisit.any()
    finally:
        plain.close()


def test_jittered_sizes_lie_between_the_levels_and_only_with_jitter():
    from hal.sim.terrain import draw_track_patch, size_for_level

    base = parkour_teacher_config(load_profile()).env.terrain
    for kind in ("step", "hurdle", "gap", "stairs"):
        exact = {draw_track_patch(5, base, np.random.default_rng(s), 196, kind).segments[0].size for s in range(8)}
        assert exact == {size_for_level(kind, 5)}
        jittered = replace(base, size_jitter=1.0)
        sizes = [draw_track_patch(5, jittered, np.random.default_rng(s), 196, kind).segments[0].size for s in range(40)]
        low, high = size_for_level(kind, 4), size_for_level(kind, 5)
        assert all(low < x <= high for x in sizes) and max(sizes) - min(sizes) > 0.5 * (high - low)
        # level 1 has no level below: its size stays the trials'
        assert draw_track_patch(1, jittered, np.random.default_rng(0), 196, kind).segments[0].size == size_for_level(
            kind, 1)
    cfg = resolve_config("teacher", None, None, None, None, recipe="parkour", size_jitter=0.5, track_chain=3)
    assert cfg.env.terrain.size_jitter == 0.5 and cfg.env.terrain.track_chain == (1, 3)


def test_with_track_torso_penalty_a_torso_contact_on_a_track_is_penalised_and_elsewhere_ends_the_episode():
    """``track_torso``: ``end`` ends every robot whose torso touches; ``penalty`` ends only those off tracks and
    counts the contact in the track robots' collision penalty instead (the torso contact forced in the sensor data
    of every robot, at the very same state in each run)."""
    runs = {}
    for mode, touch in (("end", False), ("end", True), ("penalty", True)):
        env = _env(8, seed=3, level=3, track_p=0.5, track_torso=mode)
        try:
            track = env._track.copy()
            assert track.any() and not track.all()
            physics = env.physics
            adr = env._torso_adr

            def touching(target, physics=physics, adr=adr, touch=touch):
                data = physics(target)
                if touch:
                    data[:, :, adr] = 1.0
                return data

            env.physics = touching
            _, reward, done, extras = env.step(torch.zeros(8, 12))
            runs[(mode, touch)] = (track, done.numpy() & ~extras["time_outs"].numpy(), reward.numpy())
        finally:
            env.close()
    track, ended, calm = runs[("end", False)]
    assert not ended.any()  # standing robots: nothing ends them in one step but the forced contact
    assert runs[("end", True)][1].all()
    track_p, ended_p, reward_p = runs[("penalty", True)]
    np.testing.assert_array_equal(track_p, track)
    np.testing.assert_array_equal(ended_p, ~track)
    assert np.all(reward_p[track] < calm[track])  # the contact is paid for where it does not end the episode
    with pytest.raises(UserError, match="--track-torso"):
        resolve_config("blind", None, None, None, None, track_torso="penalty")
    cfg = resolve_config("teacher", None, None, None, None, recipe="parkour", track_torso="penalty")
    assert cfg.env.terrain.track_torso == "penalty"


def test_training_gaps_have_floors_drawn_in_the_recipes_depths_and_the_trials_keep_1_m():
    from hal.sim.terrain import PIT_DEPTH, draw_track_patch

    t = parkour_teacher_config(load_profile()).env.terrain
    rng = np.random.default_rng(0)
    depths = [-draw_track_patch(2, t, rng, 196, "gap").ground_z for _ in range(20)]
    assert min(depths) >= t.pit_depth[0] and max(depths) <= t.pit_depth[1] and np.std(depths) > 0.1
    trials = replace(t, pit_depth=(PIT_DEPTH, PIT_DEPTH))
    assert {-draw_track_patch(2, trials, rng, 196, "gap").ground_z for _ in range(5)} == {PIT_DEPTH}
    for bad in ((0.5, 0.2), (0.0, 1.0), (1.0, 20.0)):
        with pytest.raises(ValueError, match="pit_depth"):
            TerrainConfig(pit_depth=bad)


def test_init_from_starts_a_new_ppo_run_from_another_runs_weights(tmp_path: Path):
    from pie_deploy.train.config import TEACHER_CHECKPOINT

    cfg = resolve_config("teacher", None, None, None, None, recipe="parkour", init_from=Path(TEACHER_CHECKPOINT))
    assert cfg.init_from.endswith("pie_teacher.pt") and cfg.env.terrain.track_columns
    for stage, resume, source in (("pie", None, TEACHER_CHECKPOINT), ("teacher", tmp_path, TEACHER_CHECKPOINT),
                                  ("teacher", None, "policies/checkpoints/pie_sim.pt"),
                                  ("teacher", None, "no/such.pt")):  # fmt: skip
        with pytest.raises(UserError, match=r"--init-from|no checkpoint"):
            resolve_config(stage, None, None, None, resume, init_from=Path(source))


def test_a_climber_over_a_steps_face_has_not_fallen_by_height():
    """The fall by height is judged above the lowest terrain under the torso's length: a robot whose centre has
    just passed a 0.375 m step's face, 0.09 m above its top with its rear over the ground, goes on (under its
    centre alone, the rule ended every such climb of the 0.375 m step); as low with the whole torso over the step,
    or over the approach, it has fallen. The state after the physics is replaced, the same for every run."""
    env = _env(4, seed=3, level=5, track_p=1.0, track_kinds=("step",))
    try:
        assert env._track.all()
        face = env._obstacle_start.copy()
        real = env._kinematic_state

        def placed():
            k = {name: v.copy() for name, v in real().items()}
            k["pos"][:, 0] = face + np.array([0.01, 0.6, -1.0, 0.01])
            k["pos"][:, 2] = np.array([0.465, 0.455, 0.08, 0.375 + 0.30])
            k["rpy"][:, 2] = 0.0  # along the track
            return k

        env._kinematic_state = placed
        _, _, done, extras = env.step(torch.zeros(4, 12))
        fell = done.numpy() & ~extras["time_outs"].numpy()
        np.testing.assert_array_equal(fell, [False, True, True, False])
    finally:
        env.close()


def test_a_robot_beside_its_track_has_left_it_and_is_not_promoted():
    """The obstacles span the track's width and flat ground lies beyond: a robot whose centre is beyond the half
    width walks around them, and its episode ends without success (the curriculum does not promote it); one just
    inside, past the finish line, has crossed and is promoted. The base is placed after the physics, the same for
    every run."""
    env = _env(4, seed=3, level=5, track_p=1.0, track_kinds=("step",))
    try:
        assert env._track.all()
        half, finish, levels = env._half_width.copy(), env._finish.copy(), env.levels.copy()
        physics = env.physics

        def placed(target):
            data = physics(target)
            env.state[:, 1] = finish + 0.1  # past the finish line: a crossing, if it stayed on the track
            env.state[:, 2] = half * np.array([1.05, -1.05, 0.95, -0.95])
            env.state[:, 3] = 0.3
            return data

        env.physics = placed
        _, _, done, extras = env.step(torch.zeros(4, 12))
        np.testing.assert_array_equal(done.numpy(), [True] * 4)
        np.testing.assert_array_equal(extras["time_outs"].numpy(), [False, False, True, True])
        np.testing.assert_array_equal(env.levels, levels + np.array([-1, -1, 1, 1]))
    finally:
        env.close()
