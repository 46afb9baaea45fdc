"""RealSense driver through librealsense's software device: the real frame path, filters and time mapping."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest

rs = pytest.importorskip("pyrealsense2")

from hal.realsense.camera import RealSenseCamera, TimestampMapper, select_device  # noqa: E402
from hal.realsense.configuration import CameraFilters  # noqa: E402
from pie_deploy.config.profile import load_profile  # noqa: E402
from pie_deploy.control.depth import DepthStack  # noqa: E402
from pie_deploy.errors import UserError  # noqa: E402
from pie_deploy.policy.card import DepthSpec  # noqa: E402

CAMERA = load_profile().camera
W, H = 848, 480


class ManualClock:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline: float) -> None:
        return None


class SoftwareCamera:
    """A software D435i: one depth sensor with z16 streams at 848x480 and 424x240, 30 fps."""

    def __init__(self, serial: str = "SW0001") -> None:
        self.device = rs.software_device()
        self.device.register_info(rs.camera_info.serial_number, serial)
        self.device.register_info(rs.camera_info.name, "Software D435i")
        self.sensor = self.device.add_sensor("Stereo Module")
        self.profiles = {}
        for uid, (w, h) in enumerate([(W, H), (424, 240)]):
            intr = rs.intrinsics()
            intr.width, intr.height = w, h
            intr.fx = intr.fy = 446.8 * w / W
            intr.ppx, intr.ppy = w / 2, h / 2
            intr.model = rs.distortion.none
            intr.coeffs = [0.0] * 5
            vs = rs.video_stream()
            vs.type, vs.index, vs.uid = rs.stream.depth, 0, uid
            vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = w, h, 30, 2, rs.format.z16
            vs.intrinsics = intr
            self.profiles[(w, h)] = self.sensor.add_video_stream(vs).as_video_stream_profile()
        self.sensor.add_read_only_option(rs.option.depth_units, 0.001)
        self._keep = []

    def inject(self, image: np.ndarray, device_ms: float, number: int) -> None:
        frame = rs.software_video_frame()
        pixels = np.ascontiguousarray(image, dtype=np.uint16)
        self._keep = [pixels]  # the pixels must outlive the call
        frame.pixels = pixels
        frame.stride = pixels.shape[1] * 2
        frame.bpp = 2
        frame.timestamp = device_ms
        frame.domain = rs.timestamp_domain.hardware_clock
        frame.frame_number = number
        frame.profile = self.profiles[(pixels.shape[1], pixels.shape[0])]
        self.sensor.on_video_frame(frame)


def wait_for(camera: RealSenseCamera, index: int, timeout_s: float = 2.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        frame = camera.latest()
        if frame is not None and frame.index == index:
            return frame
        time.sleep(0.002)
    raise AssertionError(f"frame {index} did not arrive")


def _image(k: int = 0) -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W]
    return (500 + xx + 2 * yy + k).astype(np.uint16)


def test_frames_arrive_with_pixels_intrinsics_and_mapped_stamps() -> None:
    sw = SoftwareCamera()
    clock = ManualClock(100.0)
    camera = RealSenseCamera(CAMERA, clock=clock, device=sw.device)

    # connect blocks until the first frame: inject it from a helper thread once streaming started
    def first() -> None:
        time.sleep(0.2)
        sw.inject(_image(0), device_ms=5000.0, number=0)

    threading.Thread(target=first, daemon=True).start()
    with camera:
        f0 = wait_for(camera, 0)
        np.testing.assert_array_equal(f0.depth, _image(0))
        assert f0.depth.shape == (H, W) and f0.depth.dtype == np.uint16
        assert f0.intrinsics.width == W and f0.intrinsics.fx == pytest.approx(446.8, rel=1e-5)
        assert f0.depth_scale == pytest.approx(0.001)
        assert f0.stamp == pytest.approx(100.0)  # first frame: offset = arrival - device time
        # later frames: arrival latency 12, 4, 9 ms over a 33 ms device cadence
        arrivals = [(1, 5033.0, 100.033 + 0.012), (2, 5066.0, 100.066 + 0.004), (3, 5099.0, 100.099 + 0.009)]
        stamps = []
        for number, dev_ms, arrival in arrivals:
            clock.t = arrival
            sw.inject(_image(number), dev_ms, number)
            stamps.append(wait_for(camera, number).stamp)
        # the offset is the smallest latency seen (frame 0 set 0 ms): stamps follow the device clock exactly
        np.testing.assert_allclose(stamps, [100.033, 100.066, 100.099], atol=1e-9)
        assert camera.frames_received == 4
    assert camera._thread is None  # disconnected on exit


def test_filters_run_on_the_librealsense_path() -> None:
    sw = SoftwareCamera()
    filters = CameraFilters(decimation=2, spatial=True, temporal=True, hole_filling=True)
    camera = RealSenseCamera(dataclasses.replace(CAMERA, filters=filters), clock=ManualClock(), device=sw.device)
    image = np.full((H, W), 1500, dtype=np.uint16)
    image[100:140, 200:260] = 0  # a hole the hole-filling filter closes
    threading.Thread(target=lambda: (time.sleep(0.2), sw.inject(image, 1000.0, 0)), daemon=True).start()
    with camera:
        f = wait_for(camera, 0)
        assert f.depth.shape == (H // 2, W // 2)  # decimation 2
        assert f.intrinsics.width == W // 2 and f.intrinsics.fx == pytest.approx(223.4, rel=1e-4)
        assert np.count_nonzero(f.depth == 0) == 0  # holes filled
        assert abs(int(np.median(f.depth)) - 1500) <= 2  # plane preserved through disparity round trip


def test_camera_frames_feed_the_depth_pipeline() -> None:
    """Camera image (848x480, mm) -> DepthStack -> the card's 58x87 input, stamped by the mapped device time."""
    sw = SoftwareCamera()
    clock = ManualClock(20.0)
    camera = RealSenseCamera(CAMERA, clock=clock, device=sw.device)
    image = np.full((H, W), 1500, dtype=np.uint16)  # 1.5 m everywhere -> 1.5 / 2 - 0.5 = 0.25
    threading.Thread(target=lambda: (time.sleep(0.2), sw.inject(image, 0.0, 0)), daemon=True).start()
    stack = DepthStack(DepthSpec())
    with camera:
        inp = stack.update(wait_for(camera, 0), now=20.05)
        assert inp.array.shape == (1, 2, 58, 87) and not inp.stale
        np.testing.assert_allclose(inp.array, 0.25, atol=1e-6)
        assert inp.age_s == pytest.approx(0.05)
        clock.t = 20.1
        sw.inject(np.full((H, W), 500, dtype=np.uint16), 100.0, 1)
        inp = stack.update(wait_for(camera, 1), now=20.12)
        assert inp.changed and inp.frame_index == 0  # delay 1: the previous frame is presented
        assert inp.latest_age_s == pytest.approx(0.02)


def test_stream_configuration_selects_resolution() -> None:
    sw = SoftwareCamera()
    camera = RealSenseCamera(CAMERA, width=424, height=240, fps=30, clock=ManualClock(), device=sw.device)
    small = np.full((240, 424), 800, dtype=np.uint16)
    threading.Thread(target=lambda: (time.sleep(0.2), sw.inject(small, 10.0, 7)), daemon=True).start()
    with camera:
        f = wait_for(camera, 7)
        assert f.depth.shape == (240, 424)
    with pytest.raises(UserError, match=r"no z16 depth stream 640x480@30 \(offered: 848x480@30, 424x240@30\)"):
        RealSenseCamera(CAMERA, width=640, height=480, device=SoftwareCamera().device).connect()


def test_no_frame_and_no_device_are_one_line_errors() -> None:
    camera = RealSenseCamera(CAMERA, device=SoftwareCamera().device, connect_timeout_s=0.3)
    with pytest.raises(UserError, match=r"sent no depth frame within 0\.3 s") as exc:
        camera.connect()
    assert "\n" not in str(exc.value)
    with pytest.raises(UserError, match="no RealSense camera found"):
        select_device([], "")
    dev = SoftwareCamera("ABC").device
    assert select_device([dev], "ABC") is dev
    with pytest.raises(UserError, match=r"no RealSense camera with serial XYZ \(connected: ABC\)"):
        select_device([dev], "XYZ")
    # discovery on this machine (no camera attached): the one-line error, nothing else
    if len(rs.context().query_devices()) == 0:
        with pytest.raises(UserError, match="no RealSense camera found"):
            RealSenseCamera(CAMERA).connect()


def test_timestamp_mapper_min_latency_and_reset() -> None:
    m = TimestampMapper(window=3)
    assert m.map(1000.0, 50.010) == pytest.approx(50.010)
    assert m.map(1100.0, 50.105) == pytest.approx(50.105)  # smaller latency: offset moves down
    assert m.map(1200.0, 50.230) == pytest.approx(50.205)  # late arrival: stamp keeps the device cadence
    assert m.map(1300.0, 50.320) == pytest.approx(50.305)  # offsets seen: 10, 5, 30, 20 ms
    assert m.map(1400.0, 50.420) == pytest.approx(50.420)  # window of 3 forgot the 5 ms latency (now 20 ms)
    assert m.map(10.0, 51.0) == pytest.approx(51.0) and m.resets == 1  # device clock restarted
