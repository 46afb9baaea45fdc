"""SimDepthCamera: RealSense-like z16 depth frames from a `SimRobot`, by ray casting.

Each frame casts one ray per pixel from the camera's optical centre with ``mujoco.mj_multiRay`` against the terrain
only (a terrain-only copy of the scene, `build_terrain_model`: the robot never sees itself).
Pixel (u, v) looks along the pinhole direction ((u - cx) / fx, (v - cy) / fy, 1) in the optical frame (x right,
y down, z forward); the stored value is the z-depth (distance along the optical axis, as a RealSense reports), in
units of ``depth_scale`` m (1 mm), and 0 where nothing was hit within ``max_range`` or closer than ``min_range``.
Ray directions are computed once.

Timing: frames are captured at ``rate_hz`` (10 Hz) of simulated time. `latest` renders lazily: when the robot's
clock has crossed the next capture time it renders the scene as it is now and stamps the frame with the simulated
time of that render. Headless: no OpenGL.

The pose comes from the robot's torso and a mount (by default the profile's; ``true_mount`` lets a test give the
camera a pose the profile does not know, e.g. pitched 3 deg more). `CameraErrors` adds the PIE paper's camera
errors, seeded.
"""

from __future__ import annotations

import copy
import functools
import math
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from hal.base import DepthCamera
from hal.realsense.configuration import CameraMount
from hal.sim.model import (
    MJ_MINVAL,
    TERRAIN_GROUP,
    build_terrain_model,
    infinite_level_visible_plane,
    optical_rotation,
)
from hal.sim.robot import SimRobot
from hal.sim.terrain import Terrain
from hal.types import CameraIntrinsics, DepthFrame

if TYPE_CHECKING:
    from hal.sim.grid_caster import GridCaster


@dataclass(frozen=True)
class CameraErrors:
    """Camera imperfections (defaults: none). Per frame: the camera sits ``displacement_x`` m behind its true
    position along world -x, plus uniform noise up to ``position_noise`` m per axis; its pitch gets uniform noise up
    to ``pitch_noise_deg``. Per pixel: Gaussian depth noise of ``depth_noise_std`` m, and with probability
    ``salt_pepper_prob`` the pixel is replaced by 0 (dropout) or by the far range, half and half. ``realsense``: the
    stereo camera's own errors (`RealSenseModel`, the D435's figures) with its noise RMS times this factor;
    0 (the default, every existing suite) is the ideal camera."""

    displacement_x: float = 0.0
    position_noise: float = 0.0
    pitch_noise_deg: float = 0.0
    depth_noise_std: float = 0.0
    salt_pepper_prob: float = 0.0
    realsense: float = 0.0

    def __post_init__(self) -> None:
        for name in ("position_noise", "pitch_noise_deg", "depth_noise_std", "realsense"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")
        if not 0 <= self.salt_pepper_prob <= 1:
            raise ValueError("salt_pepper_prob must be within [0, 1]")


@dataclass(frozen=True)
class RealSenseModel:
    """What an active-stereo RealSense D435 does to a depth image that an ideal ray caster does not (on at
    ``CameraErrors.realsense > 0``). Depth is measured from the left imager; the right one sits ``baseline_m`` to
    its right (+x of the optical frame). Per frame, in this order:

    * **Stereo shadow and the invalid band.** A pixel is invalid when the right imager cannot see its point: its
      column in the right image, ``u - fx * baseline / z``, lies left of the image (the band along the left edge)
      or at or left of the right-image column of a nearer point farther right in its row (the background just left
      of a near edge, hidden from the right imager by it). ``fx`` is the rendered image's focal length.
    * **Discontinuities.** A pixel whose depth differs from a 4-neighbour's by more than ``edge_jump`` of its own
      depth is invalid: the matcher's window straddles two surfaces (the D4xx's second-peak and texture thresholds
      reject such matches; the fraction is this model's choice, not an Intel figure).
    * **Noise.** Gaussian z noise of RMS ``z**2 * subpixel / (f * baseline)`` (Intel's depth RMS error formula, in
      the D400 tuning white paper "Tuning depth cameras for best performance"), ``f`` the sensor's focal length at
      its native resolution in pixels (the profile's ``fx``, 446.8 px at 848x480) and ``subpixel`` Intel's typical
      0.08: 3.6 mm at 1 m, 14 mm at 2 m.
    * **Minimum range.** Depth below ``min_z_m`` is invalid: MinZ = f * baseline / 126 (the disparity search range
      of 126 at disparity shift 0, the tuning guide's formula), 0.177 m at 848x480.

    Baseline 50 mm: the D435 datasheet. Invalid pixels are 0 (no return), as the camera reports them."""

    baseline_m: float = 0.050
    subpixel: float = 0.08
    edge_jump: float = 0.10
    disparities: int = 126

    def min_z_m(self, native_fx: float) -> float:
        return native_fx * self.baseline_m / self.disparities

    def apply(self, z: np.ndarray, fx: float, native_fx: float, scale: float, rng: np.random.Generator) -> None:
        """Apply the model in place to ``z`` (H, W) m (0 = no return); ``fx`` the image's focal length (px),
        ``native_fx`` the sensor's; noise RMS times ``scale``."""
        w = z.shape[1]
        valid = z > 0
        # stereo shadow: right-image column of each pixel; hidden if a pixel farther right maps at or left of it
        cols = np.arange(w, dtype=np.float64)[None, :]
        with np.errstate(divide="ignore"):
            right = np.where(valid, cols - fx * self.baseline_m / np.where(valid, z, 1.0), np.inf)
        ahead = np.minimum.accumulate(right[:, ::-1], axis=1)[:, ::-1]  # min over this pixel and those to its right
        hidden_by = np.full_like(right, np.inf)
        hidden_by[:, :-1] = ahead[:, 1:]
        shadow = valid & ((right < 0) | (hidden_by <= right))
        # discontinuities against the 4-neighbours that have a return
        jump = np.zeros_like(valid)
        for a, b in ((np.s_[:-1, :], np.s_[1:, :]), (np.s_[:, :-1], np.s_[:, 1:])):  # pairs down, then across
            big = valid[a] & valid[b] & (np.abs(z[a] - z[b]) > self.edge_jump * np.minimum(z[a], z[b]))
            jump[a] |= big
            jump[b] |= big
        keep = valid & ~shadow & ~jump
        sigma = z**2 * (self.subpixel * scale / (native_fx * self.baseline_m))
        noisy = z + rng.normal(0.0, 1.0, z.shape) * sigma
        noisy[~keep] = 0.0
        noisy[noisy < self.min_z_m(native_fx)] = 0.0
        z[:] = noisy


#: The D435's figures (`RealSenseModel`).
D435 = RealSenseModel()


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


#: Geom group of a slot left out of the cast (never the terrain's group).
CULLED_GROUP = 5
#: Blocks of pixels (rows, columns) the rays are cast in, each against the geoms its sub-frustum can reach (3 x 4
#: was no faster on the parkour student's patches in one process: 1.74-2.02 against 1.67-2.24 ms a 106x60 frame).
BLOCKS = (2, 3)
#: Half size (m) of the box that makes a slot model's bounding volume hold every terrain (never cast against).
_FAR = 1.0e4


class _Slots:
    """A terrain-only model of ``capacity`` box slots, per thread and capacity (``mj_multiRay`` loops over every
    geom of the model it is given, left out or not): each block's kept geoms are copied into its first slots, the
    rest left out of the cast's geom group. A box of `_FAR` half size about the origin in the last slot
    (never cast against) makes the world body's bounding volume (compiled once, tested first by every ray) hold any
    geom moved into the other slots."""

    _local = threading.local()

    def __init__(self, capacity: int) -> None:
        spec = mujoco.MjSpec()
        for i in range(capacity + 1):
            far = i == capacity
            spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[_FAR if far else 0.01] * 3,
                                    group=CULLED_GROUP)  # fmt: skip
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        mujoco.mj_kinematics(self.model, self.data)
        self.capacity = capacity

    @classmethod
    def get(cls, count: int) -> _Slots:
        """This thread's slot model for ``count`` geoms: the smallest power of two that holds them (the per-ray loop
        runs over every slot, used or not)."""
        capacity = 1 << max(3, (count - 1).bit_length())
        models = getattr(cls._local, "models", None)
        if models is None:
            models = cls._local.models = {}
        if capacity not in models:
            models[capacity] = cls(capacity)
        return models[capacity]

    def load(self, model: mujoco.MjModel, data: mujoco.MjData, geoms: np.ndarray) -> None:
        """Copy ``geoms`` of ``model`` (their world poses from ``data``) into the first slots; leave out the rest."""
        k, m, d = len(geoms), self.model, self.data
        m.geom_group[: self.capacity] = CULLED_GROUP
        m.geom_group[:k] = TERRAIN_GROUP
        m.geom_type[:k] = model.geom_type[geoms]
        m.geom_size[:k] = model.geom_size[geoms]
        m.geom_rbound[:k] = model.geom_rbound[geoms]
        m.geom_aabb[:k] = model.geom_aabb[geoms]
        d.geom_xpos[:k] = data.geom_xpos[geoms]
        d.geom_xmat[:k] = data.geom_xmat[geoms]


#: Terrains with at most this many geoms are cast in one plain ``mj_multiRay`` (`RayCaster._cast_plain`): culling
#: pays off on training's many-geom patches (197 geoms: 5.8 -> 3.4 ms a frame), not on a trial's track (<= 31).
PLAIN_CAST_MAX_GEOMS = 64


@dataclass(frozen=True)
class _RayGeometry:
    """A camera's rays and blocks (`RayCaster`), read-only arrays shared by every caster of the same intrinsics:
    a training student builds a renderer for each new patch, and this part of it cost 0.9 ms each time."""

    rays_optical: np.ndarray  #: (H*W, 3) unit rays, optical frame, row-major
    cos: np.ndarray  #: (H*W,) each ray's cosine to the optical axis
    order: np.ndarray  #: (H*W,) pixel index of each ray in block order
    slices: tuple[slice, ...]  #: each block's rays in block order
    normals: np.ndarray  #: (B, 4, 3) inward normals of each block's pyramid, optical frame
    rays_blocked: np.ndarray  #: (H*W, 3) the rays in block order
    min_cos: float


@functools.lru_cache(maxsize=32)
def _ray_geometry(width: int, height: int, fx: float, fy: float, cx: float, cy: float,
                  blocks: tuple[int, int]) -> _RayGeometry:  # fmt: skip
    intrinsics = CameraIntrinsics(width, height, fx, fy, cx, cy)
    rays_optical, cos = pixel_rays(intrinsics)
    h, w = intrinsics.height, intrinsics.width
    rows = np.array_split(np.arange(h), min(blocks[0], h))
    cols = np.array_split(np.arange(w), min(blocks[1], w))
    order, slices, normals = [], [], []
    for r in rows:
        for c in cols:
            start = len(order)
            order.extend((r[:, None] * w + c[None, :]).ravel().tolist())
            slices.append(slice(start, len(order)))
            # normalised image coordinates of the block's outermost pixel centres
            u0, u1 = (c[0] - intrinsics.cx) / intrinsics.fx, (c[-1] - intrinsics.cx) / intrinsics.fx
            v0, v1 = (r[0] - intrinsics.cy) / intrinsics.fy, (r[-1] - intrinsics.cy) / intrinsics.fy
            n = np.array([[1.0, 0.0, -u0], [-1.0, 0.0, u1], [0.0, 1.0, -v0], [0.0, -1.0, v1]])
            normals.append(n / np.linalg.norm(n, axis=1, keepdims=True))
    order_arr = np.asarray(order)
    arrays = (rays_optical, cos, order_arr, np.stack(normals), np.ascontiguousarray(rays_optical[order_arr]))
    for a in arrays:
        a.flags.writeable = False  # shared by every caster of these intrinsics
    return _RayGeometry(arrays[0], arrays[1], arrays[2], tuple(slices), arrays[3], arrays[4], float(cos.min()))


class RayCaster:
    """The camera's rays cast against the terrain geoms (group ``TERRAIN_GROUP``) of a MuJoCo model, as
    ``mujoco.mj_multiRay`` casts them, but block by block: the image is cut into `BLOCKS` blocks of pixels and
    each block's rays are cast against only the geoms whose bounding sphere meets the block's pyramid (the four
    planes through the optical centre and the block's outermost pixel rays), copied into a small model of their own
    (`_Slots`: MuJoCo tests every ray against every geom of the model it is given). A geom outside a block's
    pyramid cannot be hit by any of its rays, and a kept geom is cast against with the very numbers it has in
    ``model`` (type, size, bounding sphere and box, world pose), so each ray finds the same nearest surface by the
    same arithmetic: the distances are bit-identical to a plain ``mj_multiRay`` (``tests/hal/sim/test_ray_caster.py``).
    Planes (no bounding sphere) are always kept. ``model`` is only read; thread-safe across threads (each has its
    own slot model), ``mj_multiRay`` releases the GIL."""

    def __init__(self, intrinsics: CameraIntrinsics, blocks: tuple[int, int] = BLOCKS) -> None:
        g = _ray_geometry(intrinsics.width, intrinsics.height, intrinsics.fx, intrinsics.fy, intrinsics.cx,
                          intrinsics.cy, tuple(blocks))  # fmt: skip
        self.rays_optical, self.cos = g.rays_optical, g.cos
        self._order, self._slices, self._normals = g.order, g.slices, g.normals
        self._rays_blocked, self.min_cos = g.rays_blocked, g.min_cos
        n = len(self._order)
        # this caster's own buffers (casters of one geometry run on several threads at once)
        self._vec = np.empty((n, 3))
        self._dist = np.empty(n)
        self._geomid = np.empty(n, dtype=np.int32)
        self._groups = np.zeros(6, dtype=np.uint8)
        self._groups[TERRAIN_GROUP] = 1
        self._geoms: tuple[mujoco.MjModel, mujoco.MjData, TerrainGeoms] | None = None

    def _terrain_geoms(self, model: mujoco.MjModel, data: mujoco.MjData) -> TerrainGeoms:
        """`TerrainGeoms` of the model and data this caster was last given (a renderer's own: its terrain never
        moves), built again for another pair; a few hundred microseconds of numpy and attribute reads a frame."""
        cached = self._geoms
        if cached is None or cached[0] is not model or cached[1] is not data:
            cached = self._geoms = (model, data, TerrainGeoms.of(model, data))
        return cached[2]

    def cast(
        self, model: mujoco.MjModel, data: mujoco.MjData, origin: np.ndarray, rot: np.ndarray, cutoff: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """(distance along each unit ray (H*W,) m, hit: 0, or -1 for none) in row-major pixel order, from ``origin``
        (world) with the optical axes ``rot`` (columns right, down, forward in the world); ``data`` holds the geoms'
        world poses (``mj_kinematics``); geoms farther than ``cutoff`` are ignored. Views of internal buffers."""
        geoms = self._terrain_geoms(model, data)
        if geoms.flat_for(origin):
            return self._cast_flat(geoms.ground_z, origin, rot)
        terrain = geoms.terrain
        if len(terrain) <= PLAIN_CAST_MAX_GEOMS:
            return self._cast_plain(model, data, origin, rot, cutoff)
        vec = self._vec
        np.matmul(self._rays_blocked, rot.T, out=vec)
        centre = (geoms.xpos - origin) @ rot  # (G, 3) geom centres in the optical frame
        # keep (B, G): inside (up to its radius) all four planes of the block, with a margin for rounding
        keep = np.all(np.einsum("bkj,gj->bgk", self._normals, centre) >= geoms.reach[None, :, None], axis=2)
        keep |= geoms.plane
        if origin[2] > geoms.ground_z:  # (the boxes under the ground are never seen from above it)
            keep &= ~geoms.sunk
        dist, geomid = np.empty_like(self._dist), np.empty_like(self._geomid)
        for b, sl in enumerate(self._slices):
            kept = terrain[keep[b]]
            slots = _Slots.get(len(kept))
            slots.load(model, data, kept)
            mujoco.mj_multiRay(slots.model, slots.data, origin, vec[sl].reshape(-1), self._groups, 1, -1,
                               self._geomid[sl], self._dist[sl], None, sl.stop - sl.start, cutoff)  # fmt: skip
        geomid[self._order] = np.minimum(self._geomid, 0)  # a slot's index means nothing outside: hit or not
        dist[self._order] = self._dist
        return dist, geomid

    def _cast_plain(
        self, model: mujoco.MjModel, data: mujoco.MjData, origin: np.ndarray, rot: np.ndarray, cutoff: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """`cast` as one ``mj_multiRay`` over the whole model, in row-major order: the same bits (each ray meets
        the same geoms by the same arithmetic), cheaper than culling where the terrain has few geoms (a trial's
        track: 1-31 boxes, 0.45-1.07 ms a 87x58 frame against 0.73-1.29 ms culled, same process)."""
        n = len(self._order)
        vec, dist, geomid = np.empty((n, 3)), np.empty(n), np.empty(n, dtype=np.int32)
        np.matmul(self.rays_optical, rot.T, out=vec)
        mujoco.mj_multiRay(model, data, origin, vec.reshape(-1), self._groups, 1, -1, geomid, dist, None, n, cutoff)
        np.minimum(geomid, 0, out=geomid)  # hit or not, as the culled cast reports it
        return dist, geomid

    def _cast_flat(self, ground_z: float, origin: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`cast` for a model whose only geom is an infinite horizontal plane at height ``ground_z``
        (`TerrainGeoms.flat_for`), in closed form with ``mj_multiRay``'s own arithmetic, so the same bits: MuJoCo
        maps each ray into the plane's frame (an identity rotation leaves the height difference and the ray's z
        component exactly as they are), rejects a ray whose z component is above ``-mjMINVAL``, divides, and
        rejects a negative distance; an infinite plane has no rectangle test and is never culled. A 106x60 frame:
        0.52 ms by ``mj_multiRay`` (two arctangents and a bounding-sphere test per ray), 0.08 ms here."""
        # the caster's own buffers (this cast returns views of them, as the culled one does), few temporaries:
        # a frame's rays and their directions are 150 kB each, and a trial's physics and policy between two frames
        # leave none of it in cache
        vec, dist, geomid = self._vec, self._dist, self._geomid
        np.matmul(self.rays_optical, rot.T, out=vec)  # the very directions `_cast_plain` hands to MuJoCo
        vz = vec[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            np.divide(-(origin[2] - ground_z), vz, out=dist)
        hit = vz <= -MJ_MINVAL
        hit &= dist >= 0.0
        np.copyto(dist, -1.0, where=~hit)
        np.subtract(hit, 1, out=geomid, casting="unsafe")  # 0 where hit, -1 where not
        return dist, geomid


@dataclass(frozen=True)
class TerrainGeoms:
    """What `RayCaster.cast` needs of a model's terrain geoms (group ``TERRAIN_GROUP``), read once: terrain is
    static, so a renderer's model and data give the same answers frame after frame.

    ``ground_z`` is the height of the ground, where it is one infinite (size 0 x 0), unrotated, visible plane
    among the terrain geoms (else -inf: nothing is below it). ``sunk`` marks the boxes lying wholly under it: a
    box's highest point (its world z plus its half sizes along the world's z) more than 1 um below. Every ray from
    a camera above the ground that reaches such a box meets the plane first, far beyond rounding, so it is never a
    ray's nearest surface and casting without it gives the same distances and hits (a training patch of a single
    step sinks 164 of its 196 tiles). Where the ground plane is the model's only geom, on the world body, `flat_for`
    says when to cast in closed form (`RayCaster._cast_flat`)."""

    terrain: np.ndarray  #: (G,) indices of the terrain geoms
    xpos: np.ndarray  #: (G, 3) their world positions, m
    reach: np.ndarray  #: (G,) minus each one's bounding radius and a rounding margin (the block culling's bound)
    plane: np.ndarray  #: (G,) planes: no bounding radius, always kept
    sunk: np.ndarray  #: (G,) boxes wholly under the ground
    ground_z: float
    #: flat ground only (else None): (centre, half size) of the plane's bounding box and (centre, radius^2 / 4) of
    #: the world body's bounding sphere
    _flat_box: tuple[np.ndarray, np.ndarray] | None = None
    _flat_sphere: tuple[np.ndarray, float] | None = None

    @classmethod
    def of(cls, model: mujoco.MjModel, data: mujoco.MjData) -> TerrainGeoms:
        terrain = np.flatnonzero(model.geom_group == TERRAIN_GROUP)
        kinds = model.geom_type[terrain]
        plane = kinds == mujoco.mjtGeom.mjGEOM_PLANE
        rbound = model.geom_rbound[terrain]
        xpos = data.geom_xpos[terrain].copy()
        ground_z, ground = -math.inf, None
        planes = terrain[plane]
        if len(planes) == 1 and infinite_level_visible_plane(model, data, int(planes[0])):
            ground = int(planes[0])
            ground_z = float(data.geom_xpos[ground, 2])
        top = xpos[:, 2] + np.einsum("gj,gj->g", np.abs(data.geom_xmat[terrain, 6:9]), model.geom_size[terrain])
        sunk = (kinds == mujoco.mjtGeom.mjGEOM_BOX) & (top < ground_z - 1e-6)
        flat = ground is not None and model.ngeom == 1 and model.geom_bodyid[ground] == 0 and model.body_bvhadr[0] >= 0
        box = sphere = None
        if flat:
            assert ground is not None
            aabb = model.geom_aabb[ground]
            box = (data.geom_xpos[ground] + aabb[:3], aabb[3:].copy())
            bvh = model.bvh_aabb[model.body_bvhadr[0]]
            sphere = (bvh[:3] + data.xipos[0], 0.25 * float(bvh[3:] @ bvh[3:]))
        reach = -(rbound + 1e-6 * (1.0 + rbound))
        return cls(terrain, xpos, reach, plane, sunk, ground_z, box, sphere)

    def flat_for(self, origin: np.ndarray) -> bool:
        """Flat ground for a ray cast from ``origin``: the ground plane the model's only geom, and ``origin`` well
        inside the plane's bounding volumes, where ``mj_multiRay`` culls nothing: inside the world body's bounding
        sphere (every ray passes its test) and above the middle of the plane's bounding rectangle (the rectangle's
        corners lie all around it, so MuJoCo keeps the plane for every direction)."""
        if self._flat_box is None or self._flat_sphere is None:
            return False
        centre, half = self._flat_box
        if not (abs(origin[0] - centre[0]) < 0.5 * half[0] and abs(origin[1] - centre[1]) < 0.5 * half[1]):
            return False
        to_centre = origin - self._flat_sphere[0]
        return bool(to_centre @ to_centre < self._flat_sphere[1])


class DepthRenderer:
    """The ray caster behind `SimDepthCamera`, for any pose: one z16 frame of ``terrain`` as seen from a base
    pose through ``camera`` (the profile's camera group: intrinsics scaled to ``width`` x ``height``, mount, depth
    scale and ranges), with ``errors`` drawn from ``seed``. The training environment renders its robots' frames with
    these through `BatchDepthRenderer`, so the policy trains on the pixels the trials show it.

    ``terrain``: a `Terrain` (cast against a terrain-only model of it, as `build_terrain_model` builds
    it) or a compiled model that holds the terrain's geoms in group ``TERRAIN_GROUP`` (e.g. a robot's own model: its
    other geoms are never seen; the renderer casts against a copy of it)."""

    def __init__(
        self,
        camera: Any,
        terrain: Terrain | mujoco.MjModel | None,
        width: int = 106,
        height: int = 60,
        *,
        true_mount: CameraMount | None = None,
        errors: CameraErrors | None = None,
        seed: int = 0,
        min_range: float | None = None,
        max_range: float | None = None,
        grid_caster: bool = False,
    ) -> None:
        intr = camera.intrinsics.scaled(width, height)
        self.intrinsics = CameraIntrinsics(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
        self.mount = true_mount or camera.mount
        self.errors = errors or CameraErrors()
        self.depth_scale = camera.depth_scale
        self.min_range = camera.min_range if min_range is None else min_range
        self.max_range = camera.max_range if max_range is None else max_range
        self.native_fx = float(camera.intrinsics.fx)  # the sensor's, for the RealSense model's noise and MinZ
        self._rng = np.random.default_rng(seed)
        self.caster = RayCaster(self.intrinsics)
        self._cos = self.caster.cos
        self._index = 0
        self._grid: GridCaster | None = None
        self._ray_data: mujoco.MjData | None = None
        model = terrain if isinstance(terrain, mujoco.MjModel) else build_terrain_model(terrain)
        if grid_caster:
            from hal.sim.grid_caster import GridCaster  # (numba, the train extra's: the trials never load it)

            grid = GridCaster(self.caster.rays_optical, self.caster.cos)
            if grid.grid(model) is not None:  # it only reads the model: no copy, no data
                self._grid, self._ray_model = grid, model
                return
        # Rays go against a terrain-only model (terrain is static): the robot's geoms are never seen nor tested.
        self._ray_model = copy.copy(model) if model is terrain else model  # its own geom groups (culling writes them)
        self._ray_data = mujoco.MjData(self._ray_model)
        mujoco.mj_kinematics(self._ray_model, self._ray_data)

    def ray_pose(self, base_pos: np.ndarray, base_rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(optical centre (3,), optical axes (3, 3)) in the world for the torso's pose, with this frame's pose
        errors drawn (displacement, position and pitch noise)."""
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
        return origin, base_rot @ optical_rotation(mount)

    def cast(self, origin: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distances and geom ids of every pixel's ray (see `RayCaster.cast`); releases the GIL."""
        cutoff = self.max_range / self.caster.min_cos  # the farthest a ray inside max_range (z-depth) can reach
        if self._grid is not None:
            return self._grid.cast(self._ray_model, origin, rot, cutoff)
        assert self._ray_data is not None
        return self.caster.cast(self._ray_model, self._ray_data, origin, rot, cutoff)

    def frame(self, dist: np.ndarray, geomid: np.ndarray, stamp: float) -> DepthFrame:
        """The z16 frame of cast rays: z-depth, this frame's pixel errors drawn, ranges applied, stamped ``stamp``."""
        err, rng = self.errors, self._rng
        n = dist.shape[0]
        z = dist * self._cos
        z[geomid < 0] = 0.0
        if err.realsense:
            z[z > self.max_range] = 0.0  # no return beyond the range, before the model sees the image
            D435.apply(z.reshape(self.intrinsics.height, self.intrinsics.width), self.intrinsics.fx, self.native_fx,
                       err.realsense, rng)  # fmt: skip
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

    def render(self, base_pos: np.ndarray, base_rot: np.ndarray, stamp: float) -> DepthFrame:
        """The frame seen from the torso at ``base_pos`` (m, world) with rotation ``base_rot`` (base to world),
        stamped ``stamp`` (s); frame indices count up from 0."""
        origin, rot = self.ray_pose(base_pos, base_rot)
        return self.frame(*self.cast(origin, rot), stamp)


class BatchDepthRenderer:
    """Frames of many robots at once, each by its own `DepthRenderer` (its terrain, seed and errors), so that
    every frame is bit-identical to the one its renderer alone would give for the same pose: the poses and errors
    are drawn robot by robot in the order given, the rays of all robots are cast on a pool of ``threads`` threads
    (``mj_multiRay`` and the grid caster release the GIL, one model per robot), then each frame is finished in the
    same order. `render` blocks until every frame is done; `submit` returns at once, the rays being cast while the
    caller does other work, and its `PendingFrames` blocks when asked for them."""

    #: A pool task casts this many frames (a task costs the pool some 10-20 us; a frame 0.1-0.7 ms).
    FRAMES_PER_TASK = 8

    def __init__(self, threads: int = 1) -> None:
        self._pool = ThreadPoolExecutor(threads, "depth-rays") if threads > 1 else None

    def submit(self, renderers: list[DepthRenderer], base_pos: np.ndarray, base_rot: np.ndarray) -> PendingFrames:
        """Start one frame per renderer: torso positions (M, 3) m and rotations (M, 3, 3) base to world. The poses
        (and their errors) are drawn here; the rays are cast on the pool (in `PendingFrames.frames` without one)."""
        poses = [r.ray_pose(p, q) for r, p, q in zip(renderers, base_pos, base_rot)]

        def cast(ks: range) -> list[tuple[np.ndarray, np.ndarray]]:
            out = []
            for k in ks:
                dist, geomid = renderers[k].cast(*poses[k])
                out.append((dist.copy(), geomid.copy()))
            return out

        step = self.FRAMES_PER_TASK
        chunks = [range(k, min(k + step, len(renderers))) for k in range(0, len(renderers), step)]
        if self._pool is None:
            return PendingFrames(renderers, lambda: [ray for ks in chunks for ray in cast(ks)])
        futures = [self._pool.submit(cast, ks) for ks in chunks]
        return PendingFrames(renderers, lambda: [ray for f in futures for ray in f.result()])

    def render(
        self, renderers: list[DepthRenderer], base_pos: np.ndarray, base_rot: np.ndarray, stamps: np.ndarray
    ) -> list[DepthFrame]:
        """One frame per renderer: torso positions (M, 3) m and rotations (M, 3, 3) base to world, stamps (M,) s."""
        return self.submit(renderers, base_pos, base_rot).frames(stamps)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()


class PendingFrames:
    """Frames `BatchDepthRenderer.submit` started: `frames` waits for their rays and finishes them, once."""

    def __init__(self, renderers: list[DepthRenderer], rays: Callable[[], list[tuple[np.ndarray, np.ndarray]]]
                 ) -> None:  # fmt: skip
        self._renderers, self._rays = renderers, rays
        self._taken = False

    def frames(self, stamps: np.ndarray) -> list[DepthFrame]:
        """The frames, stamped ``stamps`` (M,) s, each finished by its renderer (its pixel errors drawn) in order;
        blocks until every ray is cast. Once only: a renderer's random stream and frame count move on with it."""
        if self._taken:
            raise RuntimeError("PendingFrames.frames: these frames were taken already")
        self._taken = True
        rays = self._rays()
        return [r.frame(d, g, float(t)) for r, (d, g), t in zip(self._renderers, rays, stamps)]


class SimDepthCamera(DepthCamera):
    """Depth camera on ``robot``; ``width`` x ``height`` pixels with the profile's intrinsics scaled to that size.
    ``options`` are `DepthRenderer`'s keywords (``true_mount``, ``errors``, ``seed``, ``min_range``,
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
