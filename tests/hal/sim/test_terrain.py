"""Every terrain at every level builds, its obstacles have the formula's dimensions, and the geoms agree with
``height_at``."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from hal.sim.model import TERRAIN_GROUP, build_model
from hal.sim.robot import SimRobot
from hal.sim.terrain import (
    KINDS,
    LEVELS,
    MAX_SIZE,
    build_column,
    build_track,
    size_for_level,
)
from hal.types import JointCommand
from pie_deploy.config.profile import load_profile
from pie_deploy.config.tracks import list_tracks, load_track
from pie_deploy.errors import ConfigError, UserError

DX = 0.001


@pytest.fixture(scope="module")
def profile():
    return load_profile()


def _profile(terrain, x0, x1):
    x = np.arange(x0, x1, DX)
    return x, terrain.height_at(x, np.zeros_like(x))


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) index runs where mask is true."""
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(int), 0]))
    return list(zip(edges[::2], edges[1::2]))


def test_formula_reaches_the_paper_maxima():
    assert [size_for_level(k, 10) for k in ("gap", "step", "hurdle", "stairs")] == [1.0, 0.75, 0.75, 0.25]
    assert size_for_level("gap", 3) == pytest.approx(0.3)
    with pytest.raises(ValueError):
        size_for_level("gap", 11)
    with pytest.raises(ValueError):
        size_for_level("lava", 1)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("level", LEVELS)
def test_every_track_builds_with_formula_dimensions(profile, kind, level):
    terrain = build_track(kind, level)
    model = build_model(profile, terrain)
    assert int(np.sum(model.geom_group == TERRAIN_GROUP)) == 1 + len(terrain.boxes)  # ground plane + boxes
    seg = terrain.segments[0]
    size = MAX_SIZE[kind] * level / 10
    assert seg.size == pytest.approx(size) and seg.level == level
    assert terrain.height_at(0.0, 0.0) == 0.0  # the start surface
    assert seg.x_start == 0.0 and seg.obstacle_start == pytest.approx(1.5)
    assert seg.obstacle_end < terrain.finish_x < seg.x_end
    x, h = _profile(terrain, seg.x_start, seg.x_end)
    if kind == "flat":
        assert np.all(h == 0.0)
    elif kind == "gap":
        ((i0, i1),) = _runs(h < -0.5)
        assert (i1 - i0) * DX == pytest.approx(size, abs=2 * DX)
        assert x[i0] == pytest.approx(seg.obstacle_start, abs=2 * DX)
        assert h.min() == pytest.approx(-1.0)
    elif kind in ("step", "hurdle"):
        ((i0, i1),) = _runs(h > 1e-9)
        assert h.max() == pytest.approx(size)
        assert (i1 - i0) * DX == pytest.approx(1.0 if kind == "step" else 0.1, abs=2 * DX)
    elif kind == "stairs":
        levels = np.unique(np.round(h, 9))
        np.testing.assert_allclose(levels, [0.0, size, 2 * size, 3 * size], atol=1e-9)
        ((i0, i1),) = _runs(np.isclose(h, size))[:1]
        assert (i1 - i0) * DX == pytest.approx(0.3, abs=2 * DX)  # the first tread
    elif kind == "ramp":
        slope = np.gradient(h, DX)
        rising = slope[(x > seg.obstacle_start + 0.1) & (x < seg.obstacle_start + 1.4)]
        np.testing.assert_allclose(rising, math.tan(math.radians(size)), rtol=1e-6)
        assert h.max() == pytest.approx(1.5 * math.tan(math.radians(size)), abs=1e-6)
        assert h[-1] == 0.0


@pytest.mark.parametrize("kind", KINDS)
def test_geoms_agree_with_height_at(profile, kind):
    """A vertical ray onto the compiled geoms lands where height_at says the surface is (ramps included)."""
    terrain = build_track(kind, 7)
    model = build_model(profile, terrain)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    group = np.zeros(6, dtype=np.uint8)
    group[TERRAIN_GROUP] = 1
    geomid = np.zeros(1, dtype=np.int32)
    rng = np.random.default_rng(0)
    xs = rng.uniform(-0.9, terrain.segments[-1].x_end, 200)
    ys = rng.uniform(-0.9, 0.9, 200)
    expected = terrain.height_at(xs, ys)
    for x, y, h in zip(xs, ys, expected):
        dist = mujoco.mj_ray(model, data, np.array([x, y, 5.0]), np.array([0.0, 0.0, -1.0]), group, 1, -1, geomid)
        assert 5.0 - dist == pytest.approx(h, abs=1e-6), (x, y)


@pytest.mark.parametrize("kind", [k for k in KINDS if k != "flat"])
def test_column_chains_levels_one_to_ten(profile, kind):
    column = build_column(kind)
    assert [s.level for s in column.segments] == list(LEVELS)
    bounds = column.level_bounds
    assert bounds[0][0] == 0.0
    assert all(a[1] == pytest.approx(b[0]) for a, b in itertools.pairwise(bounds))  # contiguous
    sizes = [s.size for s in column.segments]
    assert sizes == pytest.approx([MAX_SIZE[kind] * lv / 10 for lv in LEVELS])
    mid = [(s.obstacle_start + s.obstacle_end) / 2 for s in column.segments]
    assert [column.segment_at(x).level for x in mid] == list(LEVELS)
    assert column.segment_at(-0.5) is None
    assert column.finish_x == pytest.approx(column.segments[-1].obstacle_end + 1.0)
    build_model(profile, column)  # compiles


def test_shipped_tracks_load():
    names = list_tracks()
    assert {"flat", "mixed", "gap_column", "step_column", "hurdle_column", "stairs_column", "ramp_column"} <= set(names)
    for name in names:
        terrain = load_track(name)
        assert terrain.segments and terrain.name == name
    mixed = load_track("mixed")
    assert [s.kind for s in mixed.segments] == ["step", "gap", "hurdle", "stairs", "ramp"]
    assert mixed.segments[2].size == 0.3 and mixed.segments[2].level is None
    assert mixed.ground_z == -1.0  # a gap anywhere: the track becomes a causeway over the pit
    assert mixed.height_at(0.0, 1.5) == -1.0


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("name: x\nsegments:\n  - kind: lava\n    level: 1\n", "segments[0].kind"),
        ("name: x\nsegments:\n  - kind: gap\n    level: 11\n", "segments[0].level"),
        ("name: x\nsegments:\n  - kind: gap\n    level: 2\n    size: 0.4\n", "segments[0].level"),
        ("name: x\nsegments: []\n", "segments"),
        ("name: x\nsegments:\n  - kind: step\n    level: 2\nwidth: -1\n", "width"),
    ],
)
def test_bad_track_files_name_the_field(tmp_path: Path, text, field):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_track(path)
    assert info.value.field == field and str(path) in str(info.value)


def test_unknown_track_name():
    with pytest.raises(UserError, match="unknown terrain"):
        load_track("no_such_track")


def test_robot_stands_on_a_track_and_sees_its_heights(profile):
    terrain = build_track("step", 5)
    robot = SimRobot(profile, terrain)
    hold = JointCommand.hold(profile.stand.pose_array, 100.0, 2.5)
    for _ in range(50):
        robot.send(hold)
    gt = robot.ground_truth()
    assert np.all(np.abs(gt.foot_clearance) < 0.003)
    points = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.5]])
    np.testing.assert_allclose(robot.terrain_heights(points), [0.0, 0.375, 0.0])
    assert robot.terrain_heights(np.zeros((3, 4, 2))).shape == (3, 4)


def test_camera_scene_is_the_collision_terrain(profile):
    """The depth camera's terrain-only model holds exactly the terrain geoms the robot collides with."""
    from hal.sim.model import build_terrain_model

    terrain = load_track("mixed")
    full, rays = build_model(profile, terrain), build_terrain_model(terrain)
    ids = np.flatnonzero(full.geom_group == TERRAIN_GROUP)
    assert rays.ngeom == len(ids)
    for name in ("geom_type", "geom_size", "geom_pos", "geom_quat"):
        np.testing.assert_array_equal(getattr(full, name)[ids], getattr(rays, name))


def _box_by_box(terrain, x, y):
    """The surface height as one box at a time gives it (`Box.top_height_at`, the reference)."""
    x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    height = np.full(x.shape, terrain.ground_z)
    for box in terrain.boxes:
        np.maximum(height, box.top_height_at(x, y), out=height)
    return height


@pytest.mark.parametrize("kind", KINDS)
def test_all_boxes_at_once_give_the_box_by_box_heights_to_the_bit(kind):
    """height_at looks at every box at once: the same heights as box by box, on edges and off the track too,
    for one point, a (4, 2) foot array and a height-map grid, and after the boxes change."""
    terrain = build_column(kind)
    rng = np.random.default_rng(7)
    edges = np.array([b.center[0] + sign * b.half_size[0] for b in terrain.boxes for sign in (-1, 1)])
    xs = np.concatenate([rng.uniform(-2.0, terrain.finish_x + 2.0, 2000), edges, np.nextafter(edges, np.inf)])
    ys = rng.uniform(-1.5, 1.5, xs.size)
    got = terrain.height_at(xs, ys)
    assert np.array_equal(got, _box_by_box(terrain, xs, ys))
    feet = rng.uniform(0.0, 10.0, (4, 2))
    assert np.array_equal(terrain.heights(feet), _box_by_box(terrain, feet[:, 0], feet[:, 1]))
    assert terrain.height_at(3.0, 0.0).shape == ()
    grid_x, grid_y = rng.uniform(0, 10, (11, 17)), rng.uniform(-1, 1, (11, 17))
    assert np.array_equal(terrain.height_at(grid_x, grid_y), _box_by_box(terrain, grid_x, grid_y))
    terrain.boxes = terrain.boxes[: len(terrain.boxes) // 2]  # a new box list is looked at anew
    assert np.array_equal(terrain.height_at(xs, ys), _box_by_box(terrain, xs, ys))
