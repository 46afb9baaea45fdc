"""The policy card: the contract a policy was trained under.

A card travels inside the ONNX file (``metadata_props`` key :data:`METADATA_KEY`, JSON) and can be given or
overridden by a YAML file beside it. It decides every number between the robot state and the joint command:
joint order (policy order, mapped to SDK order by name), stand pose, gains, action scale and clip, the observation
terms with their scales and clips, history length and order, the depth pipeline, the height-map grid, the
control rate, and the names and shapes of the graph's inputs and outputs.

Three kinds of policy are described:

* ``pie``: proprio history ``[1, H1, 45]`` + depth stack ``[1, H2, H, W]`` + recurrent state -> action + estimates.
* ``mlp``: the vendor's blind Lite3 policy shape, ``obs [1, 45] -> actions [1, 12]``.
* ``mlp_history``: a blind policy over a proprio history ``[1, H1, 45]`` (or flattened ``[1, H1*45]``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from hal.errors import FieldError
from pie_deploy.config.schema import build, deep_merge, read_yaml, to_dict

#: Version 2 added ``provenance``, ``weights_sha256`` and ``control.max_target_step``; version-1 cards (none of
#: them) still load.
CARD_VERSION = 2
SUPPORTED_CARD_VERSIONS = (1, 2)
#: The provenance keys a version-2 card's ``provenance`` block must carry (values free-form).
#: The words of a provenance ``validation`` entry that mark a policy as never run on a robot.
SIM_ONLY_MARK = "never validated on hardware"
PROVENANCE_KEYS = ("trainer", "steps", "wall_time_s", "seed", "git_commit", "terrain", "randomisation", "validation")
METADATA_KEY = "pie_deploy.card"
NUM_ACTIONS = 12

#: Observation terms a card may list, with their sizes. Order in o_t is the card's order.
TERM_SIZES: dict[str, int] = {
    "base_ang_vel": 3,  # body-frame angular velocity, rad/s
    "projected_gravity": 3,  # unit gravity direction in the body frame
    "command": 3,  # vx m/s, vy m/s, wz rad/s
    "joint_pos": 12,  # q - stand pose, rad, policy order
    "joint_vel": 12,  # dq, rad/s, policy order
    "last_action": 12,  # the previous raw action (before scale), policy order
}

#: Estimator outputs the tool knows how to use, with their meaning.
ESTIMATE_NAMES = ("v_hat", "foot_clearance", "height_map", "next_obs", "z")

PolicyKind = Literal["pie", "mlp", "mlp_history"]


def _per_joint(value: float | list[float], name: str, n: int = NUM_ACTIONS) -> np.ndarray:
    if isinstance(value, list):
        if len(value) != n:
            raise FieldError(name, f"expected one value or {n} values, got {len(value)}")
        return np.asarray(value, dtype=np.float64)
    return np.full(n, float(value))


@dataclass(frozen=True)
class ObsTerm:
    """One term of o_t: raw value x ``scale`` (one value or one per element), then clipped to +-``clip``."""

    name: str
    scale: float | list[float] = 1.0
    clip: float | None = None

    def __post_init__(self) -> None:
        if self.name not in TERM_SIZES:
            raise FieldError("name", f"unknown observation term {self.name!r} (known: {', '.join(TERM_SIZES)})")
        _per_joint(self.scale, "scale", self.size)
        if self.clip is not None and self.clip <= 0:
            raise FieldError("clip", "must be positive")

    @property
    def size(self) -> int:
        return TERM_SIZES[self.name]

    @property
    def scale_array(self) -> np.ndarray:
        return _per_joint(self.scale, "scale", self.size)


@dataclass(frozen=True)
class ObservationSpec:
    terms: list[ObsTerm]
    clip: float = 100.0
    history_length: int = 1
    history_order: Literal["oldest_first", "newest_first"] = "oldest_first"
    #: What fills the history at an episode start: zeros, or copies of the first observation.
    history_reset: Literal["zeros", "first_observation"] = "first_observation"

    def __post_init__(self) -> None:
        if not self.terms:
            raise FieldError("terms", "at least one observation term is needed")
        names = [t.name for t in self.terms]
        if len(set(names)) != len(names):
            raise FieldError("terms", "each term may appear once")
        if self.history_length < 1:
            raise FieldError("history_length", "must be >= 1")
        if self.clip <= 0:
            raise FieldError("clip", "must be positive")

    @property
    def size(self) -> int:
        return sum(t.size for t in self.terms)

    def slices(self) -> dict[str, slice]:
        """Where each term lives inside o_t."""
        out, start = {}, 0
        for term in self.terms:
            out[term.name] = slice(start, start + term.size)
            start += term.size
        return out


@dataclass(frozen=True)
class DepthSpec:
    """How a raw z16 frame becomes the network input (extreme-parkour lineage defaults).

    Crop is in source pixels (top, bottom, left, right). Metres are clipped to [near, far], then normalised as
    ``d * norm_scale + norm_offset``. ``delay_frames`` 1 means the policy sees the previous frame.
    """

    source_width: int = 106
    source_height: int = 60
    crop: tuple[int, int, int, int] = (0, 2, 4, 4)
    near: float = 0.0
    far: float = 2.0
    norm_scale: float = 0.5
    norm_offset: float = -0.5
    #: What a pixel without a measurement (z16 0) becomes before clipping: kept 0, the far clip, or inpainted.
    hole_filling: Literal["none", "far", "inpaint"] = "none"
    height: int = 58
    width: int = 87
    interpolation: Literal["nearest", "linear", "cubic", "area"] = "linear"
    rate_hz: float = 10.0
    delay_frames: int = 1
    stack: int = 2
    #: Depth older than this leads to the fallback (s).
    max_age_s: float = 0.35
    stale_fallback: Literal["damp", "hold_last"] = "damp"
    #: The camera the policy was trained with: horizontal FOV, mount position (base frame) and pitch (down
    #: positive), with the ranges randomised in training. ``pie-deploy calibrate camera`` compares against them.
    hfov_deg: float = 87.0
    camera_position: list[float] = field(default_factory=lambda: [0.255, 0.0, 0.0725])
    camera_position_range: float = 0.01
    camera_pitch_deg: float = 20.0
    camera_pitch_range_deg: float = 1.0

    def __post_init__(self) -> None:
        if self.source_width < 1 or self.source_height < 1:
            raise FieldError("source_width" if self.source_width < 1 else "source_height", "must be positive")
        top, bottom, left, right = self.crop
        if min(self.crop) < 0 or top + bottom >= self.source_height or left + right >= self.source_width:
            raise FieldError("crop", "crop must be >= 0 and leave pixels in the image")
        if self.near < 0:
            raise FieldError("near", "must be >= 0")
        if self.far <= self.near:
            raise FieldError("far", f"must be above near ({self.near})")
        if self.height < 1:
            raise FieldError("height", "network input size must be positive")
        if self.width < 1:
            raise FieldError("width", "network input size must be positive")
        if self.rate_hz <= 0:
            raise FieldError("rate_hz", "must be positive")
        if self.delay_frames < 0:
            raise FieldError("delay_frames", "must be >= 0")
        if self.stack < 1:
            raise FieldError("stack", "must be >= 1")
        if self.max_age_s <= 0:
            raise FieldError("max_age_s", "must be positive")
        if self.norm_scale == 0:
            raise FieldError("norm_scale", "must not be 0 (it would erase the image)")
        if not 0 < self.hfov_deg < 180:
            raise FieldError("hfov_deg", "must be within (0, 180) degrees")
        if len(self.camera_position) != 3:
            raise FieldError("camera_position", "expected 3 values")
        if self.camera_position_range < 0:
            raise FieldError("camera_position_range", "must be >= 0")
        if not -90 < self.camera_pitch_deg < 90:
            raise FieldError("camera_pitch_deg", "must be within (-90, 90) degrees")
        if self.camera_pitch_range_deg < 0:
            raise FieldError("camera_pitch_range_deg", "must be >= 0")

    @property
    def input_shape(self) -> tuple[int, int, int, int]:
        return (1, self.stack, self.height, self.width)


@dataclass(frozen=True)
class HeightMapSpec:
    """Grid of the height map m_t in the base yaw frame (legged_gym defaults: 17 x 11 = 187 points).

    Value per point: ``clip(base_z - offset - terrain_z, -clip, clip) * scale``.
    """

    x_range: tuple[float, float] = (-0.8, 0.8)
    y_range: tuple[float, float] = (-0.5, 0.5)
    spacing: float = 0.1
    offset: float = 0.5
    clip: float = 1.0
    scale: float = 5.0

    def __post_init__(self) -> None:
        if self.spacing <= 0:
            raise FieldError("spacing", "must be positive")
        if self.x_range[0] > self.x_range[1]:
            raise FieldError("x_range", "ranges must be (low, high)")
        if self.y_range[0] > self.y_range[1]:
            raise FieldError("y_range", "ranges must be (low, high)")
        if self.clip <= 0:
            raise FieldError("clip", "must be positive")
        if self.scale == 0:
            raise FieldError("scale", "must not be 0")

    def axes(self) -> tuple[np.ndarray, np.ndarray]:
        nx = int(round((self.x_range[1] - self.x_range[0]) / self.spacing)) + 1
        ny = int(round((self.y_range[1] - self.y_range[0]) / self.spacing)) + 1
        return np.linspace(*self.x_range, nx), np.linspace(*self.y_range, ny)

    def points(self) -> np.ndarray:
        """(N, 2) grid points, x-major (all y for the first x, then the next x)."""
        xs, ys = self.axes()
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        return np.stack([gx.ravel(), gy.ravel()], axis=1)

    def world_points(self, base_xy: np.ndarray, yaw: np.ndarray | float) -> np.ndarray:
        """The grid (..., N, 2) in world x, y (m) for bases at ``base_xy`` (..., 2) with heading ``yaw`` (..., rad)."""
        g = self.points()
        c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
        x = g[:, 0] * c - g[:, 1] * s + base_xy[..., 0, None]
        y = g[:, 0] * s + g[:, 1] * c + base_xy[..., 1, None]
        return np.stack([x, y], axis=-1)

    def metres(self, base_z: np.ndarray | float, terrain_z: np.ndarray) -> np.ndarray:
        """Each point's value in metres, ``clip(base_z - offset - terrain_z, -clip, clip)`` (times ``scale`` is what
        the network outputs); ``terrain_z`` (..., N) under :meth:`world_points`, ``base_z`` (...)."""
        return np.clip(np.asarray(base_z)[..., None] - self.offset - terrain_z, -self.clip, self.clip)

    @property
    def size(self) -> int:
        xs, ys = self.axes()
        return len(xs) * len(ys)


@dataclass(frozen=True)
class ControlSpec:
    """Joint targets: ``q_target = stand_pose + clip(action, -action_clip, action_clip) * action_scale``."""

    rate_hz: float
    stand_pose: list[float]
    kp: float | list[float]
    kd: float | list[float]
    action_scale: float | list[float]
    action_clip: float | None = None
    #: rad per control period: the largest target step training allowed (card version 2). None: the guard uses the
    #: motor's speed limit x the period (and always the profile's ``safety.max_target_step`` if tighter).
    max_target_step: float | None = None

    def __post_init__(self) -> None:
        if len(self.stand_pose) != NUM_ACTIONS:
            raise FieldError("stand_pose", f"expected {NUM_ACTIONS} values, got {len(self.stand_pose)}")
        for name in ("kp", "kd", "action_scale"):
            values = _per_joint(getattr(self, name), name)
            if np.any(values < 0):
                raise FieldError(name, "must be >= 0")
        if self.rate_hz <= 0:
            raise FieldError("rate_hz", "must be positive")
        if self.action_clip is not None and self.action_clip <= 0:
            raise FieldError("action_clip", "must be positive")
        if self.max_target_step is not None and not 0 < self.max_target_step <= 10:
            raise FieldError("max_target_step", "must be within (0, 10] rad per period")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def stand_pose_array(self) -> np.ndarray:
        return np.asarray(self.stand_pose, dtype=np.float64)

    @property
    def kp_array(self) -> np.ndarray:
        return _per_joint(self.kp, "kp")

    @property
    def kd_array(self) -> np.ndarray:
        return _per_joint(self.kd, "kd")

    @property
    def action_scale_array(self) -> np.ndarray:
        return _per_joint(self.action_scale, "action_scale")


@dataclass(frozen=True)
class IoSpec:
    """Names and shapes of the graph's inputs and outputs. ``estimates`` maps a known estimate name (see
    :data:`ESTIMATE_NAMES`) to the graph output that carries it."""

    proprio: str = "proprio_history"
    action: str = "action"
    depth: str | None = None
    recurrent_in: str | None = None
    recurrent_out: str | None = None
    recurrent_shape: list[int] = field(default_factory=list)
    estimates: dict[str, str] = field(default_factory=dict)
    #: Proprio input layout: ``[1, H1, 45]`` ("sequence"), ``[1, H1*45]`` ("flat"); for H1 = 1 both are [1, 45].
    proprio_layout: Literal["sequence", "flat"] = "sequence"
    #: Name of the visual-token tensor between the depth CNN and the rest of the graph. When given, the runner
    #: runs the depth part only when a new depth frame arrives and reuses its output in between.
    depth_features: str | None = None

    def __post_init__(self) -> None:
        unknown = sorted(set(self.estimates) - set(ESTIMATE_NAMES))
        if unknown:
            raise FieldError("estimates", f"unknown estimate {unknown[0]!r} (known: {', '.join(ESTIMATE_NAMES)})")
        for field_name in ("proprio", "action"):
            if not getattr(self, field_name):
                raise FieldError(field_name, "needs a graph tensor name")
        if any(d < 1 for d in self.recurrent_shape):
            raise FieldError("recurrent_shape", "every dimension must be >= 1")
        if (self.recurrent_in is None) != (self.recurrent_out is None):
            raise FieldError("recurrent_in", "recurrent_in and recurrent_out come together")
        if self.recurrent_in is not None and not self.recurrent_shape:
            raise FieldError("recurrent_shape", "needed when the policy has a recurrent state")
        if self.depth_features is not None and self.depth is None:
            raise FieldError("depth_features", "names a depth-feature tensor but the card names no depth input")


@dataclass(frozen=True)
class PolicyCard:
    name: str
    kind: PolicyKind
    joint_names: list[str]
    control: ControlSpec
    observation: ObservationSpec
    io: IoSpec
    card_version: int = CARD_VERSION
    description: str = ""
    #: False for reference/untrained policies: a contract and latency reference, not a controller.
    trained: bool = True
    depth: DepthSpec | None = None
    height_map: HeightMapSpec | None = None
    #: Velocity command ranges the policy was trained on: vx, vy (m/s), wz (rad/s).
    command_ranges: list[tuple[float, float]] = field(default_factory=lambda: [(0.0, 1.5), (0.0, 0.0), (-1.2, 1.2)])
    #: Network sizes (written by the exporter; free-form for other policies).
    model: dict[str, Any] = field(default_factory=dict)
    #: Where a trained policy came from (card version 2): the ``PROVENANCE_KEYS``; ``validation`` says whether it
    #: ever ran on hardware (the trainer writes "trained in simulation only; never validated on hardware").
    provenance: dict[str, Any] | None = None
    #: SHA-256 of the graph's weights (card version 2; :func:`pie_deploy.policy.runner.weights_sha256`): the runner
    #: refuses a file whose weights no longer match. Written by the exporter.
    weights_sha256: str | None = None

    def __post_init__(self) -> None:
        if not self.name:
            raise FieldError("name", "a card needs a name")
        if self.card_version not in SUPPORTED_CARD_VERSIONS:
            raise FieldError("card_version", f"unsupported card version {self.card_version} (this tool reads 1, 2)")
        if self.provenance is not None:
            if self.card_version < 2:
                raise FieldError("provenance", "needs card_version 2")
            missing = [k for k in PROVENANCE_KEYS if k not in self.provenance]
            if missing:
                raise FieldError("provenance", f"missing {', '.join(missing)}")
        if self.weights_sha256 is not None:
            if self.card_version < 2:
                raise FieldError("weights_sha256", "needs card_version 2")
            if len(self.weights_sha256) != 64 or any(c not in "0123456789abcdef" for c in self.weights_sha256):
                raise FieldError("weights_sha256", "expected 64 lower-case hex digits (a SHA-256)")
        if self.control.max_target_step is not None and self.card_version < 2:
            raise FieldError("control.max_target_step", "needs card_version 2")
        if len(self.joint_names) != NUM_ACTIONS or len(set(self.joint_names)) != NUM_ACTIONS:
            raise FieldError("joint_names", f"expected {NUM_ACTIONS} unique joint names")
        if self.kind == "pie" and self.depth is None:
            raise FieldError("depth", "a pie policy needs a depth spec")
        if self.depth is not None and self.io.depth is None:
            raise FieldError("io.depth", "the card has a depth spec but names no depth input")
        if "height_map" in self.io.estimates and self.height_map is None:
            raise FieldError("height_map", "the card names a height_map output but gives no grid")
        if len(self.command_ranges) != 3:
            raise FieldError("command_ranges", "expected 3 ranges (vx, vy, wz)")
        if any(lo > hi for lo, hi in self.command_ranges):
            raise FieldError("command_ranges", "each range must be (low, high)")

    @property
    def sim_only(self) -> bool:
        """True when the provenance says the policy never ran on hardware (as the trainer's own policies say)."""
        return self.provenance is not None and SIM_ONLY_MARK in str(self.provenance.get("validation", ""))

    # ---- derived sizes -------------------------------------------------------------------------------------

    @property
    def obs_size(self) -> int:
        return self.observation.size

    @property
    def proprio_input_shape(self) -> tuple[int, ...]:
        h = self.observation.history_length
        if h == 1 and self.kind == "mlp":
            return (1, self.obs_size)
        if self.io.proprio_layout == "flat":
            return (1, h * self.obs_size)
        return (1, h, self.obs_size)

    # ---- serialisation -------------------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    def to_yaml(self) -> str:
        import yaml

        return yaml.safe_dump(self.to_dict(), sort_keys=False)


def card_from_dict(data: dict[str, Any], source: str = "<card>") -> PolicyCard:
    """Build and validate a card; errors name ``source`` and the field."""
    return build(PolicyCard, data, source)


def load_card_yaml(path: str | Path, base: dict[str, Any] | None = None) -> PolicyCard:
    """Load a YAML card; with ``base`` (for example the card embedded in the ONNX file) it overrides that."""
    data = read_yaml(path)
    if base is not None:
        data = deep_merge(base, data)
    return card_from_dict(data, str(path))


def card_from_json(text: str, source: str) -> PolicyCard:
    from pie_deploy.errors import ConfigError

    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        raise ConfigError(source, METADATA_KEY, "embedded card is not valid JSON") from None
    if not isinstance(data, dict):
        raise ConfigError(source, METADATA_KEY, "embedded card is not a JSON object")
    return card_from_dict(data, source)


# ---- reference cards ---------------------------------------------------------------------------------------

LITE3_POLICY_JOINTS = [f"{leg}_{j}_joint" for leg in ("FL", "FR", "HL", "HR") for j in ("HipX", "HipY", "Knee")]
LEGGED_GYM_TERMS = [
    {"name": "base_ang_vel", "scale": 0.25},
    {"name": "projected_gravity", "scale": 1.0},
    {"name": "command", "scale": [2.0, 2.0, 0.25]},
    {"name": "joint_pos", "scale": 1.0},
    {"name": "joint_vel", "scale": 0.05},
    {"name": "last_action", "scale": 1.0},
]


def vendor_blind_card_dict() -> dict[str, Any]:
    """The vendor's blind Lite3 policy contract: ``obs [1,45] -> actions [1,12]``, kp 30 / kd 1, 50 Hz."""
    return {
        "name": "lite3-blind-mlp",
        "kind": "mlp",
        "description": "Blind MLP with the vendor's Lite3 RL interface.",
        "joint_names": list(LITE3_POLICY_JOINTS),
        "control": {
            "rate_hz": 50.0,
            "stand_pose": [0.0, -0.8, 1.6] * 4,
            "kp": 30.0,
            "kd": 1.0,
            "action_scale": [0.125, 0.25, 0.25] * 4,
        },
        "observation": {
            "terms": [
                {"name": "base_ang_vel", "scale": 0.25},
                {"name": "projected_gravity"},
                {"name": "command"},
                {"name": "joint_pos"},
                {"name": "joint_vel", "scale": 0.05},
                {"name": "last_action"},
            ],
            "history_length": 1,
        },
        "io": {"proprio": "obs", "action": "actions"},
    }


def pie_reference_card_dict() -> dict[str, Any]:
    """Card defaults for a PIE policy (the sizes of the project's reference export)."""
    return {
        "name": "pie-reference",
        "kind": "pie",
        "description": "PIE network layout; sizes as documented in policies/README.md.",
        "joint_names": list(LITE3_POLICY_JOINTS),
        "control": {
            "rate_hz": 50.0,
            "stand_pose": [0.0, -0.8, 1.6] * 4,
            "kp": 30.0,
            "kd": 1.0,
            "action_scale": 0.25,
            "action_clip": 4.8,
        },
        "observation": {
            "terms": [dict(t) for t in LEGGED_GYM_TERMS],
            "clip": 100.0,
            "history_length": 10,
            "history_order": "oldest_first",
            "history_reset": "first_observation",
        },
        "depth": {},
        "height_map": {},
        "io": {
            "proprio": "proprio_history",
            "depth": "depth",
            "recurrent_in": "h_in",
            "recurrent_out": "h_out",
            "recurrent_shape": [1, 1, 256],
            "action": "action",
            "estimates": {name: name for name in ESTIMATE_NAMES},
        },
    }
