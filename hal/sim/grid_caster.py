"""A compiled ray caster for box-and-plane terrain: the training student's depth frames without ``mj_multiRay``.

`GridCaster.cast` answers what `hal.sim.camera.RayCaster.cast` answers (each pixel's distance to the nearest
terrain surface along its ray, and whether it hit) for a model whose visible terrain is planes and boxes, the only
geoms `hal.sim.terrain` builds. It exists for the DAgger rollout, where MuJoCo's per-ray cost (a bounding-sphere
test and two arctangents before any geom, then every kept geom) made the frames most of a rollout step.

How: the boxes are binned once per terrain (terrain is static) into a uniform grid of `CELL_M` cells in the world's
x-y plane, each cell listing the boxes whose axis-aligned bounding box overlaps it. A ray first meets the planes,
then walks the cells its x-y projection crosses, nearest first (Amanatides and Woo's traversal), testing only each
cell's boxes, and stops at the first cell whose far boundary lies beyond its nearest hit so far: every box it did
not test lies wholly outside the cells it walked, so beyond that hit. It skips a cell's boxes where it passes
above the highest of them, tests a box binned into several cells once, and walks only where it is below the highest
box top. On the shipped teacher's patches a ray walks 1.9 cells and tests 1.5 boxes on average: 0.6 ms a 106 x 60
frame against 2.3 ms by `RayCaster` (docs/training-throughput.md).

Arithmetic: the plane and box tests are MuJoCo's own (``engine_ray.c``: ``ray_map`` into the geom's frame, the
front-face plane test, the box's six face tests within their rectangles) on the geoms' own world poses and sizes,
so a hit is the distance MuJoCo computes, to its last bit where the compiler evaluates the same operations
(``tests/hal/sim/test_grid_caster.py`` compares the frames with the plain ``mj_multiRay``'s). MuJoCo's
bounding-sphere pre-test is left out (it only ever rejects a ray that misses the box).

Needs numba (the ``train`` extra); the trials and the robot never load this module. ``cast`` releases the GIL, so
the batched renderer's threads cast frames in parallel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numba
import numpy as np

from hal.sim.model import MJ_MINVAL, TERRAIN_GROUP, geom_visible, infinite_level_visible_plane

#: Grid cell size (m) in x and y. Half a training tile (0.5 m), and the grid's origin is offset from the tiles'
#: boundaries (`_GRID_OFFSET_M`), so a cell overlaps one to four tiles rather than every neighbour of its tile (a
#: box is binned into every cell its bounding box touches, with `_BIN_MARGIN_M`).
CELL_M = 0.25
_GRID_OFFSET_M = 0.0917
#: Bounding boxes are grown by this much (m) before binning: a rounding error in a ray's cell walk is ~1e-15 m.
_BIN_MARGIN_M = 1e-7


@dataclass(frozen=True)
class Cells:
    """Some of a `BoxGrid`'s boxes binned into the x-y cells of `CELL_M` that their bounding boxes overlap: cell c
    (index ix * ny + iy) lists ``boxes[start[c]:start[c + 1]]``, the highest point of any of them ``top[c]`` (-inf for
    none: a ray above it all through the cell meets none of them). The grid covers only these boxes, so a ray that
    misses its rectangle walks no cell at all."""

    origin_xy: np.ndarray  #: (2,) the grid's lower corner, m
    shape: tuple[int, int]  #: cells along x, y
    start: np.ndarray  #: (nx * ny + 1,) int64
    boxes: np.ndarray  #: int64 box indices, cell by cell
    top: np.ndarray  #: (nx * ny,) m
    top_z: float  #: the highest point of any of the boxes, m (-inf for none)

    @classmethod
    def of(cls, lo: np.ndarray, hi: np.ndarray, top: np.ndarray, which: np.ndarray) -> Cells:
        """Boxes ``which`` of those with x-y bounds ``lo``/``hi`` (B, 2) and highest points ``top`` (B,), m."""
        if len(which):
            origin = lo[which].min(axis=0) - _BIN_MARGIN_M - _GRID_OFFSET_M
            far = hi[which].max(axis=0) + _BIN_MARGIN_M
        else:
            origin, far = np.zeros(2), np.full(2, CELL_M)
        nx, ny = (max(1, math.ceil((far[k] - origin[k]) / CELL_M)) for k in (0, 1))
        # Every (cell, box) pair of a box's cell rectangle, boxes in ``which`` order: a stable sort by cell keeps
        # that order within a cell. (Python lists per cell took 5-10 ms a renderer: 8 % of a 64-robot student run.)
        which = np.asarray(which, dtype=np.int64)
        first = np.maximum(np.floor((lo[which] - _BIN_MARGIN_M - origin) / CELL_M).astype(np.int64), 0)
        last = np.minimum(np.floor((hi[which] + _BIN_MARGIN_M - origin) / CELL_M).astype(np.int64), [nx - 1, ny - 1])
        span = np.maximum(last - first + 1, 0)  # (len(which), 2) cells along x, y
        count = span[:, 0] * span[:, 1]
        pair_box = np.repeat(np.arange(len(which)), count)
        k = np.arange(len(pair_box)) - np.repeat(np.cumsum(count) - count, count)  # index within the box's rectangle
        rows = span[pair_box, 1]
        cell = (first[pair_box, 0] + k // rows) * ny + first[pair_box, 1] + k % rows
        order = np.argsort(cell, kind="stable")
        start = np.zeros(nx * ny + 1, dtype=np.int64)
        start[1:] = np.cumsum(np.bincount(cell, minlength=nx * ny))
        flat = which[pair_box[order]]
        cell_top = np.full(nx * ny, -math.inf)
        np.maximum.at(cell_top, cell, top[which[pair_box]])
        cell_top += _BIN_MARGIN_M
        top_z = float(top[which].max()) + _BIN_MARGIN_M if len(which) else -math.inf
        return cls(np.asarray(origin, dtype=np.float64), (nx, ny), start, flat, cell_top, top_z)


@dataclass(frozen=True)
class BoxGrid:
    """The visible terrain geoms of one model as the kernel reads them: planes (always tested) and binned boxes.

    World poses are what ``mj_kinematics`` gives the geoms (0.5 ms for a robot's model). ``above``: the boxes not
    wholly under the one infinite, level ground plane (top more than 1 um below it), the only ones a camera above
    that plane can see (a training patch of a single step sinks 164 of its 196 tiles); ``every``: all of them, for
    a camera below it."""

    plane_pos: np.ndarray  #: (P, 3) m
    plane_mat: np.ndarray  #: (P, 9) row-major rotation, geom to world
    plane_size: np.ndarray  #: (P, 3) half sizes; 0 is infinite
    box_pos: np.ndarray  #: (B, 3) m
    box_mat: np.ndarray  #: (B, 9)
    box_size: np.ndarray  #: (B, 3) half sizes, m
    ground_z: float  #: the ground plane's height where ``above`` leaves boxes out, else -inf
    every: Cells
    above: Cells

    @classmethod
    def of(cls, model: mujoco.MjModel) -> BoxGrid | None:
        """The grid of ``model``'s visible terrain (None where a visible terrain geom is neither a plane nor a box, or
        is not on the world body: `RayCaster` then casts it)."""
        geoms = [g for g in range(model.ngeom) if _cast_against(model, g)]
        kinds = model.geom_type[geoms] if geoms else np.zeros(0, dtype=int)
        plane, box = int(mujoco.mjtGeom.mjGEOM_PLANE), int(mujoco.mjtGeom.mjGEOM_BOX)
        if any(k not in (plane, box) for k in kinds) or any(model.geom_bodyid[g] != 0 for g in geoms):
            return None
        # world poses as mj_kinematics computes them (its same-frame rules included), as RayCaster's data holds them
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        mats = data.geom_xmat[geoms].copy().reshape(-1, 9)
        pos = data.geom_xpos[geoms].copy().reshape(-1, 3)
        size = model.geom_size[geoms].astype(np.float64).reshape(-1, 3)
        is_plane = kinds == plane
        planes = np.flatnonzero(is_plane)
        boxes = np.flatnonzero(~is_plane)
        ground_z = -math.inf
        if len(planes) == 1 and infinite_level_visible_plane(model, data, geoms[planes[0]]):
            ground_z = float(pos[planes[0], 2])
        box_pos, box_mat, box_size = pos[boxes], mats[boxes], size[boxes]
        # world axis-aligned half extents of each box: |R| @ half sizes
        extent = np.einsum("bij,bj->bi", np.abs(box_mat.reshape(-1, 3, 3)), box_size)
        top = box_pos[:, 2] + extent[:, 2]
        lo, hi = box_pos[:, :2] - extent[:, :2], box_pos[:, :2] + extent[:, :2]
        every = np.arange(len(boxes))
        above = np.flatnonzero(top >= ground_z - 1e-6)
        return cls(pos[planes], mats[planes], size[planes], box_pos, box_mat, box_size, ground_z,
                   Cells.of(lo, hi, top, every), Cells.of(lo, hi, top, above))  # fmt: skip


def _cast_against(model: mujoco.MjModel, g: int) -> bool:
    """``mj_multiRay``'s inclusion as `RayCaster` calls it (the terrain group, static geoms included): a visible
    plane of any group, or a visible geom of the terrain group."""
    if not geom_visible(model, g):
        return False
    return int(model.geom_type[g]) == int(mujoco.mjtGeom.mjGEOM_PLANE) or int(model.geom_group[g]) == TERRAIN_GROUP


class GridCaster:
    """`hal.sim.camera.RayCaster`'s ``cast`` for box-and-plane terrain (see the module doc): the same arguments
    and answers, one `BoxGrid` per model it is given (built on first use, a few milliseconds). Thread-safe for
    distinct instances; one instance's buffers are reused by its next cast."""

    def __init__(self, rays_optical: np.ndarray, cos: np.ndarray) -> None:
        self._rays_optical = rays_optical
        self.cos = cos
        n = len(rays_optical)
        self._vec = np.empty((n, 3))
        self._dist = np.empty(n)
        self._geomid = np.empty(n, dtype=np.int32)
        self._grid: tuple[mujoco.MjModel, BoxGrid | None] | None = None

    def grid(self, model: mujoco.MjModel) -> BoxGrid | None:
        cached = self._grid
        if cached is None or cached[0] is not model:
            cached = self._grid = (model, BoxGrid.of(model))
        return cached[1]

    def cast(self, model: mujoco.MjModel, origin: np.ndarray, rot: np.ndarray, cutoff: float
             ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """(distance along each unit ray (H*W,) m, hit: 0, or -1 for none) in row-major pixel order, from ``origin``
        (world, m) with the optical axes ``rot`` (columns right, down, forward in the world); the walk stops at
        ``cutoff`` m (a hit beyond it may be reported or not: it lies beyond the camera's range either way). Views
        of internal buffers. Raises ValueError for a model `BoxGrid.of` cannot hold."""
        g = self.grid(model)
        if g is None:
            raise ValueError("GridCaster: the terrain has geoms other than world-body planes and boxes")
        np.matmul(self._rays_optical, rot.T, out=self._vec)  # the very directions RayCaster hands to MuJoCo
        c = g.above if origin[2] > g.ground_z else g.every
        _cast_rays(np.ascontiguousarray(origin, dtype=np.float64), self._vec, float(cutoff), g.plane_pos,
                   g.plane_mat, g.plane_size, g.box_pos, g.box_mat, g.box_size, c.top_z, c.origin_xy, c.shape[0],
                   c.shape[1], CELL_M, c.start, c.boxes, c.top, self._dist, self._geomid)  # fmt: skip
        return self._dist, self._geomid


@numba.njit(nogil=True, cache=True, inline="always")
def _ray_map(pos, mat, g, ox, oy, oz, vx, vy, vz):  # type: ignore[no-untyped-def]
    # engine_ray.c ray_map for geom g: lpnt = mat' (pnt - pos), lvec = mat' vec, in its order of operations (scalar
    # arguments and indices: a row view of an array costs numba a reference count, more than the test itself)
    d0, d1, d2 = ox - pos[g, 0], oy - pos[g, 1], oz - pos[g, 2]
    lp0 = mat[g, 0] * d0 + mat[g, 3] * d1 + mat[g, 6] * d2
    lp1 = mat[g, 1] * d0 + mat[g, 4] * d1 + mat[g, 7] * d2
    lp2 = mat[g, 2] * d0 + mat[g, 5] * d1 + mat[g, 8] * d2
    lv0 = mat[g, 0] * vx + mat[g, 3] * vy + mat[g, 6] * vz
    lv1 = mat[g, 1] * vx + mat[g, 4] * vy + mat[g, 7] * vz
    lv2 = mat[g, 2] * vx + mat[g, 5] * vy + mat[g, 8] * vz
    return lp0, lp1, lp2, lv0, lv1, lv2


@numba.njit(nogil=True, cache=True, inline="always")
def _ray_plane(pos, mat, size, g, ox, oy, oz, vx, vy, vz) -> float:  # type: ignore[no-untyped-def]
    lp0, lp1, lp2, lv0, lv1, lv2 = _ray_map(pos, mat, g, ox, oy, oz, vx, vy, vz)
    if lv2 > -MJ_MINVAL:
        return -1.0
    x = -lp2 / lv2
    if x < 0:
        return -1.0
    p0 = lp0 + x * lv0
    p1 = lp1 + x * lv1
    if (size[g, 0] <= 0 or abs(p0) <= size[g, 0]) and (size[g, 1] <= 0 or abs(p1) <= size[g, 1]):
        return x
    return -1.0


@numba.njit(nogil=True, cache=True, inline="always")
def _face(lpi, lvi, si, lpa, lva, sa, lpb, lvb, sb, x):  # type: ignore[no-untyped-def]
    # engine_ray.c ray_box, one axis: both faces, each accepted within its rectangle
    if abs(lvi) > MJ_MINVAL:
        for side in (-1.0, 1.0):
            sol = (side * si - lpi) / lvi
            if sol >= 0:
                p0 = lpa + sol * lva
                p1 = lpb + sol * lvb
                if abs(p0) <= sa and abs(p1) <= sb and (x < 0 or sol < x):
                    x = sol
    return x


@numba.njit(nogil=True, cache=True, inline="always")
def _ray_box(pos, mat, size, g, ox, oy, oz, vx, vy, vz) -> float:  # type: ignore[no-untyped-def]
    lp0, lp1, lp2, lv0, lv1, lv2 = _ray_map(pos, mat, g, ox, oy, oz, vx, vy, vz)
    s0, s1, s2 = size[g, 0], size[g, 1], size[g, 2]
    x = _face(lp0, lv0, s0, lp1, lv1, s1, lp2, lv2, s2, -1.0)
    x = _face(lp1, lv1, s1, lp0, lv0, s0, lp2, lv2, s2, x)
    return _face(lp2, lv2, s2, lp0, lv0, s0, lp1, lv1, s1, x)


@numba.njit(nogil=True, cache=True, inline="always")
def _clip_axis(o, v, lo, hi, t_lo, t_hi):  # type: ignore[no-untyped-def]
    # the ray's stretch (t_lo, t_hi) narrowed to where its coordinate o + t v lies in [lo, hi] (empty: t_hi -1)
    if v != 0.0:
        ta, tb = (lo - o) / v, (hi - o) / v
        return max(t_lo, min(ta, tb)), min(t_hi, max(ta, tb))
    if o < lo or o > hi:
        return t_lo, -1.0
    return t_lo, t_hi


@numba.njit(nogil=True, cache=True, inline="always")
def _walk_axis(o, v, g0, i, cell):  # type: ignore[no-untyped-def]
    # one axis of the cell walk from cell i: (step, ray parameter at the next cell boundary, parameter per cell)
    if v > 0:
        return 1, (g0 + (i + 1) * cell - o) / v, cell / v
    if v < 0:
        return -1, (g0 + i * cell - o) / v, -cell / v
    return 0, math.inf, math.inf


@numba.njit(nogil=True, cache=True)
def _cast_rays(origin, vecs, cutoff, plane_pos, plane_mat, plane_size, box_pos, box_mat, box_size, top_z,
               grid_origin, nx, ny, cell, cell_start, cell_boxes, cell_top, dist, geomid):  # type: ignore[no-untyped-def]  # fmt: skip
    """Every ray of ``vecs`` (N, 3) from ``origin``: planes first, then the boxes of the cells it walks (``top_z``
    the highest box top: a ray above it and rising meets no box)."""
    ox, oy, oz = origin[0], origin[1], origin[2]
    gx0, gy0 = grid_origin[0], grid_origin[1]
    gx1, gy1 = gx0 + nx * cell, gy0 + ny * cell
    # the last ray that tested each box: a box binned into several cells is tested once a ray
    tested = np.full(box_pos.shape[0], -1, dtype=np.int64)
    for r in range(vecs.shape[0]):
        vx, vy, vz = vecs[r, 0], vecs[r, 1], vecs[r, 2]
        best = -1.0
        for p in range(plane_pos.shape[0]):
            t = _ray_plane(plane_pos, plane_mat, plane_size, p, ox, oy, oz, vx, vy, vz)
            if t >= 0 and (best < 0 or t < best):
                best = t
        # the ray's stretch over the grid's x-y rectangle and under the highest box top, within [0, cutoff]
        t_lo, t_hi = 0.0, cutoff
        if vz > 0:
            t_hi = min(t_hi, (top_z - oz) / vz)
        elif oz > top_z and vz < 0:
            t_lo = (top_z - oz) / vz
        elif oz > top_z:
            t_hi = -1.0
        t_lo, t_hi = _clip_axis(ox, vx, gx0, gx1, t_lo, t_hi)
        t_lo, t_hi = _clip_axis(oy, vy, gy0, gy1, t_lo, t_hi)
        if best >= 0:
            t_hi = min(t_hi, best)
        if t_lo <= t_hi:
            # Amanatides and Woo's walk over the cells from the entry point
            ix = min(max(int(math.floor((ox + t_lo * vx - gx0) / cell)), 0), nx - 1)
            iy = min(max(int(math.floor((oy + t_lo * vy - gy0) / cell)), 0), ny - 1)
            step_x, t_max_x, t_dx = _walk_axis(ox, vx, gx0, ix, cell)
            step_y, t_max_y, t_dy = _walk_axis(oy, vy, gy0, iy, cell)
            t_enter = t_lo
            while True:
                c = ix * ny + iy
                t_exit = min(t_max_x, t_max_y)
                # the ray's lowest point over this cell: above its highest box, it meets none of them here
                low = oz + (t_exit if vz < 0 else t_enter) * vz
                first = cell_top[c] >= low - 1e-9 * (1.0 + abs(low))
                for j in range(cell_start[c], cell_start[c + 1] if first else cell_start[c]):
                    b = cell_boxes[j]
                    if tested[b] == r:
                        continue
                    tested[b] = r
                    t = _ray_box(box_pos, box_mat, box_size, b, ox, oy, oz, vx, vy, vz)
                    if t >= 0 and (best < 0 or t < best):
                        best = t
                # done once the nearest hit lies within the cells walked (with room for the walk's rounding)
                if best >= 0 and best < t_exit - 1e-9 * (1.0 + t_exit):
                    break
                if t_exit >= t_hi + 1e-9 * (1.0 + t_hi):
                    break
                t_enter = t_exit
                if t_max_x < t_max_y:
                    ix += step_x
                    t_max_x += t_dx
                    if ix < 0 or ix >= nx:
                        break
                else:
                    iy += step_y
                    t_max_y += t_dy
                    if iy < 0 or iy >= ny:
                        break
        dist[r] = best
        geomid[r] = 0 if best >= 0 else -1
