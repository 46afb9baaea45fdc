"""Camera mount calibration: plane fit and mount recovery on synthetic depth, then on the simulated robot."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hal.geometry import rot_x, rot_y, rot_z, rpy_to_matrix
from hal.realsense.configuration import CameraMount
from hal.sim.model import optical_rotation
from hal.types import CameraIntrinsics, DepthFrame
from pie_deploy.calibrate.camera import (
    backproject,
    check_depth_scale,
    compare_mount,
    estimate_mount,
    fit_plane,
    ground_from_feet,
)
from pie_deploy.calibrate.geometry import pitch_roll_aligning
from pie_deploy.errors import CheckFailed
from tests.support.calibrate import run_calibrate

FOOT_R = 0.022
K = CameraIntrinsics(212, 120, 111.7, 111.7, 106.0, 60.0)


def render_floor(
    mount: CameraMount,
    base_pos: np.ndarray,
    base_rpy: np.ndarray,
    k: CameraIntrinsics = K,
    scale: float = 1.0,
    wall_x: float | None = None,
    noise: float = 0.0,
    seed: int = 0,
) -> DepthFrame:
    """z16 depth (mm) of the floor z = 0 (and optionally a wall x = wall_x) seen by a camera on the base."""
    r_wb = rpy_to_matrix(base_rpy)
    r_wc = r_wb @ optical_rotation(mount)
    c = base_pos + r_wb @ np.asarray(mount.position)
    u, v = np.meshgrid(np.arange(k.width), np.arange(k.height))
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1)  # z = 1: t is depth
    d = rays @ r_wc.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d[..., 2] < -1e-6, -c[2] / d[..., 2], np.inf)
        if wall_x is not None:
            tw = np.where(d[..., 0] > 1e-6, (wall_x - c[0]) / d[..., 0], np.inf)
            t = np.minimum(t, tw)
    t = t + np.random.default_rng(seed).normal(0.0, noise, t.shape)
    mm = np.where(np.isfinite(t) & (t < 8.0), np.round(t * scale * 1000.0), 0)
    return DepthFrame(0.0, mm.astype(np.uint16), k, 0.001)


def feet_in_base(base_pos: np.ndarray, base_rpy: np.ndarray) -> np.ndarray:
    feet_w = np.array([[0.2, 0.15, FOOT_R], [0.2, -0.15, FOOT_R], [-0.2, 0.15, FOOT_R], [-0.2, -0.15, FOOT_R]])
    return (feet_w - base_pos) @ rpy_to_matrix(base_rpy)  # R^T (p - b) for each row


def test_plane_fit_rejects_outliers_and_finds_offset():
    rng = np.random.default_rng(1)
    n = np.array([0.1, -0.95, 0.3])
    n /= np.linalg.norm(n)
    pts = rng.uniform(-2, 2, (3000, 3))
    pts -= np.outer(pts @ n + 0.4, n)  # project onto n.p + 0.4 = 0
    pts += rng.normal(0, 0.002, pts.shape)
    outliers = rng.uniform(-2, 2, (1500, 3))
    plane = fit_plane(np.concatenate([pts, outliers]))
    assert abs(abs(plane.normal @ n) - 1) < 1e-4
    assert plane.offset == pytest.approx(0.4, abs=1e-3)
    assert 0.6 < plane.inlier_fraction < 0.75
    with pytest.raises(ValueError):
        fit_plane(pts[:2])


def test_pitch_roll_aligning_inverts_the_mount():
    for pitch, roll, yaw in [(20, 0, 0), (23.5, -2.0, 0), (-5, 4, 10), (40, 1, -15)]:
        r = rot_z(math.radians(yaw)) @ rot_y(math.radians(pitch)) @ rot_x(math.radians(roll))
        up_base = rpy_to_matrix(np.array([0.03, -0.05, 0.0])).T @ np.array([0.0, 0.0, 1.0])
        up_cam = r.T @ up_base
        p, q = pitch_roll_aligning(up_cam, up_base, yaw)
        assert p == pytest.approx(pitch, abs=1e-9) and q == pytest.approx(roll, abs=1e-9)


def test_ground_from_feet_gives_base_height_and_tilt():
    base_pos, rpy = np.array([0.01, 0.0, 0.31]), np.array([0.02, -0.04, 0.3])
    up, h = ground_from_feet(feet_in_base(base_pos, rpy), FOOT_R)
    assert h == pytest.approx(0.31, abs=1e-9)
    np.testing.assert_allclose(up, rpy_to_matrix(rpy).T @ [0, 0, 1], atol=1e-9)


@pytest.mark.parametrize("rpy", [(0.0, 0.0, 0.0), (0.03, -0.02, 0.7)])
def test_mount_pitched_3_deg_more_than_profile_is_recovered(rpy):
    profile = CameraMount([0.255, 0.0, 0.0725], 20.0)
    true = CameraMount([0.255, 0.0, 0.0725], 23.0, roll_deg=0.4)
    base_pos, base_rpy = np.array([0.0, 0.0, 0.30]), np.array(rpy)
    frames = [render_floor(true, base_pos, base_rpy, noise=0.003, seed=s) for s in range(3)]
    feet = feet_in_base(base_pos, base_rpy)
    est = estimate_mount(frames, [np.zeros(12)] * 3, lambda q: feet, FOOT_R, profile)
    assert est.mount.pitch_deg == pytest.approx(23.0, abs=0.2)
    assert est.mount.roll_deg == pytest.approx(0.4, abs=0.3)
    assert est.mount.position[2] == pytest.approx(0.0725, abs=0.005)
    assert est.base_height == pytest.approx(0.30, abs=1e-6)
    findings = {(f.name, f.source): f for f in compare_mount(est.mount, profile, 20.0, 1.0, [0.255, 0, 0.0725], 0.01)}
    assert not findings[("pitch", "profile")].ok and not findings[("pitch", "policy trained")].ok
    assert findings[("height", "profile")].ok


def test_camera_higher_than_profile_is_measured():
    profile = CameraMount([0.255, 0.0, 0.0725], 20.0)
    true = CameraMount([0.255, 0.0, 0.1000], 20.0)
    base_pos, rpy = np.array([0.0, 0.0, 0.28]), np.zeros(3)
    est = estimate_mount(
        [render_floor(true, base_pos, rpy)], [np.zeros(12)], lambda q: feet_in_base(base_pos, rpy), FOOT_R, profile
    )
    assert est.mount.position[2] == pytest.approx(0.1, abs=0.003)
    assert est.camera_height_above_ground == pytest.approx(0.38, abs=0.003)


def test_no_floor_in_view_is_an_error():
    feet = feet_in_base(np.array([0, 0, 0.3]), np.zeros(3))
    empty = DepthFrame(0.0, np.zeros((K.height, K.width), np.uint16), K)
    with pytest.raises(ValueError):
        estimate_mount([empty], [np.zeros(12)], lambda q: feet, FOOT_R, CameraMount([0.255, 0, 0.07], 20.0))
    # a wall close in front fills the view: no floor within the expected orientation
    wall = render_floor(CameraMount([0.255, 0, 0.07], 0.0), np.array([0, 0, 0.3]), np.zeros(3), wall_x=0.6)
    with pytest.raises(ValueError, match="floor"):
        estimate_mount([wall], [np.zeros(12)], lambda q: feet, FOOT_R, CameraMount([0.255, 0, 0.07], 0.0))


def test_depth_scale_check_against_a_box_face():
    mount = CameraMount([0.255, 0.0, 0.0725], 20.0)
    base_pos, rpy = np.array([0.0, 0.0, 0.3]), np.zeros(3)
    camera_x = 0.255
    for scale in (1.0, 1.05):
        frame = render_floor(mount, base_pos, rpy, scale=scale, wall_x=camera_x + 0.8)
        pts = backproject(frame)
        up_optical = optical_rotation(CameraMount([0, 0, 0], 20.0)).T @ [0, 0, 1]
        assert abs(fit_plane(pts).normal @ up_optical) < 0.1  # the wall fills more of the image than the floor
        ground = fit_plane(pts, prior_normal=up_optical)
        assert ground.normal @ up_optical > 0.999  # with the prior, the floor is found
        check = check_depth_scale(pts, ground, known_distance=0.8)
        assert check.ratio == pytest.approx(scale, abs=0.01)


# --- on the simulated robot, through the JointBus / DepthCamera interfaces ----------------------------------------


def sim_mount(pitch_error: float = 0.0, height_error: float = 0.0, roll_error: float = 0.0, errors=None):
    from hal.sim.camera import SimDepthCamera
    from hal.sim.robot import SimRobot
    from pie_deploy.calibrate.camera import calibrate_camera
    from pie_deploy.config.profile import load_profile

    prof = load_profile()
    m = prof.camera.mount
    true = CameraMount(
        [m.position[0], m.position[1], m.position[2] + height_error],
        m.pitch_deg + pitch_error,
        roll_deg=m.roll_deg + roll_error,
    )
    robot = SimRobot(prof, spawn="standing")
    camera = SimDepthCamera(robot, 212, 120, true_mount=true, errors=errors)
    with robot, camera:
        est = calibrate_camera(robot, camera, robot.clock, m, prof.stand.kp, prof.stand.kd, frames=3)
    return est, true


def test_sim_camera_pitched_3_deg_more_than_profile():
    est, true = sim_mount(pitch_error=3.0)
    assert est.mount.pitch_deg == pytest.approx(true.pitch_deg, abs=0.5)
    assert est.mount.position[2] == pytest.approx(true.position[2], abs=0.01)
    assert abs(est.mount.pitch_deg - 20.0) > 2.5  # the profile's 20 deg is not simply echoed back


def test_sim_camera_pitch_error_recovered_through_depth_noise_and_salt_and_pepper():
    from hal.sim.camera import CameraErrors

    est, true = sim_mount(pitch_error=3.0, errors=CameraErrors(depth_noise_std=0.01, salt_pepper_prob=0.05))
    assert est.mount.pitch_deg == pytest.approx(true.pitch_deg, abs=0.5)
    assert est.mount.position[2] == pytest.approx(true.position[2], abs=0.01)
    assert est.plane.inlier_fraction < 0.97  # the outliers were there, and rejected


def test_sim_camera_higher_and_rolled():
    est, true = sim_mount(pitch_error=-2.0, height_error=0.03, roll_error=1.5)
    assert est.mount.pitch_deg == pytest.approx(true.pitch_deg, abs=0.5)
    assert est.mount.roll_deg == pytest.approx(true.roll_deg, abs=0.5)
    assert est.mount.position[2] == pytest.approx(true.position[2], abs=0.01)


def test_cli_camera_writes_the_mount_and_fails_outside_the_trained_range(tmp_path):
    from pie_deploy.config.profile import load_profile

    out = tmp_path / "robot.yaml"
    res = run_calibrate(
        [
            "camera",
            "--yes",
            "--out",
            str(out),
            "--frames",
            "2",
            "--sim-pitch-error",
            "3",
            "--policy",
            "policies/pie_reference.onnx",
            "--json",
        ]
    )
    assert isinstance(res.exception, CheckFailed), res.output
    doc = json.loads(res.stdout[res.stdout.index("{") :])  # --json: printed before the failed check exits 1
    assert doc["passed"] is False and "pitch" in doc["failure"] and doc["written"] == str(out)
    assert doc["mount"]["pitch_deg"] == pytest.approx(23.0, abs=0.5)
    assert [f["ok"] for f in doc["findings"] if f["name"] == "pitch" and f["source"] == "policy trained"] == [False]
    assert "policy trained" in res.output and "OUT OF RANGE" in res.output
    assert "outside the range the policy was trained on: pitch" in str(res.exception)
    prof = load_profile(out)  # the measured truth is written even though the check fails
    assert prof.camera.mount.pitch_deg == pytest.approx(23.0, abs=0.5)
    args = ["camera", "--yes", "--out", str(out), "--frames", "2", "--policy", "policies/pie_reference.onnx"]
    res = run_calibrate(args)
    assert res.exit_code == 0, res.output
    assert load_profile(out).camera.mount.pitch_deg == pytest.approx(20.0, abs=0.5)


def test_cli_camera_depth_scale_against_a_box(tmp_path):
    out = tmp_path / "robot.yaml"
    ok = run_calibrate(["camera", "--yes", "--no-write", "--frames", "1", "--box-distance", "0.8"])
    assert ok.exit_code == 0, ok.output
    assert "(ratio 1.00" in ok.output
    bad = run_calibrate(
        ["camera", "--yes", "--out", str(out), "--frames", "1", "--box-distance", "0.8", "--sim-depth-scale", "1.06"]
    )
    assert isinstance(bad.exception, CheckFailed), bad.output
    assert "depth scale off by +6.0%" in str(bad.exception)
    assert not out.exists()  # a scaled floor gives a wrong mount: nothing written


def test_cli_camera_bad_input_is_one_line(tmp_path):
    res = run_calibrate(["camera", "--robot", "spot", "--out", str(tmp_path / "x.yaml")])
    assert res.exit_code == 2 and "'spot' is not one of 'sim', 'lite3'" in res.output
    assert not (tmp_path / "x.yaml").exists()
