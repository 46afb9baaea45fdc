"""SimDepthCamera: RealSense-like z16 depth frames from a :class:`~hal.sim.robot.SimRobot`, by ray casting.

Each frame casts one ray per pixel from the camera's optical centre with ``mujoco.mj_multiRay`` against the terrain
only (a terrain-only copy of the scene, :func:`~hal.sim.model.build_terrain_model`: the robot never sees itself).
Pixel (u, v) looks along the pinhole direction ((u - cx) / fx, (v - cy) / fy, 1) in the optical frame (x right,
y down, z forward); the stored value is the z-depth (distance along the optical axis, as a RealSense reports), in
units of ``depth_scale`` m (1 mm), and 0 where nothing was hit within ``max_range`` or closer than ``min_range``.
Ray directions are computed once.

Timing: frames are captured at ``rate_hz`` (10 Hz) of simulated time. :meth:`latest` renders lazily: when the robot's
clock has crossed the next capture time it renders the scene as it is now and stamps the frame with the simulated
time of that render. Headless: no OpenGL.

The pose comes from the robot's torso and a mount (by default the profile's; ``true_mount`` lets a test give the
camera a pose the profile does not know, e.g. pitched 3 deg more). :class:`CameraErrors` adds the PIE paper's camera
errors, seeded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from hal.base import DepthCamera
from hal.realsense.configuration import CameraMount
from hal.sim.model import build_terrain_model, optical_rotation
from hal.sim.robot import SimRobot
from hal.sim.terrain import Terrain
from hal.types import CameraIntrinsics, DepthFrame


@dataclass(frozen=True)
class CameraErrors:
    """Camera imperfections (defaults: none). Per frame: the camera sits ``displacement_x`` m behind its true
    position along world -x, plus uniform noise up to ``position_noise`` m per axis; its pitch gets uniform noise up
    to ``pitch_noise_deg``. Per pixel: Gaussian depth noise of ``depth_noise_std`` m, and with probability
    ``salt_pepper_prob`` the pixel is replaced by 0 (dropout) or by the far range, half and half."""

    displacement_x: float = 0.0
    position_noise: float = 0.0
    pitch_noise_deg: float = 0.0
    depth_noise_std: float = 0.0
    salt_pepper_prob: float = 0.0

    def __post_init__(self) -> None:
        for name in ("position_noise", "pitch_noise_deg", "depth_noise_std"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")
        if not 0 <= self.salt_pepper_prob <= 1:
            raise ValueError("salt_pepper_prob must be within [0, 1]")


def pixel_rays(intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Unit ray directions (H*W, 3) in the optical frame, row-major, and each ray's cosine to the optical axis."""
    u = np.arange(intrinsics.width, dtype=np.float64)
    v = np.arange(intrinsics.height, dtype=np.float64)
    uu, vv = np.meshgrid(u, v)
    dirs = np.stack(
        [(uu - intrinsics.cx) / intrinsics.fx, (vv - intrinsics.cy) / intrinsics.fy, np.ones_like(uu)], axis=-1
    ).reshape(-1, 3)
    norm = np.linalg.norm(dirs, axis=1)
    return dirs / norm[:, None], 1.0 / norm


class DepthRenderer:
    """The ray caster behind :class:`SimDepthCamera`, for any pose: one z16 frame of ``terrain`` as seen from a base
    pose through ``camera`` (the profile's camera group: intrinsics scaled to ``width`` x ``height``, mount, depth
    scale and ranges), with ``errors`` drawn from ``seed``. The training environment renders each robot's terrain
    with one of these, so the policy trains on the pixels the trials show it."""

    def __init__(
        self,
        camera: Any,
        terrain: Terrain | None,
        width: int = 106,
        height: int = 60,
        *,
        true_mount: CameraMount | None = None,
        errors: CameraErrors | None = None,
        seed: int = 0,
        min_range: float | None = None,
        max_range: float | None = None,
    ) -> None:
        intr = camera.intrinsics.scaled(width, height)
        self.intrinsics = CameraIntrinsics(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
        self.mount = true_mount or camera.mount
        self.errors = errors or CameraErrors()
        self.depth_scale = camera.depth_scale
        self.min_range = camera.min_range if min_range is None else min_range
        self.max_range = camera.max_range if max_range is None else max_range
        self._rng = np.random.default_rng(seed)
        self._rays_optical, self._cos = pixel_rays(self.intrinsics)
        n = self._rays_optical.shape[0]
        self._vec = np.empty((n, 3))
        self._dist = np.empty(n)
        self._geomid = np.empty(n, dtype=np.int32)
        # Rays go against a terrain-only model (terrain is static): the robot's geoms are never seen nor tested.
        self._ray_model = build_terrain_model(terrain)
        self._ray_data = mujoco.MjData(self._ray_model)
        mujoco.mj_forward(self._ray_model, self._ray_data)
        self._index = 0

    def render(self, base_pos: np.ndarray, base_rot: np.ndarray, stamp: float) -> DepthFrame:
        """The frame seen from the torso at ``base_pos`` (m, world) with rotation ``base_rot`` (base to world),
        stamped ``stamp`` (s); frame indices count up from 0."""
        err, rng = self.errors, self._rng
        mount = self.mount
        if err.pitch_noise_deg:
            mount = CameraMount(
                position=list(mount.position),
                pitch_deg=mount.pitch_deg + rng.uniform(-err.pitch_noise_deg, err.pitch_noise_deg),
                roll_deg=mount.roll_deg,
                yaw_deg=mount.yaw_deg,
            )
        origin = base_pos + base_rot @ np.asarray(mount.position)
        origin[0] -= err.displacement_x
        if err.position_noise:
            origin += rng.uniform(-err.position_noise, err.position_noise, 3)
        rot = base_rot @ optical_rotation(mount)
        np.matmul(self._rays_optical, rot.T, out=self._vec)
        n = self._dist.shape[0]
        mujoco.mj_multiRay(
            self._ray_model, self._ray_data, origin, self._vec.reshape(-1), None, 1, -1, self._geomid, self._dist,
            None, n, self.max_range / float(self._cos.min()),
        )  # fmt: skip
        z = self._dist * self._cos
        z[self._geomid < 0] = 0.0
        if err.depth_noise_std:
            hit = z > 0
            z[hit] += rng.normal(0.0, err.depth_noise_std, int(hit.sum()))
        invalid = (z < self.min_range) | (z > self.max_range)
        z[invalid] = 0.0
        if err.salt_pepper_prob:
            flip = rng.random(n) < err.salt_pepper_prob
            salt = rng.random(n) < 0.5
            z[flip & salt] = self.max_range
            z[flip & ~salt] = 0.0
        depth = np.rint(z / self.depth_scale).astype(np.uint16).reshape(self.intrinsics.height, self.intrinsics.width)
        frame = DepthFrame(
            stamp=stamp,
            depth=depth,
            intrinsics=self.intrinsics,
            depth_scale=self.depth_scale,
            index=self._index,
        )
        self._index += 1
        return frame


class SimDepthCamera(DepthCamera):
    """Depth camera on ``robot``; ``width`` x ``height`` pixels with the profile's intrinsics scaled to that size.
    ``options`` are :class:`DepthRenderer`'s keywords (``true_mount``, ``errors``, ``seed``, ``min_range``,
    ``max_range``)."""

    def __init__(
        self, robot: SimRobot, width: int = 106, height: int = 60, *, rate_hz: float = 10.0, **options: Any
    ) -> None:
        self.robot = robot
        self.renderer = DepthRenderer(robot.profile.camera, robot.terrain, width, height, **options)
        r = self.renderer
        self.intrinsics, self.mount, self.errors, self.depth_scale = r.intrinsics, r.mount, r.errors, r.depth_scale
        self.min_range, self.max_range = r.min_range, r.max_range
        self.period = 1.0 / rate_hz
        self._latest: DepthFrame | None = None
        self._next_capture = 0.0
        self._connected = False

    # ------------------------------------------------------------------------------------------- DepthCamera
    def connect(self) -> None:
        """Captures the first frame at the current simulated time (never blocks)."""
        self._connected = True
        self._next_capture = self.robot.clock.now()
        self.latest()

    def disconnect(self) -> None:
        self._connected = False

    def latest(self) -> DepthFrame | None:
        """The newest frame; renders one first if simulated time reached the next capture time."""
        now = self.robot.clock.now()
        if self._latest is not None and now < self._latest.stamp:  # the robot was reset: start the schedule over
            self._next_capture = now
        if now + 1e-9 >= self._next_capture:
            self._latest = self.capture()
            # keep the 10 Hz phase; skip captures that simulated time has already passed
            missed = math.floor((now - self._next_capture) / self.period + 1e-9)
            self._next_capture += (missed + 1) * self.period
        return self._latest

    # ------------------------------------------------------------------------------------------- rendering
    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(optical centre (3,), rotation (3, 3) with columns right, down, forward) in the world, without errors."""
        base_pos, base_rot = self.robot.base_pose()
        return base_pos + base_rot @ np.asarray(self.mount.position), base_rot @ optical_rotation(self.mount)

    def capture(self) -> DepthFrame:
        """Render a frame now (ignoring the capture schedule), stamped with the current simulated time."""
        with self.robot.lock:  # only the pose and the time: rays go against the terrain's own model, lock-free,
            base_pos, base_rot = self.robot.base_pose()  # so a real-time physics thread is never held up
            stamp = self.robot.clock.now()
        return self.renderer.render(base_pos, base_rot, stamp)
