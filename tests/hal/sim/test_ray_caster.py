"""The block-culled ray caster and the batched renderer give the frames a plain ``mj_multiRay`` over every terrain
geom gives, bit for bit: on every built-in track and on training patches, from poses on and off the track, with
and without camera errors, against a terrain-only model and against a robot's own model."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from hal.geometry import rpy_to_matrix
from hal.sim.camera import BatchDepthRenderer, CameraErrors, DepthRenderer
from hal.sim.model import build_model, build_terrain_model, optical_rotation
from hal.sim.terrain import KINDS, build_column, build_track, draw_patch, patch_terrain
from pie_deploy.config.profile import load_profile
from pie_deploy.train.config import TerrainConfig

TEACHER_TERRAIN = TerrainConfig(size=7.0, stairs_p=0.7, step_share=0.5, max_level=10)


@pytest.fixture(scope="module")
def profile():
    return load_profile()


def brute_force_frame(renderer: DepthRenderer, terrain, base_pos, base_rot) -> np.ndarray:
    """The frame as ``DepthRenderer`` rendered it before culling: one ``mj_multiRay`` of every pixel against every
    geom of the terrain-only model (no camera errors)."""
    m = build_terrain_model(terrain)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    rays, cos = renderer.caster.rays_optical, renderer.caster.cos
    origin = base_pos + base_rot @ np.asarray(renderer.mount.position)
    vec = rays @ (base_rot @ optical_rotation(renderer.mount)).T
    n = len(rays)
    dist, geomid = np.empty(n), np.empty(n, dtype=np.int32)
    mujoco.mj_multiRay(m, d, origin, vec.reshape(-1), None, 1, -1, geomid, dist, None, n,
                       renderer.max_range / float(cos.min()))  # fmt: skip
    z = dist * cos
    z[geomid < 0] = 0.0
    z[(z < renderer.min_range) | (z > renderer.max_range)] = 0.0
    return np.rint(z / renderer.depth_scale).astype(np.uint16).reshape(renderer.intrinsics.height, -1)


def poses(rng: np.random.Generator, n: int, x_range: tuple[float, float]) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    for _ in range(n):
        pos = np.array([rng.uniform(*x_range), rng.uniform(-0.6, 0.6), rng.uniform(0.15, 0.6)])
        rpy = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.4, 0.4), rng.uniform(-math.pi, math.pi)])
        out.append((pos, rpy_to_matrix(rpy[None])[0]))
    return out


def terrains() -> list:
    rng = np.random.default_rng(7)
    tracks = [build_track(kind, level) for kind in KINDS for level in (2, 7, 10)] + [build_column("gap")]
    patches = [patch_terrain(draw_patch(level, TEACHER_TERRAIN, rng)[0], TEACHER_TERRAIN) for level in (0, 3, 6, 10)]
    return tracks + patches + [None]


@pytest.mark.parametrize("cull", ["always", "default"])
@pytest.mark.parametrize("index", range(len(terrains())))
def test_culled_frames_are_the_plain_cast_bit_for_bit(profile, index, cull, monkeypatch):
    """``always``: every terrain goes through the block culling (by default a track's few geoms take one plain
    cast, `hal.sim.camera.PLAIN_CAST_MAX_GEOMS`)."""
    if cull == "always":
        monkeypatch.setattr("hal.sim.camera.PLAIN_CAST_MAX_GEOMS", -1)
    terrain = terrains()[index]
    renderer = DepthRenderer(profile.camera, terrain)
    rng = np.random.default_rng(index)
    for pos, rot in poses(rng, 6, (-0.5, 4.0)):
        frame = renderer.render(pos, rot, 0.0)
        np.testing.assert_array_equal(frame.depth, brute_force_frame(renderer, terrain, pos, rot))


def test_the_batch_gives_each_robot_its_own_renderers_frames(profile):
    """Same poses, same seeds, errors on: the batch (on a robot's own model, two threads) and the renderers alone
    give the same frames, and the same again on the next frame (each robot's random stream moves alike)."""
    rng = np.random.default_rng(3)
    cfg = TEACHER_TERRAIN
    patches = [patch_terrain(draw_patch(lv, cfg, rng)[0], cfg) for lv in (2, 5, 8, 10)]
    errors = CameraErrors(position_noise=0.01, pitch_noise_deg=1.0, depth_noise_std=0.01, salt_pepper_prob=0.01)
    alone = [DepthRenderer(profile.camera, t, errors=errors, seed=11 + i) for i, t in enumerate(patches)]
    models = [build_model(profile, t) for t in patches]
    batched = [DepthRenderer(profile.camera, m, errors=errors, seed=11 + i) for i, m in enumerate(models)]
    batch = BatchDepthRenderer(threads=2)
    try:
        for step in range(3):
            pr = poses(rng, len(patches), (-2.0, 2.0))
            pos, rot = np.stack([p for p, _ in pr]), np.stack([r for _, r in pr])
            frames = batch.render(batched, pos, rot, np.full(len(patches), 0.1 * step))
            for k, frame in enumerate(frames):
                ref = alone[k].render(pos[k], rot[k], 0.1 * step)
                np.testing.assert_array_equal(frame.depth, ref.depth)
                assert (frame.index, frame.stamp) == (ref.index, ref.stamp) == (step, 0.1 * step)
    finally:
        batch.close()
    # the robot's model keeps its geom groups (culling restores them) and its own geoms stay unseen
    for m, r in zip(models, batched):
        np.testing.assert_array_equal(r._ray_model.geom_group, m.geom_group)


def test_a_wall_seen_by_one_block_only_is_still_seen(profile, monkeypatch):
    """A thin post far to one side is in one corner block's pyramid alone: culling must keep it there."""
    from hal.sim.terrain import Box, Terrain

    monkeypatch.setattr("hal.sim.camera.PLAIN_CAST_MAX_GEOMS", -1)  # one geom: culled only when made to

    post = Terrain(boxes=[Box((1.5, 1.2, 0.5), (0.02, 0.02, 0.5))])
    renderer = DepthRenderer(profile.camera, post)
    pos, rot = np.array([0.0, 0.0, 0.3]), np.eye(3)
    frame = renderer.render(pos, rot, 0.0)
    expected = brute_force_frame(renderer, post, pos, rot)
    np.testing.assert_array_equal(frame.depth, expected)
    assert (np.abs(frame.depth.astype(int) - 1500) < 300).sum() > 0  # the post is in view


# ------------------------------------------------------------------------------------------ the RealSense model
def _wall_frames(profile, distance: float, n: int, realsense: float = 1.0, post: bool = False, seed: int = 0):
    """Frames of a wall facing a level camera ``distance`` m ahead (and a thin post 0.6 m ahead, left of centre)."""
    from hal.realsense.configuration import CameraMount
    from hal.sim.terrain import Box, Terrain

    boxes = [Box((distance + 0.05, 0.0, 0.5), (0.05, 5.0, 5.0))]
    if post:
        boxes.append(Box((0.6, 0.1, 0.5), (0.02, 0.03, 5.0)))
    level = CameraMount(position=[0.0, 0.0, 0.0], pitch_deg=0.0)
    r = DepthRenderer(profile.camera, Terrain(boxes=boxes), true_mount=level, seed=seed,
                      errors=CameraErrors(realsense=realsense))  # fmt: skip
    pos, rot = np.array([0.0, 0.0, 0.5]), np.eye(3)
    return r, np.stack([r.render(pos, rot, 0.1 * k).metres() for k in range(n)])


def test_realsense_noise_grows_as_the_square_of_depth(profile):
    from hal.sim.camera import D435

    stds = {}
    for z in (1.0, 2.0):
        r, frames = _wall_frames(profile, z, 30)
        centre = frames[:, 25:35, 45:60]
        assert (centre > 0).all()
        stds[z] = float(np.std(centre - centre.mean(axis=0)))
        expected = z**2 * D435.subpixel / (r.native_fx * D435.baseline_m)
        assert stds[z] == pytest.approx(expected, rel=0.15)
    assert stds[2.0] / stds[1.0] == pytest.approx(4.0, rel=0.2)
    _, ideal = _wall_frames(profile, 1.0, 2, realsense=0.0)
    assert np.ptp(ideal[:, 25:35, 45:60]) < 0.0015  # the ideal camera: mm rounding only


def test_realsense_shadow_lies_left_of_a_near_edge_and_the_band_along_the_left(profile):
    from hal.sim.camera import D435

    r, frames = _wall_frames(profile, 2.0, 1, post=True)
    _, ideal = _wall_frames(profile, 2.0, 1, realsense=0.0, post=True)
    z, z0 = frames[0], ideal[0]
    row = 30
    post_cols = np.flatnonzero(np.abs(z0[row] - 0.6) < 0.05)
    left, right = post_cols.min(), post_cols.max()
    # the background left of the post, hidden from the right imager: about fx * B * (1/0.6 - 1/2) pixels wide
    width = r.intrinsics.fx * D435.baseline_m * (1 / 0.6 - 1 / 2.0)
    # the invalid band: the leftmost columns, where the right imager does not look
    band = int(np.floor(r.intrinsics.fx * D435.baseline_m / 2.0))
    assert band >= 1 and (z[:, :band] == 0).all() and (z0[:, :band] > 0).all()
    shadow = band + 1 + np.flatnonzero(z[row, band + 1 : left] == 0)
    assert width >= 2 and len(shadow) >= int(width) - 1
    assert shadow.min() >= left - int(np.ceil(width)) - 2  # next to the post, not anywhere
    assert (z[row, right + 3 : right + 10] > 0).all()  # right of the post the wall is seen


def test_realsense_minimum_range(profile):
    from hal.sim.camera import D435

    r, near = _wall_frames(profile, 0.15, 1)
    assert r.native_fx * D435.baseline_m / 126 == pytest.approx(D435.min_z_m(r.native_fx))
    assert 0.16 < D435.min_z_m(r.native_fx) < 0.19
    assert (near == 0).all()
    _, far = _wall_frames(profile, 0.3, 1)
    assert (far[:, 20:40, 40:70] > 0).all()


def test_realsense_off_is_the_ideal_frame(profile):
    r0, a = _wall_frames(profile, 1.0, 2, realsense=0.0, post=True)
    b = np.stack([DepthRenderer(profile.camera, r0._ray_model, true_mount=r0.mount).render(
        np.array([0.0, 0.0, 0.5]), np.eye(3), 0.0).metres()])  # fmt: skip
    np.testing.assert_array_equal(a[0], b[0])


def test_casters_of_one_camera_share_its_rays_read_only_and_keep_buffers_of_their_own():
    from hal.sim.camera import RayCaster
    from hal.types import CameraIntrinsics

    intr = CameraIntrinsics(106, 60, 55.85, 55.85, 53.0, 30.0)
    a, b = RayCaster(intr), RayCaster(CameraIntrinsics(106, 60, 55.85, 55.85, 53.0, 30.0))
    assert a._rays_blocked is b._rays_blocked and a.cos is b.cos  # computed once for these intrinsics
    for shared in (a.rays_optical, a.cos, a._order, a._normals, a._rays_blocked):
        assert not shared.flags.writeable
    for mine, theirs in ((a._vec, b._vec), (a._dist, b._dist), (a._geomid, b._geomid)):
        assert not np.shares_memory(mine, theirs)
    other = RayCaster(CameraIntrinsics(87, 58, 45.0, 45.0, 43.0, 29.0))
    assert other._rays_blocked is not a._rays_blocked and len(other._order) == 87 * 58


def test_flat_ground_is_cast_in_closed_form_with_the_same_bits(profile, monkeypatch):
    """Flat ground (one infinite plane) skips ``mj_multiRay`` and still gives its distances and hits bit for bit:
    poses near and 100 m from the origin, tilted every way, looking up past the horizon, and from below the plane
    (every ray a miss or behind the camera)."""
    renderer = DepthRenderer(profile.camera, None)
    model, data = renderer._ray_model, renderer._ray_data
    rng = np.random.default_rng(11)
    cases = poses(rng, 20, (-0.5, 4.0)) + poses(rng, 10, (95.0, 105.0))
    cases += [(np.array([1.0, 0.0, -0.3]), rpy_to_matrix(np.array([[0.0, 0.2, 0.0]]))[0])]
    cases += [(np.array([0.0, 0.0, 0.4]), rpy_to_matrix(np.array([[0.0, -1.2, 0.0]]))[0])]  # nose far up
    expected = []
    for pos, rot in cases:
        origin, axes = renderer.ray_pose(pos, rot)
        vec = renderer.caster.rays_optical @ axes.T
        n = len(vec)
        dist, geomid = np.empty(n), np.empty(n, dtype=np.int32)
        mujoco.mj_multiRay(model, data, origin, vec.reshape(-1), None, 1, -1, geomid, dist, None, n, 15.0)
        expected.append((origin, axes, dist, np.minimum(geomid, 0)))

    def no_multiray(*args):
        raise AssertionError("flat ground went through mj_multiRay")

    monkeypatch.setattr(mujoco, "mj_multiRay", no_multiray)
    hits = 0
    for origin, axes, dist, geomid in expected:
        got_dist, got_geomid = renderer.caster.cast(model, data, origin, axes, 15.0)
        np.testing.assert_array_equal(got_geomid, geomid)
        assert got_dist.tobytes() == dist.tobytes()
        hits += int((geomid == 0).sum())
    assert 0 < hits < sum(len(e[2]) for e in expected)  # both hits and misses were compared


def test_a_ground_plane_with_anything_else_on_it_is_not_flat_ground(profile):
    from hal.sim.camera import TerrainGeoms

    renderer = DepthRenderer(profile.camera, build_track("step", 3))
    origin = np.array([0.0, 0.0, 0.4])
    assert not TerrainGeoms.of(renderer._ray_model, renderer._ray_data).flat_for(origin)
    flat = DepthRenderer(profile.camera, None)
    assert TerrainGeoms.of(flat._ray_model, flat._ray_data).flat_for(origin)


#: The parkour student's patch mix (`pie_parkour_4.pt`'s): staircases, and as many single steps whose flat tiles
#: are sunk, tracks of every kind.
STUDENT_TERRAIN = TerrainConfig(size=7.0, max_level=10, stairs_p=0.7, step_share=0.5, redraw_top=True,
                                size_jitter=1.0, track_p=0.5, approach=(0.5, 2.0), track_yaw=0.3, track_columns=True,
                                pit_depth=(0.3, 1.0))  # fmt: skip


def test_boxes_parked_under_the_ground_are_left_out_and_the_frames_keep_their_bits(profile):
    """A single-step training patch sinks its flat tiles under the ground plane: `TerrainGeoms.sunk` names exactly
    those, the culled cast leaves them out (for a camera above the ground), and its frames are still the plain
    cast's bit for bit, from poses over the whole patch and from below the ground."""
    from hal.sim.camera import TerrainGeoms

    rng, pose_rng = np.random.default_rng(5), np.random.default_rng(6)  # levels 2, 3, 8: single steps
    parked_seen = 0
    for level in (1, 2, 3, 4, 6, 8):
        patch = draw_patch(level, STUDENT_TERRAIN, rng)[0]
        terrain = patch_terrain(patch, STUDENT_TERRAIN)
        renderer = DepthRenderer(profile.camera, terrain)
        model, data = renderer._ray_model, renderer._ray_data
        geoms = TerrainGeoms.of(model, data)
        np.testing.assert_array_equal(geoms.terrain, np.arange(model.ngeom))
        assert geoms.ground_z == terrain.ground_z
        tops = np.array([b.center[2] + b.half_size[2] for b in terrain.boxes])
        np.testing.assert_array_equal(geoms.sunk[1:], tops < terrain.ground_z - 1e-6)  # geom 0 is the ground plane
        assert not geoms.sunk[0]
        parked_seen += int(geoms.sunk.sum())
        below = (np.array([0.5, 0.0, terrain.ground_z - 0.2]), np.eye(3))
        for pos, rot in [*poses(pose_rng, 5, (-3.0, 3.0)), below]:
            frame = renderer.render(pos, rot, 0.0)
            np.testing.assert_array_equal(frame.depth, brute_force_frame(renderer, terrain, pos, rot))
    assert parked_seen >= 3 * 164
