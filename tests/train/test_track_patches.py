"""Track patches: training on the trials' own generator with proportions drawn per patch, padded to the patch's box
count (so ``mujoco.rollout`` steps every robot's model together), looked up exactly by the environment, with the
robot facing along the track, promoted at its finish line and demoted short of its obstacle; and a CI smoke run of
the teacher's PPO on them (well under 60 s)."""

from __future__ import annotations

import itertools
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("rsl_rl")

from hal.geometry import quat_to_rpy
from hal.sim.terrain import PARKED, draw_track_patch, profile_height, track_profile
from pie_deploy.config.profile import load_profile
from pie_deploy.policy.card import card_from_dict
from pie_deploy.train.config import TerrainConfig
from pie_deploy.train.envs.legged import LeggedEnv
from pie_deploy.train.export import blind_card_dict
from pie_deploy.train.stages import resolve_config, run_stage

TRACKS = TerrainConfig(size=7.0, track_p=1.0, max_level=10)


def test_drawn_tracks_have_the_patch_box_count_and_drawn_proportions():
    rng = np.random.default_rng(0)
    n_boxes = round(TRACKS.size / TRACKS.tile) ** 2
    kinds, counts, widths = set(), set(), []
    for level in range(1, 11):
        for _ in range(8):
            t = draw_track_patch(level, TRACKS, rng, n_boxes)
            assert len(t.boxes) == n_boxes
            seg = t.segments[0]
            kinds.add(seg.kind)
            widths.append(t.width)
            assert TRACKS.approach[0] <= seg.obstacle_start <= TRACKS.approach[1]
            if seg.kind == "stairs":
                counts.add(len(seg.boxes))
            if seg.kind == "step":
                assert TRACKS.block_length[0] <= seg.obstacle_end - seg.obstacle_start <= TRACKS.block_length[1]
    assert kinds == {"step", "gap", "stairs", "hurdle"}
    assert len(counts) >= 3 and min(counts) >= 3 and max(counts) <= 8
    assert min(widths) >= 1.0 and max(widths) <= 2.0 and np.std(widths) > 0.1


def test_the_profile_look_up_is_the_terrains_own_height():
    rng = np.random.default_rng(1)
    n_boxes = round(TRACKS.size / TRACKS.tile) ** 2
    tracks = [draw_track_patch(int(rng.integers(1, 11)), TRACKS, rng, n_boxes) for _ in range(24)]
    profiles = [track_profile(t, 2 * n_boxes) for t in tracks]
    pts = np.stack([rng.uniform(-2.0, 14.0, (24, 50)), rng.uniform(-1.5, 1.5, (24, 50))], axis=-1)
    got = profile_height(np.stack([p.edges for p in profiles]), np.stack([p.heights for p in profiles]),
                         np.array([p.half_width for p in profiles]), np.array([p.ground_z for p in profiles]),
                         pts)  # fmt: skip
    expected = np.stack([t.height_at(p[:, 0], p[:, 1]) for t, p in zip(tracks, pts)])
    np.testing.assert_array_equal(got, expected)
    assert any(p.ground_z < 0 for p in profiles)  # gaps among them: the pit beside and under the track
    assert all(PARKED in t.boxes for t in tracks)


def test_the_profile_look_up_counts_the_edges_at_or_below_each_point():
    """The binary search gives each point the step a comparison with every edge gives it: points exactly on an
    edge, between the padding's infinities, at +-inf and NaN (the first step) included."""
    rng = np.random.default_rng(2)
    n, k = 6, 12
    edges = np.full((n, k), np.inf)
    for i in range(n):
        m = int(rng.integers(0, k + 1))
        edges[i, :m] = np.sort(rng.choice(np.arange(-4.0, 12.0, 0.25), m, replace=False))
    heights = rng.uniform(-1.0, 1.0, (n, k + 1))
    x = rng.uniform(-6.0, 14.0, (n, 40))
    x[:, :12] = edges[:, :12]  # on the edges (and on +inf where a row is padding)
    x[:, 12], x[:, 13], x[:, 14] = -np.inf, np.inf, np.nan
    xy = np.stack([x, rng.uniform(-0.5, 0.5, x.shape)], axis=-1)
    half_width, ground = np.full(n, 1.0), rng.uniform(-0.5, 0.0, n)
    got = profile_height(edges, heights, half_width, ground, xy)
    step = np.sum(x[..., None] >= edges[:, None, :], axis=-1)  # the definition: edges at or below each point
    np.testing.assert_array_equal(got, heights[np.arange(n)[:, None], step])


def _env(n: int, seed: int = 3, **terrain) -> LeggedEnv:
    cfg = resolve_config("teacher", None, n, None, None)
    env_cfg = replace(cfg.env, threads=1, terrain=replace(cfg.env.terrain, track_p=1.0, initial_max_level=6,
                                                           **terrain))  # fmt: skip
    return LeggedEnv(card_from_dict(blind_card_dict(env_cfg, cfg.ppo.actor_hidden)), load_profile(), env_cfg, seed)


def test_robots_on_tracks_face_along_them_and_move_by_the_finish_line():
    env = _env(12)
    try:
        track = env._track
        assert track.any() and np.array_equal(track, env.levels > 0)
        yaw = quat_to_rpy(env.state[:, 4:8])[:, 2]
        assert np.all(np.abs(yaw[track]) <= env.cfg.terrain.track_yaw + 1e-9)
        assert np.all(env.commands[track, 1:] == 0) and np.all(env.commands[track, 0] > 0)
        sizes = {(m.ngeom, m.nbody) for m in env.models}
        assert len(sizes) == 1  # one size signature for mujoco.rollout
        # the environment's heights are each robot's own terrain's
        xy = np.stack([np.linspace(-1.0, 10.0, 40), np.linspace(-0.8, 0.8, 40)], axis=-1)
        heights = env.terrain_height(np.broadcast_to(xy, (env.num_envs, 40, 2)).copy())
        for i in np.flatnonzero(track):
            np.testing.assert_array_equal(heights[i], env.terrains[i].height_at(xy[:, 0], xy[:, 1]))
        ids = np.flatnonzero(track)
        env._kin["pos"][ids, 0] = env._finish[ids] + 0.1
        before = env.levels[ids].copy()
        env._curriculum(ids, np.ones(len(ids), dtype=bool))
        assert np.all(env.levels[ids] == np.minimum(before + 1, env.cfg.terrain.max_level))
        env._kin["pos"][ids, 0] = env._obstacle_start[ids] - 0.1  # timed out before its obstacle
        before = env.levels[ids].copy()
        env._curriculum(ids, np.ones(len(ids), dtype=bool))
        assert np.all(env.levels[ids] == before - 1)
        # over the finish line the episode ends as a success
        i = int(ids[0])
        env._ep_len[:] = 0
        env.state[i, 1] = env._finish[i] + 0.2
        _, _, done, extras = env.step(torch.zeros(env.num_envs, 12))
        assert done.numpy()[i] and extras["time_outs"].numpy()[i]
    finally:
        env.close()


def test_a_robot_is_near_its_obstacle_within_the_window_along_its_track_only():
    env = _env(12)
    try:
        track = env._track
        assert track.any() and not track.all()
        x0 = env._obstacle_start.copy()
        for offset, inside in ((-1.6, False), (-1.49, True), (0.0, True), (0.99, True), (1.1, False)):
            env._kin["pos"][:, 0] = x0 + offset
            np.testing.assert_array_equal(env.near_obstacle(1.5, 1.0), track & inside)
    finally:
        env.close()


def test_tracks_off_keep_the_environment_of_3f931ab():
    """track_p 0 draws nothing more, and training models are built faster but the same: 30 steps of the teacher's
    environment end in the very state (tile tops, physics state) they did at 3f931ab."""
    import hashlib

    cfg = resolve_config("teacher", None, 6, None, None)
    env_cfg = replace(cfg.env, threads=1)
    env = LeggedEnv(card_from_dict(blind_card_dict(env_cfg, cfg.ppo.actor_hidden)), load_profile(), env_cfg, seed=2)
    try:
        for _ in range(30):
            env.step(torch.zeros(6, 12))
        assert not env._track.any()
        digest = hashlib.sha256(env._tops.tobytes() + env.state.tobytes()).hexdigest()
        assert digest == "9381d6861e27157a721f64a9d06c9ff50f0b25bc00139d9bd1a243d67dbc04f2"  # 3f931ab's
        assert env.levels.tolist() == [0, 1, 2, 2, 0, 1]
    finally:
        env.close()


def test_tracks_on_the_command_line_for_climbers_only():
    from pie_deploy.errors import UserError

    assert resolve_config("teacher", None, None, None, None, track_p=0.6).env.terrain.track_p == 0.6
    with pytest.raises(UserError, match="--tracks is for train teacher and train pie"):
        resolve_config("blind", None, None, None, None, track_p=0.5)


def test_teacher_ppo_on_tracks_smoke(tmp_path: Path):
    """CI smoke of the teacher's PPO on track patches: two iterations of 8 robots, a checkpoint that resumes."""
    cfg = resolve_config("teacher", 8 * 24 * 2, 8, None, None, track_p=0.5)
    terrain = replace(cfg.env.terrain, initial_max_level=4)
    cfg = replace(cfg, env=replace(cfg.env, threads=1, terrain=terrain), checkpoint_every_s=1e9)
    report = run_stage(cfg, tmp_path, progress=False)
    assert report.result.iterations == 2 and np.isfinite(report.result.history.step_reward).all()
    resumed = resolve_config("teacher", None, None, None, tmp_path)
    assert resumed.env.terrain.track_p == 0.5 and resumed.env.terrain.tread == terrain.tread


def test_a_track_may_chain_obstacles_with_short_landings_and_one_leaves_the_stream_as_it_was():
    """``track_chain`` (1, 3): 1-3 obstacles of the track's kind and level, each after the first with no run-up and a
    landing drawn from ``landing`` before it, every one its own size within the level's jitter; the finish line past
    the last; (3, 3) exactly 3. (1, 1) gives the very terrains of a config without it (the runs before the option)."""
    from hal.sim.terrain import size_for_level

    n_boxes = round(TRACKS.size / TRACKS.tile) ** 2
    single = replace(TRACKS, size_jitter=1.0)
    for seed in range(6):
        a = draw_track_patch(4, single, np.random.default_rng(seed), n_boxes)
        b = draw_track_patch(4, replace(single, track_chain=(1, 1)), np.random.default_rng(seed), n_boxes)
        assert a.boxes == b.boxes and a.segments == b.segments
    chained = replace(single, track_chain=(1, 3))
    counts = set()
    for seed in range(40):
        for kind in ("gap", "step", "hurdle", "stairs"):
            t = draw_track_patch(4, chained, np.random.default_rng(seed), n_boxes, kind)
            assert len(t.boxes) == n_boxes
            segs = t.segments
            counts.add(len(segs))
            assert all(s.kind == kind and s.level == 4 for s in segs)
            assert all(size_for_level(kind, 3) <= s.size <= size_for_level(kind, 4) for s in segs)
            for before, s in itertools.pairwise(segs):
                assert s.x_start == before.x_end and s.obstacle_start == s.x_start  # no run-up of its own
                assert chained.landing[0] <= before.x_end - before.obstacle_end <= chained.landing[1] + 1e-9
            assert t.finish_x > segs[-1].obstacle_end
            if len(segs) > 1:
                assert t.name == f"{kind}_4x{len(segs)}"
    assert counts == {1, 2, 3}
    exact = replace(single, track_chain=(3, 3))
    assert {len(draw_track_patch(4, exact, np.random.default_rng(s), n_boxes).segments) for s in range(6)} == {3}
    for bad in ((0, 1), (1, 5), (3, 2)):
        with pytest.raises(ValueError, match="track_chain"):
            replace(TRACKS, track_chain=bad)


def test_a_chained_track_counts_every_obstacle_near_and_promotes_past_the_last():
    env = _env(8, track_chain=(1, 3), track_kinds=("gap",), track_columns=False)
    try:
        ids = np.flatnonzero(env._track & np.array([len(t.segments) > 1 for t in env.terrains]))
        assert len(ids)
        for i in ids:
            segs = env.terrains[i].segments
            assert env._obstacle_start[i] == segs[0].obstacle_start
            assert env._last_obstacle_start[i] == segs[-1].obstacle_start
        x = env._kin["pos"][:, 0]
        x[ids] = env._last_obstacle_start[ids] + 0.4  # between the chain's obstacles or on the last one
        assert np.all(env.near_obstacle(1.5, 1.0)[ids])
        x[ids] = env._last_obstacle_start[ids] + 1.1
        assert not env.near_obstacle(1.5, 1.0)[ids].any()
        x[ids] = env._finish[ids] + 0.1
        before = env.levels[ids].copy()
        env._curriculum(ids, np.ones(len(ids), dtype=bool))
        assert np.all(env.levels[ids] == np.minimum(before + 1, env.cfg.terrain.max_level))
    finally:
        env.close()
