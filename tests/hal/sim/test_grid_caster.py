"""The compiled grid caster (`hal.sim.grid_caster`, the training student's frames) gives the distances and frames a
plain ``mj_multiRay`` over every terrain geom gives, bit for bit: on every built-in track and on training patches,
from poses on and off the terrain and under the ground, with camera errors, against a terrain-only model and a
robot's own; single boxes of any pitch against ``mj_ray`` (hypothesis); models it cannot hold fall back to MuJoCo."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("numba")

from hal.sim.camera import BatchDepthRenderer, CameraErrors, DepthRenderer
from hal.sim.grid_caster import BoxGrid, GridCaster
from hal.sim.model import build_model, build_terrain_model
from hal.sim.terrain import Box, Terrain, draw_patch, patch_terrain
from tests.hal.sim.test_ray_caster import TEACHER_TERRAIN, brute_force_frame, poses, terrains


@pytest.fixture(scope="module")
def profile():
    from pie_deploy.config.profile import load_profile

    return load_profile()


def plain_cast(model: mujoco.MjModel, origin: np.ndarray, vec: np.ndarray, cutoff: float) -> tuple[np.ndarray, ...]:
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    n = len(vec)
    dist, geomid = np.empty(n), np.empty(n, dtype=np.int32)
    groups = np.zeros(6, dtype=np.uint8)
    groups[0] = 1
    mujoco.mj_multiRay(model, data, origin, vec.reshape(-1), groups, 1, -1, geomid, dist, None, n, cutoff)
    return dist, geomid


@pytest.mark.parametrize("index", range(len(terrains())))
def test_grid_frames_are_the_plain_cast_bit_for_bit(profile, index):
    terrain = terrains()[index]
    renderer = DepthRenderer(profile.camera, terrain, grid_caster=True)
    assert renderer._grid is not None  # box-and-plane terrain: the grid caster casts it
    rng = np.random.default_rng(100 + index)
    for pos, rot in poses(rng, 8, (-1.0, 6.0)):
        frame = renderer.render(pos, rot, 0.0)
        np.testing.assert_array_equal(frame.depth, brute_force_frame(renderer, terrain, pos, rot))


@pytest.mark.parametrize("level", [0, 2, 5, 8, 10])
def test_grid_distances_are_mujocos_on_training_patches(profile, level):
    """Every in-range hit's distance to the last bit, every hit or miss alike, from poses about the patch, from one
    looking straight down and from one under the ground (where the boxes sunk under it are cast against too)."""
    rng = np.random.default_rng(level)
    terrain = patch_terrain(draw_patch(level, TEACHER_TERRAIN, rng)[0], TEACHER_TERRAIN)
    model = build_terrain_model(terrain)
    renderer = DepthRenderer(profile.camera, model, grid_caster=True)
    caster = renderer._grid
    cutoff = renderer.max_range / renderer.caster.min_cos
    cases = [renderer.ray_pose(p, r) for p, r in poses(rng, 10, (-3.0, 3.0))]
    down = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # columns right, down, forward (-z)
    cases += [(np.array([0.25, 0.5, 1.0]), down)]
    cases += [(np.array([0.3, -0.2, terrain.ground_z - 0.05]), renderer.ray_pose(np.zeros(3), np.eye(3))[1])]
    seen_total = 0
    for origin, rot in cases:
        dist, hit = (a.copy() for a in caster.cast(model, origin, rot, cutoff))
        ref_dist, ref_id = plain_cast(model, origin, renderer.caster.rays_optical @ rot.T, cutoff)
        np.testing.assert_array_equal(hit, np.minimum(ref_id, 0))
        seen = (ref_id >= 0) & (ref_dist * renderer.caster.cos <= renderer.max_range)
        np.testing.assert_array_equal(dist[seen], ref_dist[seen])
        seen_total += int(seen.sum())
    assert seen_total > 5 * len(renderer.caster.cos)  # (not a comparison of misses alone)


def test_rays_along_the_axes_and_cell_edges_are_mujocos():
    """Rays with zero x or y components (no cell crossings along that axis), straight down, and along a cell
    boundary of a grid of tiles, against ``mj_ray``."""
    tiles = [Box((0.25 + 0.5 * i, 0.25 + 0.5 * j, 0.05 * (i + j)), (0.25, 0.25, 0.05 * (i + j) + 0.01))
             for i in range(4) for j in range(4)]  # fmt: skip
    model = build_terrain_model(Terrain(boxes=tiles, ground_z=0.0))
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    vec = np.array([[1.0, 0.0, -0.3], [0.0, 1.0, -0.3], [0.0, 0.0, -1.0], [-1.0, 0.0, -0.5], [0.0, -1.0, -0.1],
                    [1.0, 1.0, -0.4], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # fmt: skip
    groups = np.zeros(6, dtype=np.uint8)
    groups[0] = 1
    geomid = np.zeros(1, dtype=np.int32)
    grid = BoxGrid.of(model)
    assert grid is not None
    for origin in ([0.5, 0.5, 1.0], [1.0, 0.25, 0.6], [-0.5, 1.0, 0.4], [1.5, 1.5, 0.2], [0.5 + grid.above.origin_xy[0]
                   % 0.25, 1.0, 0.8]):  # fmt: skip
        o = np.array(origin, dtype=np.float64)
        dist, hit = GridCaster(vec, np.ones(len(vec))).cast(model, o, np.eye(3), 1e3)
        for r in range(len(vec)):
            want = mujoco.mj_ray(model, data, o, vec[r], groups, 1, -1, geomid)
            assert (hit[r], dist[r]) == ((0, want) if want >= 0 else (-1, -1.0)), (origin, vec[r])


def test_grid_frames_with_errors_on_a_robots_own_model_match_mujocos_renderer(profile):
    """Errors on, seeds alike, on a robot's own model (its geoms are never seen), through the batch on two threads:
    the frames are those of the MuJoCo-cast renderer, frame after frame."""
    rng = np.random.default_rng(5)
    patches = [patch_terrain(draw_patch(lv, TEACHER_TERRAIN, rng)[0], TEACHER_TERRAIN) for lv in (1, 4, 9)]
    errors = CameraErrors(position_noise=0.01, pitch_noise_deg=1.0, depth_noise_std=0.01, salt_pepper_prob=0.01,
                          realsense=1.0)  # fmt: skip
    models = [build_model(profile, t) for t in patches]
    grid = [DepthRenderer(profile.camera, m, errors=errors, seed=3 + i, grid_caster=True) for i, m in enumerate(models)]
    ref = [DepthRenderer(profile.camera, m, errors=errors, seed=3 + i) for i, m in enumerate(models)]
    assert all(r._grid is not None for r in grid)
    batch = BatchDepthRenderer(threads=2)
    try:
        for step in range(3):
            pr = poses(rng, len(models), (-2.0, 2.0))
            pos, rot = np.stack([p for p, _ in pr]), np.stack([r for _, r in pr])
            pending = batch.submit(grid, pos, rot)
            expected = [r.render(pos[k], rot[k], 0.1 * step) for k, r in enumerate(ref)]
            for frame, want in zip(pending.frames(np.full(len(models), 0.1 * step)), expected):
                np.testing.assert_array_equal(frame.depth, want.depth)
                assert (frame.index, frame.stamp) == (want.index, want.stamp)
            with pytest.raises(RuntimeError, match="taken already"):  # (the random streams moved on once)
                pending.frames(np.zeros(len(models)))
    finally:
        batch.close()


def test_a_model_with_other_geoms_falls_back_to_mujoco(profile):
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05])
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.2, 0, 0], pos=[1.0, 0.0, 0.1])
    model = spec.compile()
    assert BoxGrid.of(model) is None
    renderer = DepthRenderer(profile.camera, model, grid_caster=True)
    assert renderer._grid is None
    frame = renderer.render(np.array([0.0, 0.0, 0.3]), np.eye(3), 0.0)
    plain = DepthRenderer(profile.camera, model).render(np.array([0.0, 0.0, 0.3]), np.eye(3), 0.0)
    np.testing.assert_array_equal(frame.depth, plain.depth)
    with pytest.raises(ValueError, match="planes and boxes"):
        GridCaster(renderer.caster.rays_optical, renderer.caster.cos).cast(model, np.zeros(3), np.eye(3), 10.0)


def test_invisible_and_other_group_geoms_are_left_out_as_mujoco_leaves_them():
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05])
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.1, 0.1], pos=[1, 0, 0.1], rgba=[1, 1, 1, 0])
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.1, 0.1], pos=[2, 0, 0.1], group=3)
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.1, 0.1], pos=[3, 0, 0.1])
    grid = BoxGrid.of(spec.compile())
    assert grid is not None
    np.testing.assert_array_equal(grid.box_pos, [[3.0, 0.0, 0.1]])
    assert len(grid.plane_pos) == 1


_coord = st.floats(-2.0, 2.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    centre=st.tuples(_coord, _coord, st.floats(-0.5, 0.5)),
    half=st.tuples(*[st.floats(0.01, 1.0)] * 3),
    pitch=st.floats(-0.6, 0.6),
    origin=st.tuples(_coord, _coord, st.floats(-1.0, 1.5)),
    seed=st.integers(0, 2**16),
)
def test_one_box_of_any_pitch_is_hit_where_mj_ray_hits_it(centre, half, pitch, origin, seed):
    """A lone (pitched) box, no plane, rays in every direction: hit or miss and the distance as ``mj_ray`` gives."""
    model = build_terrain_model(Terrain(boxes=[Box(centre, half, pitch)], ground_z=-50.0))
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    rng = np.random.default_rng(seed)
    vec = rng.normal(size=(64, 3))
    vec /= np.linalg.norm(vec, axis=1, keepdims=True)
    vec[:8] = np.array(centre) - np.array(origin) + rng.normal(scale=0.05, size=(8, 3))  # rays at the box
    caster = GridCaster(vec, np.ones(len(vec)))
    o = np.array(origin, dtype=np.float64)
    dist, hit = caster.cast(model, o, np.eye(3), 1e3)
    groups = np.zeros(6, dtype=np.uint8)
    groups[0] = 1
    geomid = np.zeros(1, dtype=np.int32)
    for r in range(len(vec)):
        want = mujoco.mj_ray(model, data, o, vec[r], groups, 1, -1, geomid)
        if want > 1e3:  # the plane far off: beyond the walk's cutoff, either answer is out of range
            continue
        assert (hit[r], dist[r]) == ((0, want) if want >= 0 else (-1, -1.0))


@settings(max_examples=80, deadline=None)
@given(
    boxes=st.lists(
        st.tuples(_coord, _coord, st.floats(0.0, 1.5), st.floats(0.0, 1.5), st.floats(-1.0, 1.0), st.booleans()),
        max_size=25,
    )
)
def test_cells_list_the_boxes_whose_bounds_overlap_them_in_order(boxes):
    """`Cells.of` by its definition: cell (ix, iy) lists, in ``which`` order, exactly the chosen boxes whose x-y
    bounds grown by the margin overlap it, and its top is the highest of theirs (-inf for none)."""
    from hal.sim.grid_caster import _BIN_MARGIN_M, CELL_M, Cells

    centre = np.array([(b[0], b[1]) for b in boxes]).reshape(-1, 2)
    half = np.array([(b[2], b[3]) for b in boxes]).reshape(-1, 2)
    lo, hi, top = centre - half, centre + half, np.array([b[4] for b in boxes])
    which = np.array([i for i, b in enumerate(boxes) if b[5]], dtype=np.int64)
    cells = Cells.of(lo, hi, top, which)
    nx, ny = cells.shape
    assert len(cells.start) == nx * ny + 1 and cells.start[0] == 0 and cells.start[-1] == len(cells.boxes)
    for ix in range(nx):
        x0 = cells.origin_xy[0] + ix * CELL_M
        for iy in range(ny):
            y0 = cells.origin_xy[1] + iy * CELL_M
            want = [int(b) for b in which
                    if np.floor((lo[b, 0] - _BIN_MARGIN_M - cells.origin_xy[0]) / CELL_M) <= ix
                    <= np.floor((hi[b, 0] + _BIN_MARGIN_M - cells.origin_xy[0]) / CELL_M)
                    and np.floor((lo[b, 1] - _BIN_MARGIN_M - cells.origin_xy[1]) / CELL_M) <= iy
                    <= np.floor((hi[b, 1] + _BIN_MARGIN_M - cells.origin_xy[1]) / CELL_M)]  # fmt: skip
            c = ix * ny + iy
            assert cells.boxes[cells.start[c] : cells.start[c + 1]].tolist() == want, (ix, iy)
            assert cells.top[c] == (max(top[want]) + _BIN_MARGIN_M if want else -np.inf)
            # every listed box's grown bounds meet the cell's square
            for b in want:
                assert lo[b, 0] - _BIN_MARGIN_M < x0 + CELL_M + 1e-9 and hi[b, 0] + _BIN_MARGIN_M > x0 - 1e-9
                assert lo[b, 1] - _BIN_MARGIN_M < y0 + CELL_M + 1e-9 and hi[b, 1] + _BIN_MARGIN_M > y0 - 1e-9
    # the grid covers every chosen box
    for b in which:
        assert cells.origin_xy[0] <= lo[b, 0] and cells.origin_xy[1] <= lo[b, 1]
        assert hi[b, 0] <= cells.origin_xy[0] + nx * CELL_M and hi[b, 1] <= cells.origin_xy[1] + ny * CELL_M
