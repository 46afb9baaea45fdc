"""Depth pipeline: every step of the card's definition, and the stack's cadence, delay, age and change flag."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hal.types import CameraIntrinsics, DepthFrame
from pie_deploy.control.depth import DepthPipeline, DepthStack, centre_sample_indices, reference_preprocess
from pie_deploy.policy.card import DepthSpec

INTR = CameraIntrinsics(848, 480, 446.8, 446.8, 424.0, 240.0)


def frame(depth_mm: np.ndarray | float, stamp: float = 0.0, index: int = 0, shape=(480, 848)) -> DepthFrame:
    arr = np.full(shape, depth_mm, dtype=np.uint16) if np.isscalar(depth_mm) else depth_mm.astype(np.uint16)
    return DepthFrame(stamp=stamp, depth=arr, intrinsics=INTR, index=index)


@pytest.mark.parametrize("hole_filling", ["none", "far", "inpaint"])
@pytest.mark.parametrize("interpolation", ["nearest", "linear", "cubic", "area"])
@pytest.mark.parametrize("shape", [(480, 848), (60, 106), (240, 424)])
def test_pipeline_equals_plain_definition(hole_filling: str, interpolation: str, shape: tuple[int, int]) -> None:
    spec = DepthSpec(hole_filling=hole_filling, interpolation=interpolation)
    rng = np.random.default_rng(3)
    raw = rng.integers(0, 4000, shape).astype(np.uint16)
    raw[rng.random(shape) < 0.1] = 0
    out = DepthPipeline(spec).preprocess(frame(raw, shape=shape))
    assert out.shape == (58, 87) and out.dtype == np.float32
    np.testing.assert_array_equal(out, reference_preprocess(raw, 0.001, spec))


def test_metric_clip_and_normalisation() -> None:
    pipe = DepthPipeline(DepthSpec())  # [0, 2] m, d / 2 - 0.5
    np.testing.assert_allclose(pipe.preprocess(frame(1000)), 0.0, atol=1e-7)
    np.testing.assert_allclose(pipe.preprocess(frame(500)), -0.25, atol=1e-7)
    np.testing.assert_allclose(pipe.preprocess(frame(3500)), 0.5, atol=1e-7)  # clipped at far
    np.testing.assert_allclose(pipe.preprocess(frame(0)), -0.5, atol=1e-7)  # hole kept as 0 m
    far = DepthPipeline(DepthSpec(hole_filling="far"))
    np.testing.assert_allclose(far.preprocess(frame(0)), 0.5, atol=1e-7)
    custom = DepthPipeline(DepthSpec(near=0.3, far=3.0, norm_scale=1 / 3.0, norm_offset=0.0))
    np.testing.assert_allclose(custom.preprocess(frame(100)), 0.1, atol=1e-6)
    np.testing.assert_allclose(custom.preprocess(frame(2400)), 0.8, atol=1e-6)
    mm = DepthPipeline(DepthSpec()).preprocess(DepthFrame(0.0, np.full((60, 106), 10, np.uint16), INTR, 0.1))
    np.testing.assert_allclose(mm, 0.0, atol=1e-7)  # depth_scale honoured: 10 units of 0.1 m = 1 m


def test_inpaint_fills_holes_from_neighbours() -> None:
    raw = np.full((60, 106), 1000, dtype=np.uint16)
    raw[20:24, 40:44] = 0
    out = DepthPipeline(DepthSpec(hole_filling="inpaint")).preprocess(frame(raw, shape=(60, 106)))
    np.testing.assert_allclose(out, 0.0, atol=1e-5)


def test_source_resize_samples_pixel_centres_and_crop_removes_rows() -> None:
    # Each 8x8 block of the 848x480 image carries its own value; only its centre pixel (8i+4, 8j+4) differs.
    raw = np.full((480, 848), 100, dtype=np.uint16)
    raw[4::8, 4::8] = 1500
    spec = DepthSpec(crop=(0, 0, 0, 0), height=60, width=106, interpolation="nearest", norm_scale=1.0, norm_offset=0)
    out = DepthPipeline(spec).preprocess(frame(raw))
    np.testing.assert_allclose(out, 1.5, atol=1e-6)
    assert list(centre_sample_indices(480, 60)[:3]) == [4, 12, 20]
    # default crop: 2 rows off the bottom, 4 columns off each side (source pixels)
    src = np.full((60, 106), 1000, dtype=np.uint16)
    src[58:, :] = 0
    src[:, :4] = 0
    src[:, 102:] = 0
    out = DepthPipeline(DepthSpec(interpolation="nearest")).preprocess(frame(src, shape=(60, 106)))
    np.testing.assert_allclose(out, 0.0, atol=1e-7)


def test_preprocess_reuses_buffer() -> None:
    pipe = DepthPipeline(DepthSpec())
    assert pipe.preprocess(frame(1000)) is pipe.preprocess(frame(1500))


def _feed(stack: DepthStack, camera_hz: float, policy_hz: float, duration: float, latency: float = 0.0):
    """Policy loop asking for the camera's latest frame; frame k has depth 100 + k mm."""
    results = []
    for step in range(int(duration * policy_hz)):
        now = step / policy_hz
        k = int(np.floor((now - latency) * camera_hz + 1e-9))
        f = frame(100 + k, stamp=k / camera_hz, index=k, shape=(60, 106)) if k >= 0 else None
        inp = stack.update(f, now)
        results.append((now, inp.changed, inp.frame_index, inp.age_s, inp.stale, inp.array.copy()))
    return results


def _mm(arr: np.ndarray) -> np.ndarray:
    """Back from the default normalisation to millimetres, per stacked frame."""
    return np.round((arr[0, :, 0, 0] + 0.5) * 2000).astype(int)


def test_stack_cadence_from_a_30fps_camera_and_delay() -> None:
    spec = DepthSpec(delay_frames=1, stack=2, rate_hz=10.0)
    results = _feed(DepthStack(spec), camera_hz=30.0, policy_hz=50.0, duration=2.0)
    changes = [r for r in results if r[1]]
    assert 19 <= len(changes) <= 21  # about 10 Hz out of 30 fps
    taken = [int(_mm(r[5])[1]) - 100 for r in changes]  # the presented (delayed) frame's camera index
    gaps = np.diff([r[2] for r in changes[2:]])
    assert set(gaps) == {3}  # every third camera frame
    # delay 1: the newest stacked frame is the previous one taken; the stack is (older, newer)
    last = changes[-1]
    older, newer = _mm(last[5]) - 100
    assert newer == last[2] and newer - older == 3
    assert taken[-1] == last[2]
    # changed only when a frame was taken; held in between
    for (_, ch, *_rest, arr), (_, _, *_r2, prev) in zip(results[1:], results[:-1]):
        if not ch:
            np.testing.assert_array_equal(arr, prev)


def test_stack_first_frame_fills_all_slots_and_age_goes_stale() -> None:
    spec = DepthSpec(delay_frames=1, stack=2, max_age_s=0.35)
    stack = DepthStack(spec)
    inp = stack.update(None, 0.0)
    assert inp.stale and inp.frame_index == -1 and np.isinf(inp.age_s)
    inp = stack.update(frame(700, stamp=0.0, index=0, shape=(60, 106)), 0.01)
    assert inp.changed and not inp.stale
    assert list(_mm(inp.array)) == [700, 700]
    assert inp.age_s == pytest.approx(0.01)
    inp = stack.update(frame(700, stamp=0.0, index=0, shape=(60, 106)), 0.02)
    assert not inp.changed  # same frame again
    inp = stack.update(frame(800, stamp=0.1, index=1, shape=(60, 106)), 0.12)
    assert inp.changed and list(_mm(inp.array)) == [700, 700]  # delay 1: frame 0 still presented
    assert inp.age_s == pytest.approx(0.12) and inp.latest_age_s == pytest.approx(0.02)
    inp = stack.update(frame(900, stamp=0.2, index=2, shape=(60, 106)), 0.22)
    assert list(_mm(inp.array)) == [700, 800]
    # the camera stops: the presented frame (stamp 0.1) ages past max_age_s
    assert not stack.update(None, 0.40).stale
    inp = stack.update(None, 0.46)
    assert inp.stale and inp.age_s == pytest.approx(0.36)
    stack.reset()
    assert stack.update(None, 0.5).stale


def test_stack_without_delay_and_longer_stack() -> None:
    spec = dataclasses.replace(DepthSpec(), delay_frames=0, stack=3)
    stack = DepthStack(spec)
    for k in range(4):
        inp = stack.update(frame(100 * (k + 1), stamp=0.1 * k, index=k, shape=(60, 106)), 0.1 * k)
    assert inp.array.shape == (1, 3, 58, 87)
    assert list(_mm(inp.array)) == [200, 300, 400]
    assert inp.frame_index == 3 and inp.age_s == pytest.approx(0.0)


@pytest.mark.parametrize("stack", [1, 2, 3])
@pytest.mark.parametrize("delay", [0, 1, 2])
def test_upcoming_is_the_stack_the_next_frame_presents(stack: int, delay: int) -> None:
    """What `DepthStack.upcoming` says before each taken frame is what that frame's update presents, bit for bit;
    without a delay (the next frame itself is presented) and before the first frame there is none."""
    spec = DepthSpec(stack=stack, delay_frames=delay, source_width=106, source_height=60)
    s = DepthStack(spec)
    rng = np.random.default_rng(stack * 10 + delay)
    assert s.upcoming() is None  # no frame yet
    for k in range(3 * (stack + delay) + 2):
        ahead = s.upcoming()
        ahead = None if ahead is None else ahead.copy()
        raw = rng.uniform(200, 1900, (60, 106)).astype(np.uint16)
        din = s.update(frame(raw, stamp=0.1 * k, index=k, shape=(60, 106)), 0.1 * k)
        assert din.changed
        if delay == 0 or k == 0:
            assert ahead is None
        else:
            assert ahead is not None
            np.testing.assert_array_equal(ahead, din.array)
    # a camera restart (its stamps start over) moves the stack on the same way
    ahead = s.upcoming()
    ahead = None if ahead is None else ahead.copy()
    din = s.update(frame(500.0, stamp=0.0, index=0, shape=(60, 106)), 5.0)
    if delay:
        np.testing.assert_array_equal(ahead, din.array)
    s.reset()
    assert s.upcoming() is None
