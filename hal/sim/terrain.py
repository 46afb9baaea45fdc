"""Parkour terrain from box geoms: flat, gap, step, hurdle, stairs, ramp, by difficulty level 1-10.

Conventions (world frame, x forward along the track, z up, metres):

* The robot starts at x = 0 on a surface at z = 0, facing +x; a track is ``width`` wide, centred on y = 0, and
  begins 1 m behind the start.
* A track is a chain of segments. Each segment is ``approach`` m of flat run-up, the obstacle, then ``landing`` m
  of flat ground; its x interval is its level boundary (`Terrain.segments`). The finish line is 1 m past the
  last obstacle; the ground runs on 1.5 m beyond the last segment.
* Without gaps the ground is MuJoCo's plane at z = 0. With a gap anywhere the plane drops to ``-PIT_DEPTH`` and
  floor boxes (top at z = 0) cover the track except the pits, so leaving the track sideways means falling.

Difficulty formulas (linear in level L = 1..10, reaching the PIE paper's maxima at L = 10):

=======  ======================================  ==========================================================
kind     size(L)                                 shape
=======  ======================================  ==========================================================
gap      width 0.10 L m (1.0 m)                  a pit between two platforms
step     height 0.075 L m (0.75 m)               up onto a 1.0 m long block, then down
hurdle   height 0.075 L m (0.75 m)               a 0.10 m thick bar standing on the ground
stairs   rise 0.025 L m per step (0.25 m)        3 steps up (0.30 m treads), 0.60 m landing, 3 steps down
ramp     slope 2.5 L deg (25 deg)                1.5 m up, 0.5 m top, 1.5 m down
flat     (none)                                  1.0 m of ground
=======  ======================================  ==========================================================

Tracks are described in YAML under ``scenarios/terrains/`` (`TrackFile`, loaded by
`pie_deploy.config.tracks.load_track`); users add their own files.

Training patches (`draw_patch`, `patch_terrain`, `patch_height`) come from this module too, so that
training and trials share one generator: rough tiles and ring staircases around the spawn, and tracks with
proportions drawn per patch (`draw_track_patch`).
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass, field, fields, replace
from typing import Literal, Protocol

import numpy as np

from hal.errors import FieldError

Kind = Literal["flat", "gap", "step", "hurdle", "stairs", "ramp"]
KINDS: tuple[str, ...] = ("flat", "gap", "step", "hurdle", "stairs", "ramp")
LEVELS = range(1, 11)
#: Per kind: size at level 10 (m, or deg for ramps); size(L) = MAX_SIZE * L / 10.
MAX_SIZE = {"flat": 0.0, "gap": 1.0, "step": 0.75, "hurdle": 0.75, "stairs": 0.25, "ramp": 25.0}
PIT_DEPTH = 1.0
STEP_LENGTH = 1.0
HURDLE_THICKNESS = 0.10
STAIR_COUNT = 3
STAIR_TREAD = 0.30
STAIR_LANDING = 0.60
RAMP_RUN = 1.5
RAMP_TOP = 0.5
RAMP_SLAB = 0.05  #: half thickness of the tilted ramp slabs
MAX_STAIR_COUNT = 20
FLAT_LENGTH = 1.0
START_BACK = 1.0  #: track begins this far behind the start
FINISH_PAST = 1.0  #: finish line past the last obstacle
RUN_OUT = 1.5  #: ground beyond the last segment


def size_for_level(kind: str, level: int) -> float:
    """The obstacle's defining dimension at ``level`` (see the module table)."""
    if kind not in MAX_SIZE:
        raise ValueError(f"unknown terrain kind {kind!r} (known: {', '.join(KINDS)})")
    if level not in LEVELS:
        raise ValueError(f"level must be 1..10, got {level}")
    return MAX_SIZE[kind] * level / 10


@dataclass(frozen=True)
class Box:
    """A box geom: ``center`` and ``half_size`` (m); ``pitch`` (rad) turns it about the world y axis (positive
    tilts +x down)."""

    center: tuple[float, float, float]
    half_size: tuple[float, float, float]
    pitch: float = 0.0

    @property
    def top(self) -> float:
        """Height of the top face for an untilted box."""
        return self.center[2] + self.half_size[2]

    def top_height_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height of the top face above each (x, y), -inf where the top face is not above the point."""
        cx, cy, cz = self.center
        hx, hy, hz = self.half_size
        c, s = math.cos(self.pitch), math.sin(self.pitch)
        a = (x - cx - hz * s) / c  # position along the box's own x axis on its top face
        z = cz - a * s + hz * c
        inside = (np.abs(a) <= hx + 1e-12) & (np.abs(y - cy) <= hy + 1e-12)
        return np.where(inside, z, -np.inf)


@dataclass(frozen=True)
class Segment:
    """One obstacle of a track and its level boundary ``[x_start, x_end)``; the obstacle spans
    ``[obstacle_start, obstacle_end]``. ``size`` as in the module table; ``level`` None for a custom size."""

    kind: str
    level: int | None
    size: float
    x_start: float
    x_end: float
    obstacle_start: float
    obstacle_end: float
    boxes: tuple[Box, ...] = ()
    pit: tuple[float, float] | None = None  #: gap only: the pit's x interval


@dataclass(frozen=True)
class Shape:
    """An obstacle's proportions besides its size (m); None keeps the module's: stairs of ``stair_count`` steps of
    ``tread`` up, a `STAIR_LANDING` top and as many down; a step's block ``length`` along the track; the
    segment's own ``approach`` (flat run-up) and ``landing`` (flat ground after the obstacle: for a gap, the
    platform beyond the pit before the next segment's approach) instead of the track's. ``segment``: the index of the
    track file's segment it applies to, None for every segment (track files only)."""

    stair_count: int | None = None
    tread: float | None = None
    length: float | None = None
    approach: float | None = None
    landing: float | None = None
    segment: int | None = None

    def __post_init__(self) -> None:
        if self.stair_count is not None and not 1 <= self.stair_count <= MAX_STAIR_COUNT:
            raise FieldError("stair_count", f"must be 1..{MAX_STAIR_COUNT}, got {self.stair_count}")
        for name, top in (("tread", 2.0), ("length", 10.0)):
            value = getattr(self, name)
            if value is not None and not 0.05 <= value <= top:
                raise FieldError(name, f"must be within [0.05, {top:g}] m, got {value}")
        for name in ("approach", "landing"):
            value = getattr(self, name)
            if value is not None and not 0.0 <= value <= 20.0:
                raise FieldError(name, f"must be within [0, 20] m, got {value}")
        if self.segment is not None and self.segment < 0:
            raise FieldError("segment", f"must be >= 0, got {self.segment}")


#: The module's proportions.
DEFAULT_SHAPE = Shape()


#: `Terrain.height_at` looks at all boxes at once up to this many box-point pairs (a trial's height map over its
#: track: 31 boxes x 187 points), box by box beyond.
_TABLE_MAX_ELEMENTS = 1 << 16


@dataclass(frozen=True)
class _BoxTable:
    """The boxes' parameters as (B, 1) columns, with each box's constants as `Box.top_height_at` computes them."""

    boxes: tuple[Box, ...]
    cx: np.ndarray
    cy: np.ndarray
    cz: np.ndarray
    hz_s: np.ndarray  # hz * sin(pitch)
    hz_c: np.ndarray  # hz * cos(pitch)
    c: np.ndarray
    s: np.ndarray
    hx_tol: np.ndarray  # hx + 1e-12
    hy_tol: np.ndarray  # hy + 1e-12

    @classmethod
    def of(cls, boxes: list[Box]) -> _BoxTable:
        def column(values: list[float]) -> np.ndarray:
            return np.array(values, dtype=np.float64).reshape(-1, 1)

        c = [math.cos(b.pitch) for b in boxes]
        s = [math.sin(b.pitch) for b in boxes]
        return cls(
            boxes=tuple(boxes),
            cx=column([b.center[0] for b in boxes]),
            cy=column([b.center[1] for b in boxes]),
            cz=column([b.center[2] for b in boxes]),
            hz_s=column([b.half_size[2] * si for b, si in zip(boxes, s)]),
            hz_c=column([b.half_size[2] * ci for b, ci in zip(boxes, c)]),
            c=column(c),
            s=column(s),
            hx_tol=column([b.half_size[0] + 1e-12 for b in boxes]),
            hy_tol=column([b.half_size[1] + 1e-12 for b in boxes]),
        )

    def built_from(self, boxes: list[Box]) -> bool:
        return len(boxes) == len(self.boxes) and all(map(operator.is_, boxes, self.boxes))

    def tops(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(B, N): each box's top-face height above the N points (flattened ``x``, ``y``), -inf off its top."""
        x, y = x.reshape(1, -1), y.reshape(1, -1)
        a = (x - self.cx - self.hz_s) / self.c  # position along the box's own x axis on its top face
        z = self.cz - a * self.s + self.hz_c
        inside = (np.abs(a) <= self.hx_tol) & (np.abs(y - self.cy) <= self.hy_tol)
        return np.where(inside, z, -np.inf)


@dataclass
class Terrain:
    """Box terrain. ``ground_z`` is the plane's height; ``boxes`` the geoms; ``segments`` the level boundaries."""

    boxes: list[Box] = field(default_factory=list)
    ground_z: float = 0.0
    segments: list[Segment] = field(default_factory=list)
    finish_x: float = math.inf
    width: float = 2.0
    name: str = "flat"
    _table: _BoxTable | None = field(default=None, init=False, repr=False, compare=False)

    def height_at(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Surface height (m) at world points (vectorised over any matching shapes of ``x`` and ``y``)."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
        height = np.full(x.shape, self.ground_z)
        boxes = self.boxes
        if not boxes:
            return height
        if len(boxes) * x.size > _TABLE_MAX_ELEMENTS:  # a large grid over many boxes: box by box, in bounded memory
            for box in boxes:
                np.maximum(height, box.top_height_at(x, y), out=height)
            return height
        # Every box at once (a trial's track has up to 31 and is asked every period for the base, the feet and the
        # height map: box by box that cost more than the physics). `_BoxTable.tops` is each box's
        # `Box.top_height_at`, element by element the same operations; the maximum over boxes is exact in any
        # order, so the heights are the loop's to the bit.
        table = self._table
        if table is None or not table.built_from(boxes):
            table = self._table = _BoxTable.of(boxes)
        np.maximum(height, table.tops(x, y).max(axis=0).reshape(x.shape), out=height)
        return height

    def heights(self, points_xy: np.ndarray) -> np.ndarray:
        """Surface height (m) below world (x, y) points, shape (..., 2) -> (...). Bound to a terrain it is the
        recorder's ``terrain_heights`` in a form that pickles (a writer process of its own can call it)."""
        pts = np.asarray(points_xy, dtype=np.float64)
        return self.height_at(pts[..., 0], pts[..., 1])

    @property
    def level_bounds(self) -> list[tuple[float, float]]:
        """(x_start, x_end) of each segment, in order."""
        return [(s.x_start, s.x_end) for s in self.segments]

    def segment_at(self, x: float) -> Segment | None:
        """The segment whose level boundary contains ``x`` (None before the first or after the last)."""
        for seg in self.segments:
            if seg.x_start <= x < seg.x_end:
                return seg
        return None


# --------------------------------------------------------------------------------------------------- builders
def _obstacle(
    kind: str, size: float, x: float, width: float, shape: Shape = DEFAULT_SHAPE
) -> tuple[float, list[Box], tuple[float, float] | None]:
    """Boxes of one obstacle starting at ``x``: (length along x, boxes, pit interval)."""
    hy = width / 2
    block = STEP_LENGTH if shape.length is None else shape.length
    count = STAIR_COUNT if shape.stair_count is None else shape.stair_count
    tread = STAIR_TREAD if shape.tread is None else shape.tread
    if kind == "flat":
        return FLAT_LENGTH, [], None
    if kind == "gap":
        return size, [], (x, x + size)
    if kind == "step":
        return block, [Box((x + block / 2, 0.0, size / 2), (block / 2, hy, size / 2))], None
    if kind == "hurdle":
        bar = Box((x + HURDLE_THICKNESS / 2, 0.0, size / 2), (HURDLE_THICKNESS / 2, hy, size / 2))
        return HURDLE_THICKNESS, [bar], None
    if kind == "stairs":
        # box k (height k * rise) spans from its up-step to its mirrored down-step; the top box is the landing
        total = 2 * (count - 1) * tread + STAIR_LANDING
        boxes = []
        for k in range(1, count + 1):
            inset = (k - 1) * tread
            length = total - 2 * inset
            boxes.append(Box((x + inset + length / 2, 0.0, k * size / 2), (length / 2, hy, k * size / 2)))
        return total, boxes, None
    if kind == "ramp":
        alpha = math.radians(size)
        rise = RAMP_RUN * math.tan(alpha)
        slab = RAMP_RUN / math.cos(alpha) / 2
        boxes = []
        for sign, x0 in ((1, x), (-1, x + RAMP_RUN + RAMP_TOP)):
            normal = np.array([-sign * math.sin(alpha), 0.0, math.cos(alpha)])
            face_centre = np.array([x0 + RAMP_RUN / 2, 0.0, rise / 2])
            centre = face_centre - RAMP_SLAB * normal
            boxes.append(Box(tuple(centre), (slab, hy, RAMP_SLAB), pitch=-sign * alpha))
        if RAMP_TOP > 0 and rise > 0:
            boxes.append(Box((x + RAMP_RUN + RAMP_TOP / 2, 0.0, rise / 2), (RAMP_TOP / 2, hy, rise / 2)))
        return 2 * RAMP_RUN + RAMP_TOP, boxes, None
    raise ValueError(f"unknown terrain kind {kind!r} (known: {', '.join(KINDS)})")


Piece = tuple[str, int | None, float] | tuple[str, int | None, float, Shape]


def chain(
    pieces: list[Piece],
    *,
    width: float = 2.0,
    approach: float = 1.5,
    landing: float = 1.5,
    name: str = "track",
    pit_depth: float = PIT_DEPTH,
) -> Terrain:
    """A track of segments ``(kind, level, size)`` or ``(kind, level, size, shape)`` one after another from x = 0
    (see the module conventions); a `Shape` sets the segment's proportions; ``pit_depth`` (m) how far below the
    track a gap's floor lies (the trials': `PIT_DEPTH`)."""
    if not pieces:
        raise ValueError("a track needs at least one segment")
    if width <= 0 or approach < 0 or landing < 0:
        raise ValueError("width must be positive, approach and landing >= 0")
    if not 0.05 <= pit_depth <= 10.0:
        raise ValueError(f"pit_depth must be within [0.05, 10] m, got {pit_depth}")
    segments: list[Segment] = []
    x = 0.0
    for piece in pieces:
        kind, level, size = piece[:3]
        shape = piece[3] if len(piece) > 3 else DEFAULT_SHAPE
        run = approach if shape.approach is None else shape.approach
        after = landing if shape.landing is None else shape.landing
        length, boxes, pit = _obstacle(kind, size, x + run, width, shape)
        end = x + run + length + after
        segments.append(Segment(kind, level, size, x, end, x + run, x + run + length, tuple(boxes), pit))
        x = end
    start, stop = -START_BACK, x + RUN_OUT
    pits = [s.pit for s in segments if s.pit is not None]
    boxes = [b for s in segments for b in s.boxes]
    ground_z = 0.0
    if pits:
        ground_z = -pit_depth
        edges = [start, *[e for p in pits for e in p], stop]
        floor = [
            Box(((a + b) / 2, 0.0, -pit_depth / 2), ((b - a) / 2, width / 2, pit_depth / 2))
            for a, b in zip(edges[::2], edges[1::2])
            if b > a
        ]
        boxes = floor + boxes
    finish = segments[-1].obstacle_end + FINISH_PAST
    return Terrain(boxes=boxes, ground_z=ground_z, segments=segments, finish_x=finish, width=width, name=name)


def build_track(kind: str, level: int, **kwargs: float) -> Terrain:
    """One obstacle of ``kind`` at difficulty ``level`` (1-10)."""
    return chain([(kind, level, size_for_level(kind, level))], name=f"{kind}_{level}", **kwargs)


def build_column(kind: str, levels: range | list[int] = LEVELS, **kwargs: float) -> Terrain:
    """Levels 1-10 of ``kind`` one after another (the paper's Table III protocol); ``segments[i]`` is level i+1."""
    return chain([(kind, lv, size_for_level(kind, lv)) for lv in levels], name=f"{kind}_column", **kwargs)


# --------------------------------------------------------------------------------------------------- YAML tracks
@dataclass(frozen=True)
class SegmentSpec:
    """One YAML segment: ``kind`` with a ``level`` (1-10), a list of ``levels`` (a column), or an explicit ``size``."""

    kind: Kind
    level: int | None = None
    levels: list[int] | None = None
    size: float | None = None

    def __post_init__(self) -> None:
        given = [n for n in ("level", "levels", "size") if getattr(self, n) is not None]
        if self.kind != "flat" and len(given) != 1:
            raise FieldError("level", "give exactly one of level, levels, size")
        for lv in ([self.level] if self.level is not None else []) + list(self.levels or []):
            if lv not in LEVELS:
                raise FieldError("level", f"levels are 1..10, got {lv}")
        if self.size is not None and not self.size >= 0:
            raise FieldError("size", "must be >= 0")
        if self.kind == "ramp" and self.size is not None and self.size >= 60:
            raise FieldError("size", "ramp slope is in degrees and must be below 60")

    def pieces(self) -> list[tuple[str, int | None, float]]:
        if self.size is not None:
            return [(self.kind, None, self.size)]
        if self.levels is not None:
            return [(self.kind, lv, size_for_level(self.kind, lv)) for lv in self.levels]
        level = self.level or 1
        return [(self.kind, self.level, size_for_level(self.kind, level))]


@dataclass(frozen=True)
class TrackFile:
    """A track file in ``scenarios/terrains/``."""

    name: str
    segments: list[SegmentSpec]
    description: str = ""
    width: float = 2.0
    approach: float = 1.5
    landing: float = 1.5
    #: Proportions of segments (each `Shape` names its ``segment`` index, or none for every segment; a later
    #: one sets what an earlier one left). Kept apart from ``segments`` so that the files without them keep their
    #: trial ids (an id encodes the whole track file).
    shapes: list[Shape] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.segments:
            raise FieldError("segments", "a track needs at least one segment")
        for shape in self.shapes:
            if shape.segment is not None and shape.segment >= len(self.segments):
                raise FieldError("shapes", f"segment {shape.segment}: the track has {len(self.segments)} segments")
        if self.width <= 0:
            raise FieldError("width", "must be positive")
        if self.approach < 0 or self.landing < 0:
            raise FieldError("approach", "approach and landing must be >= 0")

    def shape(self, index: int) -> Shape:
        """Segment ``index``'s proportions: the shapes that apply to it, later ones over earlier ones."""
        merged: dict[str, object] = {}
        for shape in self.shapes:
            if shape.segment is None or shape.segment == index:
                given = {f.name: getattr(shape, f.name) for f in fields(Shape)}
                merged.update({k: v for k, v in given.items() if v is not None})
        merged.pop("segment", None)
        return Shape(**merged)  # type: ignore[arg-type]


def track_from_file(spec: TrackFile) -> Terrain:
    pieces: list[Piece] = []
    for i, seg in enumerate(spec.segments):
        shape = spec.shape(i)
        pieces.extend(p if shape == DEFAULT_SHAPE else (*p, shape) for p in seg.pieces())
    return chain(pieces, width=spec.width, approach=spec.approach, landing=spec.landing, name=spec.name)


# --------------------------------------------------------------------------------------------------- training patches
class PatchConfig(Protocol):
    """What a training patch is drawn from (``pie_deploy.train.config.TerrainConfig`` has these): a ``size`` x
    ``size`` m patch of ``tile`` m tiles centred on the spawn, rough tops up to ``level * step_per_level`` m, an
    obstacle patch with probability ``stairs_p`` (rises ``level * stair_rise_per_level`` m), a share ``step_share``
    of them single steps, moved out by up to ``step_spread`` tiles. Track patches (`draw_track_patch`): one
    obstacle of ``track_kinds`` at the trials' size for the level, its proportions drawn uniformly in the ranges
    ``stair_count`` (integers, inclusive), ``tread``, ``block_length``, ``landing``, ``approach`` and ``width`` (m),
    a gap's floor ``pit_depth`` (m) below the track; where the config has ``size_jitter`` J > 0, a track's obstacle
    above level 1 is its level's size less a share U(0, J) of the step to the level below's; where it has
    ``track_chain`` (low, high), a track chains low to high such obstacles."""

    size: float
    tile: float
    step_per_level: float
    stairs_p: float
    stair_rise_per_level: float
    step_share: float
    step_spread: int
    track_kinds: tuple[str, ...]
    stair_count: tuple[int, int]
    tread: tuple[float, float]
    block_length: tuple[float, float]
    landing: tuple[float, float]
    approach: tuple[float, float]
    width: tuple[float, float]
    pit_depth: tuple[float, float]


#: Depth of every tile below z = 0 (m): tiles are slabs from -BASE_DEPTH up to their top.
BASE_DEPTH = 0.1
#: Top of a flat tile (m): just under the ground plane, which then carries the robot alone. Deep enough that no
#: foot's bounding box reaches them (MuJoCo then skips their narrow phase: flat robots step about 25 % faster), and
#: so that a foot never touches a plane and a box at the same height (two contacts for one).
FLAT_SINK = -0.05
#: A staircase patch (rings of tiles around the spawn, in tread units): up, a landing, down again.
STAIR_RINGS = (0, 1, 2, 3, 3, 2, 1)
#: A single-step patch (the trials' step terrain: one rise, a 1 m top, one drop): rings 1-2 raised one rise.
STEP_RINGS = (0, 1, 1, 0, 0, 0, 0)


def tile_centres(cfg: PatchConfig) -> np.ndarray:
    """(n_tiles, 2) centres (m) of the patch's tiles, row-major in x then y."""
    n = round(cfg.size / cfg.tile)
    c = (np.arange(n) + 0.5) * cfg.tile - cfg.size / 2
    xx, yy = np.meshgrid(c, c, indexing="ij")
    return np.stack([xx.ravel(), yy.ravel()], axis=-1)


def draw_patch(level: int, cfg: PatchConfig, rng: np.random.Generator) -> tuple[np.ndarray, bool]:
    """(tile tops (n_tiles,) in m, obstacle patch?) at curriculum ``level`` (0 = flat): tops uniform in
    [0, level * step_per_level], or (probability ``stairs_p``) an obstacle patch of rings of tiles around the
    spawn, ring k at ``rings[k] * level * stair_rise_per_level``: a staircase (`STAIR_RINGS`) or, for a share
    ``step_share`` of them, a single step (`STEP_RINGS`, moved out by 0 to ``step_spread`` rings). Every
    robot's patch has the same number of boxes whatever its level (``mujoco.rollout`` steps models of one size
    signature), so a level only changes box heights; flat tiles are sunk to `FLAT_SINK`."""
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


def patch_terrain(tops: np.ndarray, cfg: PatchConfig) -> Terrain:
    """The patch as a `Terrain` of one box per tile (what `hal.sim.model.build_model` adds); the
    patch is centred on the spawn point (0, 0) and the plane at z = 0 lies beyond it."""
    half = cfg.tile / 2
    boxes = []
    for (x, y), top in zip(tile_centres(cfg), tops):
        h = float(top)
        centre = (float(x), float(y), (h - BASE_DEPTH) / 2)
        boxes.append(Box(center=centre, half_size=(half, half, (h + BASE_DEPTH) / 2)))
    return Terrain(boxes=boxes, width=cfg.size, name="rough")


def patch_height(tops: np.ndarray, xy: np.ndarray, cfg: PatchConfig) -> np.ndarray:
    """Terrain height (m) under world points ``xy`` (N, ..., 2) for per-robot tile tops ``tops`` (N, n_tiles):
    the tile's top (or the plane, for a sunk tile) inside the patch, 0 outside. Vectorised over robots."""
    n = round(cfg.size / cfg.tile)
    ij = np.floor((xy + cfg.size / 2) / cfg.tile).astype(np.int64)
    inside = np.all((ij >= 0) & (ij < n), axis=-1)
    flat = np.clip(ij[..., 0], 0, n - 1) * n + np.clip(ij[..., 1], 0, n - 1)
    rows = np.arange(len(tops)).reshape((-1,) + (1,) * (flat.ndim - 1))
    return np.where(inside, np.maximum(tops[rows, flat], 0.0), 0.0)


#: Where a track patch parks the boxes it does not use (every patch has the same box count): far beyond any ray's
#: reach and any robot, so that neither the depth camera nor the collision detection ever tests them.
PARKED = Box((1000.0, 0.0, -10.0), (0.01, 0.01, 0.01))


#: The most obstacles a training track chains (`PatchConfig`'s optional ``track_chain``).
MAX_TRACK_CHAIN = 4


def draw_track_patch(
    level: int, cfg: PatchConfig, rng: np.random.Generator, n_boxes: int, kind: str | None = None
) -> Terrain:
    """A training track from the trials' generator (`chain`): one obstacle of ``kind`` (None: a kind drawn from
    ``cfg.track_kinds``) at its size for ``level`` (1-10, the trials' levels), proportions drawn per patch (see
    `PatchConfig`), the robot's start at x = 0 facing +x; padded with `PARKED` boxes to ``n_boxes``. Where ``cfg``
    has a ``track_chain`` (low, high) other than (1, 1), low to high such obstacles, drawn after the first's draws
    (so one obstacle leaves the random stream as it was): each later one with its own size and landing and no
    run-up."""
    if kind is None:
        kind = cfg.track_kinds[int(rng.integers(len(cfg.track_kinds)))]
    lv = int(np.clip(level, 1, 10))
    shape = Shape(
        stair_count=int(rng.integers(cfg.stair_count[0], cfg.stair_count[1] + 1)),
        tread=float(rng.uniform(*cfg.tread)),
        length=float(rng.uniform(*cfg.block_length)),
        approach=float(rng.uniform(*cfg.approach)),
        landing=float(rng.uniform(*cfg.landing)),
    )
    width = float(rng.uniform(*cfg.width))
    # a gap's depth drawn only where the range is not one value, so that runs without it keep their random stream
    low, high = cfg.pit_depth
    depth = float(rng.uniform(low, high)) if kind == "gap" and high > low else float(high)
    jitter = float(getattr(cfg, "size_jitter", 0.0))

    def draw_size() -> float:
        size = size_for_level(kind, lv)
        if jitter > 0 and lv > 1:  # drawn only when on, so that runs without it keep their random stream
            # between the level's size and the level below's: the curriculum's next obstacle is not a step of a level
            size -= float(rng.uniform(0.0, jitter)) * (size - size_for_level(kind, lv - 1))
        return size

    pieces: list[Piece] = [(kind, lv, draw_size(), shape)]
    fewest, most = (int(c) for c in getattr(cfg, "track_chain", (1, 1)))
    count = int(rng.integers(fewest, most + 1)) if most > fewest else fewest  # (drawn only when a range, as the jitter)
    for _ in range(count - 1):
        later = replace(shape, approach=0.0, landing=float(rng.uniform(*cfg.landing)))
        pieces.append((kind, lv, draw_size(), later))
    name = f"{kind}_{lv}" if count == 1 else f"{kind}_{lv}x{count}"
    t = chain(pieces, width=width, name=name, pit_depth=depth)
    if len(t.boxes) > n_boxes:
        raise ValueError(f"a {kind} track of {len(t.boxes)} boxes does not fit a patch of {n_boxes}")
    t.boxes = t.boxes + [PARKED] * (n_boxes - len(t.boxes))
    return t


@dataclass(frozen=True)
class TrackProfile:
    """A track's surface as a step function of x, for vectorised look-ups over many robots: ``heights[k]`` (m) on
    ``[edges[k-1], edges[k])`` within ``|y| <= half_width``, ``ground_z`` beside the track. Exact for tracks of
    untilted boxes (every kind but ramp)."""

    edges: np.ndarray  #: (K,) ascending x (m), padded with +inf
    heights: np.ndarray  #: (K + 1,)
    half_width: float
    ground_z: float


def track_profile(terrain: Terrain, n_edges: int) -> TrackProfile:
    """The `TrackProfile` of ``terrain`` (parked boxes left out) with its edges padded to ``n_edges``."""
    boxes = [b for b in terrain.boxes if b is not PARKED]
    if any(b.pitch for b in boxes):
        raise ValueError("a track profile needs untilted boxes (no ramps)")
    xs = np.unique([x for b in boxes for x in (b.center[0] - b.half_size[0], b.center[0] + b.half_size[0])])
    if len(xs) > n_edges:
        raise ValueError(f"{len(xs)} edges do not fit {n_edges}")
    probe = np.r_[xs[0] - 1.0, (xs[1:] + xs[:-1]) / 2, xs[-1] + 1.0] if len(xs) else np.zeros(1)
    heights = terrain.height_at(probe, np.zeros_like(probe))
    edges = np.full(n_edges, np.inf)
    edges[: len(xs)] = xs
    padded = np.full(n_edges + 1, heights[-1])
    padded[: len(heights)] = heights
    return TrackProfile(edges, padded, terrain.width / 2, terrain.ground_z)


def profile_height(edges: np.ndarray, heights: np.ndarray, half_width: np.ndarray, ground_z: np.ndarray,
                   xy: np.ndarray) -> np.ndarray:  # fmt: skip
    """Heights (m) under world points ``xy`` (N, ..., 2) of N robots' track profiles stacked: ``edges`` (N, K),
    ascending in each row (`track_profile`'s), ``heights`` (N, K + 1), ``half_width`` and ``ground_z`` (N,).
    Vectorised over points, one binary search per robot."""
    lead = (-1,) + (1,) * (xy.ndim - 2)
    x = xy[..., 0]
    # the step each point is on: how many edges lie at or below it. A binary search in each robot's sorted edges
    # (a comparison of every point with every edge cost the student's rollout 8 % of its time: 2 x 196 edges a
    # robot, 187 height-map points); a NaN compares false with every edge, so it is on the first step
    k = np.empty(x.shape, dtype=np.intp)
    for i in range(len(edges)):
        k[i] = np.searchsorted(edges[i], x[i], side="right")
    k[np.isnan(x)] = 0
    rows = np.arange(len(edges)).reshape(lead)
    h = heights[rows, k]
    inside = np.abs(xy[..., 1]) <= half_width.reshape(lead)
    return np.where(inside, h, ground_z.reshape(lead))
