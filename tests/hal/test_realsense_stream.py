"""Depth frames over a local TCP socket into librealsense's software device, read by the real RealSense driver."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

pytest.importorskip("pyrealsense2")

from hal.base import DepthCamera
from hal.errors import UserError
from hal.realsense.stream import DepthFrameServer, StreamedRealSense, encode_frame, read_frame
from hal.types import CameraIntrinsics, DepthFrame
from pie_deploy.config.profile import load_profile

CAMERA = load_profile().camera
INTR = CameraIntrinsics(106, 60, 55.8, 55.8, 53.0, 30.0)


class CountingCamera(DepthCamera):
    """A camera whose frame k, due every ``period`` s of wall time, has every pixel = 1000 + k (mm)."""

    def __init__(self, period: float = 0.1) -> None:
        self.period = period
        self.t0 = time.monotonic()

    def connect(self) -> None:
        self.t0 = time.monotonic()

    def latest(self) -> DepthFrame | None:
        k = int((time.monotonic() - self.t0) / self.period)
        depth = np.full((INTR.height, INTR.width), 1000 + k, dtype=np.uint16)
        depth[0, 0] = k  # a pixel that differs, to see the row-major layout survive
        return DepthFrame(stamp=5.0 + k * self.period, depth=depth, intrinsics=INTR, index=k)

    def disconnect(self) -> None:
        pass


def test_the_wire_format_round_trips() -> None:
    a, b = socket.socketpair()
    frame = CountingCamera().latest()
    assert frame is not None
    a.sendall(encode_frame(frame, 10.0))
    a.close()
    fields, pixels = read_frame(b)
    assert fields[1:4] == (106, 60, frame.index) and fields[4] == pytest.approx(frame.stamp * 1e3)
    assert fields[-1] == pytest.approx(10.0)
    np.testing.assert_array_equal(pixels, frame.depth)
    assert read_frame(b) is None  # closed: the end, not an error
    b.close()


def test_streamed_frames_run_through_the_realsense_driver() -> None:
    server = DepthFrameServer(CountingCamera(), rate_hz=10.0).start()
    host, port = server.address
    camera = StreamedRealSense(CAMERA, host, port, width=106, height=60, fps=10)
    try:
        camera.connect()  # blocks until the driver has its first frame
        first = camera.latest()
        assert first is not None
        deadline = time.monotonic() + 3.0
        while camera.latest().index < first.index + 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        frame = camera.latest()
    finally:
        camera.disconnect()
        server.stop()
    assert frame.index >= first.index + 3  # new frames keep coming at 10 Hz
    assert frame.depth.shape == (60, 106) and frame.depth.dtype == np.uint16
    assert frame.depth[1, 1] == 1000 + frame.index and frame.depth[0, 0] == frame.index
    assert frame.intrinsics.fx == pytest.approx(55.8) and frame.depth_scale == pytest.approx(0.001)
    assert abs(frame.stamp - time.monotonic()) < 1.0  # the device clock is mapped onto this process's clock
    assert camera.error is None


def test_a_stream_of_another_resolution_is_refused_in_one_line() -> None:
    server = DepthFrameServer(CountingCamera(), rate_hz=10.0).start()
    camera = StreamedRealSense(CAMERA, *server.address, width=848, height=480, fps=10)
    try:
        with pytest.raises(UserError, match="offers no z16 depth stream 848x480@10") as exc:
            camera.connect()
        assert "\n" not in str(exc.value) and "106x60@10" in str(exc.value)
    finally:
        camera.disconnect()
        server.stop()


def test_no_stream_is_one_line_naming_the_fake_robot() -> None:
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    with pytest.raises(UserError, match=f"no fake camera stream on 127.0.0.1:{port}.*fake-robot") as exc:
        StreamedRealSense(CAMERA, "127.0.0.1", port, width=106, height=60, fps=10, connect_timeout_s=0.5).connect()
    assert "\n" not in str(exc.value)
