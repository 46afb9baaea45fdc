"""SimDepthCamera produces what a RealSense produces: z16 mm z-depth, 0 for no return, 10 Hz of sim time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.realsense.configuration import CameraMount
from hal.sim.camera import CameraErrors, SimDepthCamera
from hal.sim.robot import SimRobot, Spawn
from hal.sim.terrain import Box, Terrain
from hal.types import JointCommand
from pie_deploy.config.profile import load_profile


@pytest.fixture(scope="module")
def profile():
    return load_profile()


def _plane_depth(camera: SimDepthCamera, height: float, pitch_deg: float) -> np.ndarray:
    """Analytic z-depth of the z = 0 plane for a level camera ``height`` m up, pitched down: s = H / (yn cos + sin)."""
    intr = camera.intrinsics
    v = np.arange(intr.height, dtype=np.float64)[:, None] * np.ones((1, intr.width))
    yn = (v - intr.cy) / intr.fy
    th = math.radians(pitch_deg)
    denom = yn * math.cos(th) + math.sin(th)
    with np.errstate(divide="ignore"):
        s = np.where(denom > 0, height / denom, np.inf)
    return np.where(s <= camera.max_range, s, 0.0)


@pytest.mark.parametrize(("width", "height"), [(106, 60), (848, 480)])
def test_flat_floor_matches_the_analytic_plane(profile, width, height):
    robot = SimRobot(profile)
    camera = SimDepthCamera(robot, width, height)
    camera.connect()  # first frame at t = 0: the robot is exactly level at its spawn
    frame = camera.latest()
    assert frame is not None and frame.depth.dtype == np.uint16 and frame.depth.shape == (height, width)
    assert frame.intrinsics.fx == pytest.approx(446.8 * width / 848)
    cam_height = robot.ground_truth().base_pos[2] + profile.camera.mount.position[2]
    expected = _plane_depth(camera, cam_height, profile.camera.mount.pitch_deg)
    measured = frame.metres()
    valid = measured > 0
    assert valid.sum() > 0.5 * valid.size
    np.testing.assert_array_equal(valid, expected > 0)  # no return above the horizon and beyond 10 m
    assert np.abs(measured[valid] - expected[valid]).max() < 0.01
    assert np.abs(measured[valid] - expected[valid]).max() <= 0.0005 + 1e-6  # mm rounding only


def test_box_ahead_at_its_true_distance(profile):
    face_x = 1.45
    terrain = Terrain(boxes=[Box((face_x + 0.05, 0.0, 0.5), (0.05, 1.0, 0.5))])
    robot = SimRobot(profile, terrain)
    level = CameraMount(position=[0.255, 0.0, 0.0725], pitch_deg=0.0)
    camera = SimDepthCamera(robot, 106, 60, true_mount=level)
    depth = camera.capture().metres()
    truth = face_x - (robot.ground_truth().base_pos[0] + 0.255)
    centre = depth[30, 53]
    assert centre == pytest.approx(truth, abs=0.001)
    on_face = np.abs(depth - truth) < 0.002  # a plane facing the camera has one z-depth
    assert on_face.sum() > 0.3 * depth.size
    # displaced 0.1 m along world -x, the camera sees it 0.1 m further away
    shifted = SimDepthCamera(robot, 106, 60, true_mount=level, errors=CameraErrors(displacement_x=0.1))
    assert shifted.capture().metres()[30, 53] == pytest.approx(truth + 0.1, abs=0.001)


def test_camera_turns_with_the_robot(profile):
    terrain = Terrain(boxes=[Box((0.0, 1.55, 0.5), (1.0, 0.05, 0.5))])  # a wall on the robot's left
    robot = SimRobot(profile, terrain, spawn=Spawn("standing", yaw=math.pi / 2))
    level = CameraMount(position=[0.255, 0.0, 0.0725], pitch_deg=0.0)
    depth = SimDepthCamera(robot, 106, 60, true_mount=level).capture().metres()
    assert depth[30, 53] == pytest.approx(1.5 - 0.255, abs=0.001)


def test_robot_never_sees_itself(profile):
    robot = SimRobot(profile)
    inside = CameraMount(position=[0.0, 0.0, 0.0], pitch_deg=60.0)  # in the torso, looking through the legs
    camera = SimDepthCamera(robot, 106, 60, true_mount=inside)
    measured = camera.capture().metres()
    expected = _plane_depth(camera, robot.ground_truth().base_pos[2], 60.0)
    valid = expected > 0
    np.testing.assert_allclose(measured[valid], expected[valid], atol=0.001)


def test_true_mount_differs_from_the_profile(profile):
    robot = SimRobot(profile)
    pitched = CameraMount(position=[0.255, 0.0, 0.0725], pitch_deg=profile.camera.mount.pitch_deg + 3.0)
    nominal = SimDepthCamera(robot).capture().metres()
    tilted_cam = SimDepthCamera(robot, true_mount=pitched)
    tilted = tilted_cam.capture().metres()
    cam_height = robot.ground_truth().base_pos[2] + 0.0725
    expected = _plane_depth(tilted_cam, cam_height, pitched.pitch_deg)
    assert tilted[30, 53] == pytest.approx(expected[30, 53], abs=0.001)
    assert tilted[30, 53] < nominal[30, 53] - 0.05  # looking further down, the floor is closer


def test_ten_hertz_in_sim_time(profile):
    robot = SimRobot(profile)
    camera = SimDepthCamera(robot)
    assert camera.latest() is not None  # a lazy first render even without connect
    camera = SimDepthCamera(robot)
    camera.connect()
    hold = JointCommand.hold(profile.stand.pose_array, 100.0, 2.5)
    stamps, indices = [], []
    for _ in range(25):  # 0.5 s of 50 Hz control
        robot.send(hold)
        frame = camera.latest()
        stamps.append(frame.stamp)
        indices.append(frame.index)
    assert sorted(set(np.round(stamps, 6))) == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    assert sorted(set(indices)) == [0, 1, 2, 3, 4, 5]
    assert all(s <= round(0.02 * (i + 1), 6) < s + 0.1 for i, s in enumerate(stamps))  # fresh within one period
    robot.step(0.35)  # skipped captures are not replayed
    frame = camera.latest()
    assert frame.stamp == pytest.approx(0.85) and frame.index == 6
    robot.send(hold)
    assert camera.latest().index == 6  # next capture at 0.9 s
    robot.reset()  # time starts over: so does the capture schedule
    frame = camera.latest()
    assert frame.stamp == 0.0 and frame.index == 7


def test_noise_errors_are_seeded_and_sized(profile):
    robot = SimRobot(profile)
    clean = SimDepthCamera(robot).capture().metres()
    errors = CameraErrors(depth_noise_std=0.02, salt_pepper_prob=0.05)
    a = SimDepthCamera(robot, errors=errors, seed=4).capture()
    b = SimDepthCamera(robot, errors=errors, seed=4).capture()
    c = SimDepthCamera(robot, errors=errors, seed=5).capture()
    np.testing.assert_array_equal(a.depth, b.depth)
    assert not np.array_equal(a.depth, c.depth)
    noisy = a.metres()
    both = (clean > 0) & (noisy > 0) & (noisy < 9.9)
    assert np.std(noisy[both] - clean[both]) == pytest.approx(0.02, rel=0.15)
    far = np.isclose(noisy, 10.0) & (clean > 0) & (clean < 9.0)
    dropped = (noisy == 0) & (clean > 0)
    assert 0.01 < far.mean() < 0.04 and 0.01 < dropped.mean() < 0.04
    pose = SimDepthCamera(robot, errors=CameraErrors(position_noise=0.02, pitch_noise_deg=2.0), seed=1)
    first, second = pose.capture().depth, pose.capture().depth
    assert not np.array_equal(first, second)  # a new pose error each frame
    with pytest.raises(ValueError):
        CameraErrors(salt_pepper_prob=1.5)


def test_frames_follow_a_real_time_robot(profile):
    import time

    robot = SimRobot(profile, realtime=True)
    camera = SimDepthCamera(robot)
    camera.connect()
    robot.start_realtime()
    try:
        deadline = time.monotonic() + 2.0
        frame = camera.latest()
        while frame.index < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
            frame = camera.latest()
    finally:
        robot.stop_realtime()
    assert frame.index >= 2 and frame.stamp >= 0.2 - 1e-9
    assert (frame.depth > 0).mean() > 0.5
