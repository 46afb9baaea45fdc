"""What one trial is: a self-contained unit (terrain, level, seed, randomisation, camera errors, command phases,
time limits and termination rules) and its id.

`TrialSpec` carries everything a trial needs except the policy file itself, which it names by path and
checks by content hash. `trial_id` encodes a spec into a shell-safe token (readable prefix plus the whole
spec, compressed) and `spec_from_id` decodes it, so ``sim-check POLICY --replay TRIAL_ID`` reruns exactly the
same trial on any machine.
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from hal.errors import FieldError
from hal.sim.camera import CameraErrors
from hal.sim.model import ModelSource
from hal.sim.randomisation import Randomisation
from hal.sim.terrain import TrackFile
from pie_deploy.config.schema import build, to_dict
from pie_deploy.errors import UserError

#: Version of the trial-id encoding (first characters of the payload).
ID_VERSION = "t1"

TerminationReason = Literal[
    "completed", "fall_attitude", "fall_height", "body_collision", "off_track", "stuck", "safety", "timeout"
]
TERMINATION_REASONS: tuple[str, ...] = (
    "completed",
    "fall_attitude",
    "fall_height",
    "body_collision",
    "off_track",
    "stuck",
    "safety",
    "timeout",
)
TERRAIN_KINDS = ("flat", "step", "gap", "stairs", "hurdle", "ramp")
NUM_LEVELS = 10
#: rad/s: the largest yaw rate a phase's heading hold adds (the training commands' yaw-rate range).
HOLD_MAX_WZ = 1.0
#: Field metadata key: a field of a list item (a phase) added after trial ids existed, left out of the id at its
#: default (list items are otherwise encoded whole, defaults included, as the first ids were).
OMIT_AT_DEFAULT = "omit_at_default"
#: The kind of a terrain given by a track file (its whole content travels in the spec).
TRACK_KIND = "track"
#: Robot links whose contact with the terrain a suite may count or terminate on (body name -> link: ``TORSO`` is
#: the base, ``FL_THIGH`` a thigh, ...); feet are the intended contacts and never count.
CONTACT_LINKS = ("base", "hip", "thigh", "shank")


@dataclass(frozen=True)
class Phase:
    """A stretch of a trial under one velocity command (vx m/s, vy m/s, wz rad/s).

    ``goal``: ``survive`` succeeds when ``duration_s`` passes without a termination; ``distance`` when the base
    has moved ``distance_m`` forward (world x) since the phase began; ``finish`` when the base crosses the
    terrain's finish line. ``duration_s`` is the phase's time limit for the last two.

    ``heading_gain`` (1/s): the trial's operator holds the track's heading (world +x), as legged_gym's heading
    command does and a person steering along a long column would: the robot is still commanded in yaw rate,
    wz = the command's wz + clip(``heading_gain`` * (0 - yaw), +-`HOLD_MAX_WZ`), yaw the base's true yaw at the
    period before. 0 (the default): the command as it is, whatever the heading.
    """

    name: str
    command: tuple[float, float, float]
    duration_s: float
    goal: Literal["survive", "distance", "finish"] = "survive"
    distance_m: float = 0.0
    #: Added after trial ids existed: left out of an id at its default (`OMIT_AT_DEFAULT`), so that every trial that
    #: does not hold heading keeps its id.
    heading_gain: float = field(default=0.0, metadata={OMIT_AT_DEFAULT: True})

    def __post_init__(self) -> None:
        if self.duration_s <= 0:
            raise FieldError("duration_s", "must be positive")
        if not 0.0 <= self.heading_gain <= 10.0:  # also refuses NaN
            raise FieldError("heading_gain", f"must be within [0, 10] 1/s, got {self.heading_gain}")
        if self.goal == "distance" and self.distance_m <= 0:
            raise FieldError("distance_m", "a distance goal needs a positive distance")


@dataclass(frozen=True)
class TerrainRef:
    """Which terrain a trial runs on: flat ground, one level of a track, or a column of ten levels in a row.

    ``variant`` seeds the terrain's own randomness (one "set of environments" in the paper's Table III).
    """

    kind: str = "flat"
    level: int = 1
    column: bool = False
    variant: int = 0
    #: Kind ``track``: the track file's whole content (explicit sizes or levels per segment), so the trial id
    #: replays it without the file. With ``column`` its segments count as levels (the terminated segment).
    track: TrackFile | None = None

    def __post_init__(self) -> None:
        if self.kind == TRACK_KIND:
            if self.track is None:
                raise FieldError("track", "a track terrain needs its track file")
        elif self.kind not in TERRAIN_KINDS:
            known = ", ".join((*TERRAIN_KINDS, TRACK_KIND))
            raise FieldError("kind", f"unknown terrain {self.kind!r} (known: {known})")
        elif self.track is not None:
            raise FieldError("track", f"only kind {TRACK_KIND!r} takes a track file")
        if not 1 <= self.level <= NUM_LEVELS:
            raise FieldError("level", f"must be within 1..{NUM_LEVELS}")
        if self.column and self.kind == "flat":
            raise FieldError("column", "flat ground has no column of levels")

    @property
    def name(self) -> str:
        """The terrain's name in summaries: the built-in kind, or the track file's name."""
        return self.track.name if self.track is not None else self.kind

    @property
    def label(self) -> str:
        if self.kind == "flat":
            return "flat"
        if self.track is not None:
            return self.track.name
        return f"{self.kind}-column" if self.column else f"{self.kind}-L{self.level}"


@dataclass(frozen=True)
class Termination:
    """When a trial ends early. Angles in degrees, heights and distances in metres, windows in seconds."""

    #: None (the default): the guard's attitude cutoff (the profile's ``safety.max_roll_deg`` / ``max_pitch_deg``),
    #: so a trial's fall by attitude and the guard's damping are one threshold.
    max_roll_deg: float | None = None
    max_pitch_deg: float | None = None
    #: Base height above the lowest terrain under the torso's length (`hal.geometry.torso_line_xy`: its centre and
    #: both ends; a climber over a step's edge has the step's top under its centre and the ground under its rear).
    min_base_height_m: float = 0.12
    #: False: no terrain contact ends the trial (contacts are still counted).
    body_collision: bool = True
    #: Links whose terrain contact ends the trial as ``body_collision`` (of `CONTACT_LINKS`). The default,
    #: the base alone, is the legged_gym / extreme-parkour convention the paper trains under: thigh, shank and hip
    #: contacts are penalties there, and here they are counted per trial (contacts per metre, by link).
    terminate_on: tuple[str, ...] = ("base",)
    stuck_window_s: float = 3.0
    stuck_distance_m: float = 0.1

    def __post_init__(self) -> None:
        for name in ("max_roll_deg", "max_pitch_deg", "stuck_window_s"):
            if getattr(self, name) is not None and not getattr(self, name) > 0:
                raise FieldError(name, "must be positive")
        for link in self.terminate_on:
            if link not in CONTACT_LINKS:
                raise FieldError("terminate_on", f"unknown link {link!r} (known: {', '.join(CONTACT_LINKS)})")


@dataclass(frozen=True)
class TrialSpec:
    """Everything one trial needs. ``policy`` and ``card`` are paths (not part of the trial id, which carries the
    policy's content hash instead); ``labels`` group trials in the summary (terrain, level, camera error)."""

    suite: str
    name: str
    seed: int
    terrain: TerrainRef
    phases: list[Phase]
    randomisation: Randomisation = field(default_factory=Randomisation)
    camera_errors: CameraErrors = field(default_factory=CameraErrors)
    termination: Termination = field(default_factory=Termination)
    #: Seconds of simulated time with the robot standing under the controller before the first phase starts.
    settle_s: float = 0.0
    #: Label -> value for aggregation, e.g. {"terrain": "gap", "level": 10, "error": "gaussian_std_m", ...}.
    labels: dict[str, Any] = field(default_factory=dict)
    policy_sha256: str = ""
    policy: str = ""
    card: str | None = None
    #: Another MJCF model of the Lite3 to run on (``sim-check --model``); None: the project's ``lite3.xml``.
    model: ModelSource | None = None

    def __post_init__(self) -> None:
        if not self.phases:
            raise FieldError("phases", "a trial needs at least one phase")
        names = [p.name for p in self.phases]
        if len(set(names)) != len(names):
            raise FieldError("phases", "phase names must be unique")
        if self.settle_s < 0:
            raise FieldError("settle_s", "must be >= 0")

    @property
    def time_limit_s(self) -> float:
        return self.settle_s + sum(p.duration_s for p in self.phases)

    def with_policy(self, policy: str | Path, card: str | Path | None = None) -> TrialSpec:
        """The same trial for the policy file at ``policy`` (hash recorded)."""
        return replace(
            self, policy=str(policy), card=None if card is None else str(card), policy_sha256=file_sha256(policy)
        )


    def with_model(self, model: ModelSource | None) -> TrialSpec:
        """The same trial on another MJCF model of the Lite3 (None: ours)."""
        return replace(self, model=model)


def file_sha256(path: str | Path) -> str:
    """First 16 hex digits of the file's SHA-256 (enough to tell policies apart)."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise UserError(f"{path}: cannot read the policy file ({exc.strerror})") from None
    return hashlib.sha256(data).hexdigest()[:16]


def spec_to_dict(spec: TrialSpec) -> dict[str, Any]:
    return to_dict(spec)


def spec_from_dict(data: dict[str, Any], source: str = "<trial>") -> TrialSpec:
    return build(TrialSpec, data, source)


_SAFE = re.compile(r"[^A-Za-z0-9_-]+")


def safe_name(text: str) -> str:
    """``text`` with every run of characters other than letters, digits, ``_`` and ``-`` replaced by ``_``."""
    return _SAFE.sub("_", text)


def trial_id(spec: TrialSpec) -> str:
    """Shell-safe id ``<suite>.<name>.s<seed>.<payload>``; the payload is the whole spec without the policy paths
    (JSON, zlib, base64url), so the id alone replays the trial."""
    data = _without_defaults(spec)
    data.pop("policy", None)
    data.pop("card", None)
    raw = json.dumps(data, sort_keys=True, separators=(",", ":")).encode()
    payload = base64.urlsafe_b64encode(zlib.compress(raw, 9)).decode().rstrip("=")
    prefix = ".".join(safe_name(part) for part in (spec.suite, spec.name, f"s{spec.seed}"))
    return f"{prefix}.{ID_VERSION}{payload}"


def _without_defaults(obj: Any) -> Any:
    """Plain-data form of a dataclass tree leaving out fields equal to their defaults (the loader fills them in)."""
    import dataclasses

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {}
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if f.default is not dataclasses.MISSING and value == f.default:
                continue
            if f.default_factory is not dataclasses.MISSING and value == f.default_factory():
                continue
            out[f.name] = _without_defaults(value)
        return out
    if isinstance(obj, list) and obj and all(dataclasses.is_dataclass(item) for item in obj):
        return [_without_added_defaults(item) for item in obj]
    return to_dict(obj)


def _without_added_defaults(item: Any) -> dict[str, Any]:
    """``item`` whole (defaults included), less its `OMIT_AT_DEFAULT` fields at their defaults."""
    import dataclasses

    data = to_dict(item)
    for f in dataclasses.fields(item):
        if f.metadata.get(OMIT_AT_DEFAULT) and getattr(item, f.name) == f.default:
            data.pop(f.name, None)
    return data


def spec_from_id(token: str) -> TrialSpec:
    """Decode a trial id made by `trial_id`; a malformed id is a `UserError`."""
    payload = token.strip().rsplit(".", 1)[-1]
    if not payload.startswith(ID_VERSION):
        raise UserError(f"trial id {token[:40]!r}...: not a trial id of this tool (expected version {ID_VERSION})")
    body = payload[len(ID_VERSION) :]
    try:
        raw = zlib.decompress(base64.urlsafe_b64decode(body + "=" * (-len(body) % 4)))
        data = json.loads(raw)
    except (ValueError, zlib.error):
        raise UserError(f"trial id {token[:40]!r}...: damaged (cannot decode its payload)") from None
    data.setdefault("policy", "")
    data.setdefault("card", None)
    return spec_from_dict(data, "trial id")
