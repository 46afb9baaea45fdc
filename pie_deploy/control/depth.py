"""Raw z16 depth -> the policy's depth input, exactly as the card's `DepthSpec` says.

One frame (`DepthPipeline`):

1. **Source resolution.** The card's crop is in pixels of the image training rendered (``source_width`` x
   ``source_height``, 106 x 60 by default). A camera image of another size (848 x 480) is first brought to that
   size by sampling the pixel nearest each source pixel's centre, which is what rendering at the source
   resolution does (no mixing of valid and missing pixels). The camera's field of view must match the card's
   (``pie-deploy calibrate camera`` checks the mount and FOV); this step does not crop to fix a mismatch.
2. **Metric:** z16 x ``depth_scale`` -> metres (0 = no measurement). With the card's camera model
   (``depth.camera``, card version 3) a pixel outside its [``min_range``, ``max_range``] is no return as well, as
   it was for the training camera, and every no-return pixel becomes ``camera.no_return`` metres.
3. **Hole filling** (``hole_filling``): ``none`` keeps the no-return value (0 without a camera model), ``far``
   sets missing pixels to the far clip, ``inpaint`` fills them from their neighbours (OpenCV Telea).
4. **Crop** (top, bottom, left, right) in source pixels.
5. **Clip** to [near, far] metres.
6. **Resize** to ``height`` x ``width`` with the card's interpolation (OpenCV ``nearest``/``linear``/``cubic``/
   ``area``).
7. **Normalise:** ``d * norm_scale + norm_offset`` (default d / 2 - 0.5, into [-0.5, 0.5]).

Over time (`DepthStack`): a new frame is taken at most every ``1 / rate_hz`` of camera time (frames in
between are skipped, so a 30 fps camera feeds a 10 Hz policy input as in training), processed once and kept in a
ring. The network sees ``stack`` frames (H2), oldest first on the channel axis, ending ``delay_frames`` frames
before the newest (delay 1: the policy sees the previous frame, as trained). The first frame after a reset fills
every slot. Each update reports the presented frame's age, a staleness flag (no frame yet, or older than
``max_age_s``) and ``changed`` (the stack moved this period; when False the runner may reuse its depth features).
With a delay the stack the next frame will present holds only frames already taken (`DepthStack.upcoming`), so
its depth features can be computed in a period before that frame arrives.

Everything runs in preallocated buffers; `reference_preprocess` is the same definition written plainly
(allocating, step by step), kept as the benchmark's baseline and the tests' cross-check.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from hal.types import DepthFrame
from pie_deploy.policy.card import DepthSpec

INTERPOLATION = {
    "nearest": cv2.INTER_NEAREST,
    "linear": cv2.INTER_LINEAR,
    "cubic": cv2.INTER_CUBIC,
    "area": cv2.INTER_AREA,
}


def centre_sample_indices(src_size: int, dst_size: int) -> np.ndarray:
    """Index of the source pixel nearest each destination pixel's centre (``(i + 0.5) * src / dst``)."""
    idx = np.floor((np.arange(dst_size) + 0.5) * (src_size / dst_size)).astype(np.intp)
    return np.minimum(idx, src_size - 1)


class DepthPipeline:
    """One raw frame -> one network frame ``(height, width)`` float32. Not thread-safe (owns its buffers)."""

    def __init__(self, spec: DepthSpec) -> None:
        self.spec = spec
        sh, sw = spec.source_height, spec.source_width
        top, bottom, left, right = spec.crop
        self._crop = (slice(top, sh - bottom), slice(left, sw - right))
        ch, cw = sh - top - bottom, sw - left - right
        self._interp = INTERPOLATION[spec.interpolation]
        self._src_u16 = np.zeros((sh, sw), dtype=np.uint16)
        self._metres = np.zeros((sh, sw), dtype=np.float32)
        self._holes = np.zeros((sh, sw), dtype=bool)
        self._cropped = np.zeros((ch, cw), dtype=np.float32)
        self._out = np.zeros((spec.height, spec.width), dtype=np.float32)
        self._index_cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def _to_source(self, depth: np.ndarray) -> np.ndarray:
        sh, sw = self._src_u16.shape
        if depth.shape == (sh, sw):
            return depth
        cached = self._index_cache.get(depth.shape)
        if cached is None:
            rows = centre_sample_indices(depth.shape[0], sh)
            cols = centre_sample_indices(depth.shape[1], sw)
            cached = (rows, cols, np.zeros((sh, depth.shape[1]), dtype=depth.dtype))
            self._index_cache[depth.shape] = cached
        rows, cols, tmp = cached
        np.take(depth, rows, axis=0, out=tmp)
        np.take(tmp, cols, axis=1, out=self._src_u16)
        return self._src_u16

    def preprocess(self, frame: DepthFrame) -> np.ndarray:
        """The network frame for ``frame`` (a view of an internal buffer, overwritten by the next call)."""
        return self.preprocess_array(frame.depth, frame.depth_scale)

    def preprocess_array(self, depth: np.ndarray, depth_scale: float) -> np.ndarray:
        """As `preprocess` for a bare z16 array ``(h, w)`` in units of ``depth_scale`` metres."""
        spec = self.spec
        src = self._to_source(depth)
        np.multiply(src, np.float32(depth_scale), out=self._metres)
        camera = spec.camera
        if camera is not None:  # the training camera's range and no-return value (card version 3)
            holes = self._holes
            np.equal(src, 0, out=holes)
            holes |= self._metres < np.float32(camera.min_range)
            holes |= self._metres > np.float32(camera.max_range)
            np.copyto(self._metres, np.float32(camera.no_return), where=holes)
        if spec.hole_filling != "none":
            if camera is None:
                np.equal(src, 0, out=self._holes)
            if spec.hole_filling == "far":
                np.copyto(self._metres, np.float32(spec.far), where=self._holes)
            elif self._holes.any():
                filled = cv2.inpaint(self._metres, self._holes.view(np.uint8), 3, cv2.INPAINT_TELEA)
                self._metres[:] = filled
        np.clip(self._metres[self._crop], spec.near, spec.far, out=self._cropped)
        cv2.resize(self._cropped, (spec.width, spec.height), dst=self._out, interpolation=self._interp)
        self._out *= np.float32(spec.norm_scale)
        self._out += np.float32(spec.norm_offset)
        return self._out


def reference_preprocess(depth: np.ndarray, depth_scale: float, spec: DepthSpec) -> np.ndarray:
    """The card's depth definition written plainly, allocating at every step (baseline and cross-check)."""
    h, w = depth.shape
    metres = depth.astype(np.float32) * np.float32(depth_scale)
    if (h, w) != (spec.source_height, spec.source_width):
        rows = [min(int((i + 0.5) * h / spec.source_height), h - 1) for i in range(spec.source_height)]
        cols = [min(int((j + 0.5) * w / spec.source_width), w - 1) for j in range(spec.source_width)]
        metres = metres[np.ix_(rows, cols)]
    holes = metres == 0
    if spec.camera is not None:
        holes = holes | (metres < np.float32(spec.camera.min_range)) | (metres > np.float32(spec.camera.max_range))
        metres = np.where(holes, np.float32(spec.camera.no_return), metres)
    if spec.hole_filling == "far":
        metres = np.where(holes, np.float32(spec.far), metres)
    elif spec.hole_filling == "inpaint" and holes.any():
        metres = cv2.inpaint(metres, holes.astype(np.uint8), 3, cv2.INPAINT_TELEA)
    top, bottom, left, right = spec.crop
    cropped = metres[top : metres.shape[0] - bottom, left : metres.shape[1] - right]
    clipped = np.clip(cropped, spec.near, spec.far).astype(np.float32)
    resized = cv2.resize(clipped, (spec.width, spec.height), interpolation=INTERPOLATION[spec.interpolation])
    return (resized * np.float32(spec.norm_scale) + np.float32(spec.norm_offset)).astype(np.float32)


@dataclass
class DepthInput:
    """What the policy gets this period. ``array`` is ``(1, stack, height, width)`` float32 (a live view).

    ``age_s``: now minus the capture stamp of the newest frame in ``array`` (inf before the first frame).
    ``latest_age_s``: the same for the newest frame taken from the camera (the delayed stack lags it).
    ``frame_index``: the camera index of the newest frame in ``array`` (-1 before the first).
    """

    array: np.ndarray
    changed: bool
    age_s: float
    latest_age_s: float
    stale: bool
    frame_index: int


class DepthStack:
    """Cadence, delay and H2 stacking over `DepthPipeline` frames (see the module doc)."""

    #: A frame is taken when at least ``(1 - CADENCE_SLACK) / rate_hz`` of camera time passed since the last.
    CADENCE_SLACK = 0.25

    def __init__(self, spec: DepthSpec, pipeline: DepthPipeline | None = None) -> None:
        self.spec = spec
        self.pipeline = pipeline or DepthPipeline(spec)
        self.capacity = spec.stack + spec.delay_frames
        self._ring = np.zeros((self.capacity, spec.height, spec.width), dtype=np.float32)
        self._stamps = np.full(self.capacity, -np.inf)
        self._indices = np.full(self.capacity, -1, dtype=np.int64)
        self._out = np.zeros(spec.input_shape, dtype=np.float32)
        self._next = np.zeros(spec.input_shape, dtype=np.float32)
        self._min_gap_s = (1.0 - self.CADENCE_SLACK) / spec.rate_hz
        self.reset()

    def reset(self) -> None:
        self._head = -1  # ring slot of the newest frame; -1 before the first
        self._last_stamp = -np.inf
        self._last_index = None
        self._stamps[:] = -np.inf
        self._indices[:] = -1
        self._out[:] = 0.0
        self._pending_change = True

    def _slot(self, frames_back: int) -> int:
        return (self._head - frames_back) % self.capacity

    def _accepts(self, frame: DepthFrame) -> bool:
        if self._last_index is not None and frame.index == self._last_index and frame.stamp == self._last_stamp:
            return False  # the same frame again
        if frame.stamp < self._last_stamp:  # camera restarted: start the cadence over
            return True
        return frame.stamp - self._last_stamp >= self._min_gap_s

    def update(self, frame: DepthFrame | None, now: float) -> DepthInput:
        """Offer the camera's latest frame (or None) at process time ``now`` (s); returns the policy's input."""
        changed = self._pending_change
        self._pending_change = False
        if frame is not None and self._accepts(frame):
            self._last_stamp, self._last_index = frame.stamp, frame.index
            net = self.pipeline.preprocess(frame)
            if self._head < 0:
                self._ring[:] = net
                self._stamps[:] = frame.stamp
                self._indices[:] = frame.index
                self._head = 0
            else:
                self._head = (self._head + 1) % self.capacity
                self._ring[self._head] = net
                self._stamps[self._head] = frame.stamp
                self._indices[self._head] = frame.index
            stack, delay = self.spec.stack, self.spec.delay_frames
            for k in range(stack):  # oldest first
                self._out[0, k] = self._ring[self._slot(delay + stack - 1 - k)]
            changed = True
        presented = self._slot(self.spec.delay_frames) if self._head >= 0 else None
        if presented is None:
            age, latest_age, index = float("inf"), float("inf"), -1
        else:
            age = now - float(self._stamps[presented])
            latest_age = now - float(self._stamps[self._head])
            index = int(self._indices[presented])
        stale = not age <= self.spec.max_age_s
        return DepthInput(self._out, changed, age, latest_age, stale, index)

    def upcoming(self) -> np.ndarray | None:
        """The policy input the next taken frame will present (a view of an internal buffer, overwritten by the next
        call), None where that input holds the next frame itself (``delay_frames`` 0) or no frame came yet.

        With ``delay_frames`` d >= 1 a taken frame moves the presented window one slot on: it then ends d frames
        before the new frame, at the newest frame here now, so every frame of it is already in the ring (and the
        new frame's slot, ``stack + d - 1`` back, is not one of them).
        """
        stack, delay = self.spec.stack, self.spec.delay_frames
        if delay == 0 or self._head < 0:
            return None
        for k in range(stack):  # oldest first, as `update` fills the presented stack one frame on
            self._next[0, k] = self._ring[self._slot(delay + stack - 2 - k)]
        return self._next
