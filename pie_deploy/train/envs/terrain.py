"""Training terrain: gently rough box patches from :class:`hal.sim.terrain.Box` (the trials' terrain type).

Every robot's terrain has the same number of boxes whatever its level (``mujoco.rollout`` steps models of one size
signature), so a level only changes box heights. World frame, metres: the patch is centred on the spawn point
(0, 0); its tiles' tops lie in [0, height]. Flat tiles (every tile at level 0, and the four around the spawn so that
a robot always starts on level ground) are sunk ``FLAT_SINK`` m under the ground plane at z = 0, so that a foot
never touches a plane and a box at the same height (two contacts for one), and deep enough that no foot's bounding
box reaches them (MuJoCo then skips their narrow phase: flat robots step about 25 % faster). Beyond the patch is
the plane.
"""

from __future__ import annotations

import numpy as np

from hal.sim.terrain import Box, Terrain
from pie_deploy.train.config import TerrainConfig

#: Depth of every tile below z = 0 (m): tiles are slabs from -BASE_DEPTH up to their top.
BASE_DEPTH = 0.1
#: Top of a flat tile (m): just under the ground plane, which then carries the robot alone.
FLAT_SINK = -0.05


def tile_centres(cfg: TerrainConfig) -> np.ndarray:
    """(n_tiles, 2) centres (m) of the patch's tiles, row-major in x then y."""
    n = round(cfg.size / cfg.tile)
    c = (np.arange(n) + 0.5) * cfg.tile - cfg.size / 2
    xx, yy = np.meshgrid(c, c, indexing="ij")
    return np.stack([xx.ravel(), yy.ravel()], axis=-1)


#: A staircase patch (rings of tiles around the spawn, in tread units): up, a landing, down again.
STAIR_RINGS = (0, 1, 2, 3, 3, 2, 1)
#: A single-step patch (the trials' step terrain: one rise, a 1 m top, one drop): rings 1-2 raised one rise.
STEP_RINGS = (0, 1, 1, 0, 0, 0, 0)


def draw_patch(level: int, cfg: TerrainConfig, rng: np.random.Generator) -> tuple[np.ndarray, bool]:
    """(tile tops (n_tiles,) in m, obstacle patch?) at curriculum ``level`` (0 = flat): tops uniform in
    [0, level * step_per_level], or (probability ``stairs_p``) an obstacle patch of rings of tiles around the
    spawn, ring k at ``rings[k] * level * stair_rise_per_level``: a staircase (:data:`STAIR_RINGS`) or, for a share
    ``step_share`` of them, a single step (:data:`STEP_RINGS`, moved out by 0 to ``step_spread`` rings)."""
    centres = tile_centres(cfg)
    if level <= 0:
        return np.full(len(centres), FLAT_SINK), False
    if cfg.stairs_p > 0 and rng.random() < cfg.stairs_p:
        # the share's draw only when it is set, so that runs without single steps keep their random stream
        single = cfg.step_share > 0 and rng.random() < cfg.step_share
        ring = np.floor(np.max(np.abs(centres), axis=-1) / cfg.tile).astype(np.int64)
        rings = np.asarray(STEP_RINGS if single else STAIR_RINGS)
        if single and cfg.step_spread > 0:  # the draw only when set, as for the share
            rings = np.roll(rings, int(rng.integers(0, cfg.step_spread + 1)))
        steps = rings[np.clip(ring, 0, len(rings) - 1)]
        return np.where(steps > 0, steps * level * cfg.stair_rise_per_level, FLAT_SINK), True
    top = rng.uniform(0.0, level * cfg.step_per_level, len(centres))
    top[np.all(np.abs(centres) < cfg.tile, axis=-1)] = FLAT_SINK
    return top, False


def patch_terrain(tops: np.ndarray, cfg: TerrainConfig) -> Terrain:
    """The patch as a :class:`Terrain` of one box per tile (what :func:`hal.sim.model.build_model` adds)."""
    half = cfg.tile / 2
    boxes = []
    for (x, y), top in zip(tile_centres(cfg), tops):
        h = float(top)
        centre = (float(x), float(y), (h - BASE_DEPTH) / 2)
        boxes.append(Box(center=centre, half_size=(half, half, (h + BASE_DEPTH) / 2)))
    return Terrain(boxes=boxes, width=cfg.size, name="rough")


def patch_height(tops: np.ndarray, xy: np.ndarray, cfg: TerrainConfig) -> np.ndarray:
    """Terrain height (m) under world points ``xy`` (N, ..., 2) for per-robot tile tops ``tops`` (N, n_tiles):
    the tile's top (or the plane, for a sunk tile) inside the patch, 0 outside. Vectorised over robots."""
    n = round(cfg.size / cfg.tile)
    ij = np.floor((xy + cfg.size / 2) / cfg.tile).astype(np.int64)
    inside = np.all((ij >= 0) & (ij < n), axis=-1)
    flat = np.clip(ij[..., 0], 0, n - 1) * n + np.clip(ij[..., 1], 0, n - 1)
    rows = np.arange(len(tops)).reshape((-1,) + (1,) * (flat.ndim - 1))
    return np.where(inside, np.maximum(tops[rows, flat], 0.0), 0.0)
