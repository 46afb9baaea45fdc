"""One simulated trial: a self-contained unit (policy, terrain, level, seed, randomisation, camera errors, command
phases, time limits) run through the real controller on SimRobot + SimDepthCamera in lockstep.

:class:`TrialSpec` carries everything a trial needs except the policy file itself, which it names by path and
checks by content hash. :func:`trial_id` encodes a spec into a shell-safe token (readable prefix plus the whole
spec, compressed) and :func:`spec_from_id` decodes it, so ``sim-check POLICY --replay TRIAL_ID`` reruns exactly the
same trial on any machine. :func:`run_trial` runs one and returns a :class:`TrialResult`: outcome, termination
reason, the level where a column trial ended, per-phase outcomes, metrics, estimator errors and a trajectory
summary sampled at :data:`TRAJECTORY_DT_S`.

Termination reasons: ``fall_attitude`` (|roll| or |pitch| above the spec's limits), ``fall_height`` (base below the
minimum height above the terrain under it), ``body_collision`` (the body, not a foot, touches the terrain),
``stuck`` (under ``stuck_distance_m`` of forward progress within ``stuck_window_s`` while commanded forward),
``safety`` (the controller's guard left the policy for another reason), ``timeout`` (a phase's time limit ran out
before its goal), ``completed`` (every phase met its goal).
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
from hal.sim.randomisation import Randomisation
from pie_deploy.config.schema import build, to_dict
from pie_deploy.errors import UserError

#: Version of the trial-id encoding (first characters of the payload).
ID_VERSION = "t1"
#: Trajectory summary sampling period (s, simulated time).
TRAJECTORY_DT_S = 0.1

TerminationReason = Literal["completed", "fall_attitude", "fall_height", "body_collision", "stuck", "safety", "timeout"]
TERMINATION_REASONS: tuple[str, ...] = (
    "completed",
    "fall_attitude",
    "fall_height",
    "body_collision",
    "stuck",
    "safety",
    "timeout",
)
TERRAIN_KINDS = ("flat", "step", "gap", "stairs", "hurdle", "ramp")
NUM_LEVELS = 10


@dataclass(frozen=True)
class Phase:
    """A stretch of a trial under one velocity command (vx m/s, vy m/s, wz rad/s).

    ``goal``: ``survive`` succeeds when ``duration_s`` passes without a termination; ``distance`` when the base
    has moved ``distance_m`` forward (world x) since the phase began; ``finish`` when the base crosses the
    terrain's finish line. ``duration_s`` is the phase's time limit for the last two.
    """

    name: str
    command: tuple[float, float, float]
    duration_s: float
    goal: Literal["survive", "distance", "finish"] = "survive"
    distance_m: float = 0.0

    def __post_init__(self) -> None:
        if self.duration_s <= 0:
            raise FieldError("duration_s", "must be positive")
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

    def __post_init__(self) -> None:
        if self.kind not in TERRAIN_KINDS:
            raise FieldError("kind", f"unknown terrain {self.kind!r} (known: {', '.join(TERRAIN_KINDS)})")
        if not 1 <= self.level <= NUM_LEVELS:
            raise FieldError("level", f"must be within 1..{NUM_LEVELS}")
        if self.column and self.kind == "flat":
            raise FieldError("column", "flat ground has no column of levels")

    @property
    def label(self) -> str:
        if self.kind == "flat":
            return "flat"
        return f"{self.kind}-column" if self.column else f"{self.kind}-L{self.level}"


@dataclass(frozen=True)
class Termination:
    """When a trial ends early. Angles in degrees, heights and distances in metres, windows in seconds."""

    max_roll_deg: float = 60.0
    max_pitch_deg: float = 60.0
    #: Base height above the terrain directly below it.
    min_base_height_m: float = 0.12
    body_collision: bool = True
    stuck_window_s: float = 3.0
    stuck_distance_m: float = 0.1

    def __post_init__(self) -> None:
        for name in ("max_roll_deg", "max_pitch_deg", "stuck_window_s"):
            if getattr(self, name) <= 0:
                raise FieldError(name, "must be positive")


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


def trial_id(spec: TrialSpec) -> str:
    """Shell-safe id ``<suite>.<name>.s<seed>.<payload>``; the payload is the whole spec without the policy paths
    (JSON, zlib, base64url), so the id alone replays the trial."""
    data = _without_defaults(spec)
    data.pop("policy", None)
    data.pop("card", None)
    raw = json.dumps(data, sort_keys=True, separators=(",", ":")).encode()
    payload = base64.urlsafe_b64encode(zlib.compress(raw, 9)).decode().rstrip("=")
    prefix = ".".join(_SAFE.sub("_", part) for part in (spec.suite, spec.name, f"s{spec.seed}"))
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
    return to_dict(obj)


def spec_from_id(token: str) -> TrialSpec:
    """Decode a trial id made by :func:`trial_id`; a malformed id is a :class:`UserError`."""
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


# ---- results ------------------------------------------------------------------------------------------------


@dataclass
class ErrorStats:
    """Running sums of an estimate's error (estimate - truth), pooled over elements and steps; mergeable."""

    n: int = 0
    total: float = 0.0
    total_sq: float = 0.0

    def add(self, error: Any) -> None:
        import numpy as np

        e = np.asarray(error, dtype=np.float64).ravel()
        e = e[np.isfinite(e)]
        self.n += int(e.size)
        self.total += float(e.sum())
        self.total_sq += float(np.dot(e, e))

    def merge(self, other: ErrorStats) -> ErrorStats:
        return ErrorStats(self.n + other.n, self.total + other.total, self.total_sq + other.total_sq)

    @property
    def bias(self) -> float:
        return self.total / self.n if self.n else float("nan")

    @property
    def rmse(self) -> float:
        return (self.total_sq / self.n) ** 0.5 if self.n else float("nan")


@dataclass
class PhaseResult:
    """How one phase went: ``success``, the reason it ended, simulated seconds spent, forward distance (m)."""

    name: str
    success: bool
    reason: str
    duration_s: float
    distance_m: float


@dataclass
class TrialResult:
    """The outcome of one trial. Everything but ``wall_s`` is a deterministic function of the spec and policy."""

    trial_id: str
    spec: TrialSpec
    outcome: Literal["success", "fail"]
    reason: str
    #: Phase during which the trial ended (the last phase when it completed).
    phase: str
    sim_time_s: float
    phases: list[PhaseResult]
    #: Column trials: the level the robot was on when it terminated (10 when it finished the column).
    terminated_level: int | None = None
    #: distance_m, mean_vx, vx_rmse (against the command), max_roll_deg, max_pitch_deg, max_torque_nm, ...
    metrics: dict[str, float] = field(default_factory=dict)
    #: Estimate name -> error statistics against the simulator's ground truth (v_hat m/s, others m).
    estimates: dict[str, ErrorStats] = field(default_factory=dict)
    #: Sampled every TRAJECTORY_DT_S: t, x, y, z (world, m), roll, pitch, yaw (rad).
    trajectory: dict[str, list[float]] = field(default_factory=dict)
    #: Why the controller left the policy, when it did (its transition reason), else "".
    detail: str = ""
    wall_s: float = 0.0

    @property
    def success(self) -> bool:
        return self.outcome == "success"

    def to_dict(self) -> dict[str, Any]:
        out = to_dict(self)
        out["spec"] = spec_to_dict(self.spec)
        out["estimates"] = {
            k: {"n": v.n, "rmse": v.rmse, "bias": v.bias, "total": v.total, "total_sq": v.total_sq}
            for k, v in self.estimates.items()
        }
        return out

    def comparable(self) -> dict[str, Any]:
        """Everything deterministic (for replay and worker-count checks): the dict without wall time, NaN as None."""
        out = self.to_dict()
        out.pop("wall_s")
        return _nan_to_none(out)


def _nan_to_none(obj: Any) -> Any:
    if isinstance(obj, float) and obj != obj:
        return None
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nan_to_none(v) for v in obj]
    return obj


# ---- termination and phase progress ----------------------------------------------------------------------------


class TrialMonitor:
    """Follows a trial's phases and decides when it ends, from the simulator's ground truth once per period.

    Pure bookkeeping (no simulator here), so the rules are testable on their own. Call :meth:`start` when the
    policy takes over, then :meth:`update` every control period until it returns True; the outcome is then in
    :attr:`reason`, :attr:`phase_results` and :meth:`terminated_level`.
    """

    def __init__(self, spec: TrialSpec, *, finish_x: float = float("inf"), level_starts: list[float] | None = None):
        self.spec = spec
        self.finish_x = finish_x
        #: World x where each level begins (column trials), ascending.
        self.level_starts = list(level_starts or [])
        self.phase_index = 0
        self.phase_results: list[PhaseResult] = []
        self.reason: str | None = None
        self.done = False
        self._phase_t0 = 0.0
        self._phase_x0 = 0.0
        self._t = 0.0
        self._x = 0.0
        self._window: list[tuple[float, float]] = []
        self._window_head = 0

    @property
    def phase(self) -> Phase:
        return self.spec.phases[min(self.phase_index, len(self.spec.phases) - 1)]

    @property
    def command(self) -> tuple[float, float, float]:
        return self.phase.command

    def start(self, t: float, x: float) -> None:
        self._begin_phase(t, x)

    def _begin_phase(self, t: float, x: float) -> None:
        self._phase_t0, self._phase_x0 = t, x
        self._window = [(t, x)]
        self._window_head = 0

    def _end_phase(self, success: bool, reason: str) -> None:
        self.phase_results.append(
            PhaseResult(self.phase.name, success, reason, self._t - self._phase_t0, self._x - self._phase_x0)
        )
        if not success:
            self.reason, self.done = reason, True
            return
        self.phase_index += 1
        if self.phase_index >= len(self.spec.phases):
            self.reason, self.done = "completed", True
        else:
            self._begin_phase(self._t, self._x)

    def fall_reason(self, rpy: Any, height_above_terrain: float, body_collision: bool) -> str | None:
        """The termination reason these readings call for, or None (rpy in rad, height in m)."""
        import math

        term = self.spec.termination
        if abs(math.degrees(rpy[0])) > term.max_roll_deg or abs(math.degrees(rpy[1])) > term.max_pitch_deg:
            return "fall_attitude"
        if height_above_terrain < term.min_base_height_m:
            return "fall_height"
        if term.body_collision and body_collision:
            return "body_collision"
        return None

    def update(
        self,
        t: float,
        x: float,
        rpy: Any,
        height_above_terrain: float,
        body_collision: bool = False,
        safety_reason: str | None = None,
    ) -> bool:
        """Advance to simulated time ``t`` with base world x ``x``; True once the trial has ended."""
        if self.done:
            return True
        self._t, self._x = t, x
        reason = self.fall_reason(rpy, height_above_terrain, body_collision)
        if reason is None and safety_reason:
            reason = "safety"
        if reason is not None:
            self._end_phase(False, reason)
            return True
        phase = self.phase
        elapsed = t - self._phase_t0
        reached = (phase.goal == "distance" and x - self._phase_x0 >= phase.distance_m) or (
            phase.goal == "finish" and x >= self.finish_x
        )
        if reached:
            self._end_phase(True, "completed")
        elif elapsed >= phase.duration_s - 1e-9:
            if phase.goal == "survive":
                self._end_phase(True, "completed")
            else:
                self._end_phase(False, "timeout")
        elif phase.goal != "survive" and phase.command[0] > 0.05 and self._stuck(t, x):
            self._end_phase(False, "stuck")
        return self.done

    def _stuck(self, t: float, x: float) -> bool:
        """No more than ``stuck_distance_m`` of forward progress over the last ``stuck_window_s``."""
        term = self.spec.termination
        self._window.append((t, x))
        # Oldest sample still inside the window (the list only grows within a phase; a head index keeps it cheap).
        while (
            self._window_head + 1 < len(self._window)
            and self._window[self._window_head + 1][0] <= t - term.stuck_window_s
        ):
            self._window_head += 1
        t_old, x_old = self._window[self._window_head]
        return t - t_old >= term.stuck_window_s - 1e-9 and x - x_old < term.stuck_distance_m

    def terminated_level(self) -> int | None:
        """Column trials: the level the base was on when the trial ended (the last level when it finished)."""
        if not self.spec.terrain.column or not self.level_starts:
            return None
        if self.reason == "completed":
            return len(self.level_starts)
        level = sum(1 for start in self.level_starts if self._x >= start)
        return max(1, min(level, len(self.level_starts)))


# ---- running one trial -----------------------------------------------------------------------------------------

#: Policy runners loaded in this process, by (path, card, content hash); reset at the start of every trial.
_RUNNERS: dict[tuple[str, str | None, str], Any] = {}


def load_runner(spec: TrialSpec, profile: Any) -> Any:
    """The spec's policy, loaded once per process (a worker runs many trials of one policy)."""
    from pie_deploy.policy.runner import PolicyRunner

    key = (spec.policy, spec.card, spec.policy_sha256)
    runner = _RUNNERS.get(key)
    if runner is None:
        if spec.policy_sha256 and file_sha256(spec.policy) != spec.policy_sha256:
            raise UserError(f"{spec.policy}: the file changed since the trial was made (sha256 differs)")
        runner = PolicyRunner.load(spec.policy, spec.card, threads=1, profile=profile)
        _RUNNERS[key] = runner
    return runner


@dataclass
class _Track:
    """Where a trial's terrain starts, ends and changes level (world x, m)."""

    terrain: Any
    start_x: float = 0.0
    finish_x: float = float("inf")
    level_starts: list[float] = field(default_factory=list)


def build_terrain(ref: TerrainRef) -> _Track:
    """The terrain of ``ref`` from the simulator's terrain builder (None for flat ground). Tracks are the same for
    every variant (the builder has no randomness); a variant only changes the robots' seeds."""
    if ref.kind == "flat":
        return _Track(None)
    from hal.sim import terrain as terrain_mod

    t = terrain_mod.build_column(ref.kind) if ref.column else terrain_mod.build_track(ref.kind, ref.level)
    return _Track(t, 0.0, float(t.finish_x), [float(a) for a, _ in t.level_bounds])


def _camera_profile(profile: Any, rand: Randomisation) -> Any:
    """The profile with the drawn horizontal FOV in the camera intrinsics (the simulated camera's truth)."""
    from hal.realsense.configuration import Intrinsics

    intr = profile.camera.intrinsics
    randomised = Intrinsics.from_hfov(intr.width, intr.height, rand.camera_hfov_deg)
    return replace(profile, camera=replace(profile.camera, intrinsics=randomised))


def _true_mount(profile: Any, rand: Randomisation) -> Any:
    from hal.realsense.configuration import CameraMount

    mount = profile.camera.mount
    return CameraMount(
        position=[p + d for p, d in zip(mount.position, rand.camera_position_offset_m)],
        pitch_deg=mount.pitch_deg + rand.camera_pitch_offset_deg,
        roll_deg=mount.roll_deg,
        yaw_deg=mount.yaw_deg,
    )


def _dynamics(rand: Randomisation) -> Any:
    from hal.sim.robot import DynamicsRandomisation

    return DynamicsRandomisation(
        payload_kg=rand.payload_kg,
        com_shift=tuple(rand.com_shift_m),
        kp_factor=rand.kp_factor,
        kd_factor=rand.kd_factor,
        motor_strength=rand.motor_strength,
        friction=rand.friction,
        system_delay_s=rand.system_delay_s,
        init_joint_pos_factor=rand.initial_joint_factor,
    )


#: Random stream label of the simulated camera's errors.
CAMERA_STREAM = 0x43414D


class _TrialObserver:
    """Per control period: phase progress and termination (:class:`TrialMonitor`), metrics, the trajectory and
    the estimator errors against the simulator's ground truth. Estimates made from the state read at the start of
    a period are compared with the truth at that time (the previous period's post-step truth)."""

    def __init__(self, spec: TrialSpec, card: Any, robot: Any, track: _Track) -> None:
        import numpy as np

        self.spec, self.card, self.robot, self.track = spec, card, robot, track
        self.monitor = TrialMonitor(spec, finish_x=track.finish_x, level_starts=track.level_starts)
        self.started = False
        self.t0 = 0.0
        self.x0 = 0.0
        self.traj: dict[str, list[float]] = {k: [] for k in ("t", "x", "y", "z", "roll", "pitch", "yaw")}
        self.traj_every = max(1, round(TRAJECTORY_DT_S / card.control.period_s))
        self.estimates: dict[str, ErrorStats] = {name: ErrorStats() for name in card.io.estimates}
        self.prev_truth: Any = None
        self.max_roll = self.max_pitch = self.max_torque = 0.0
        self.min_height = float("inf")
        self.vx_err_sq = 0.0
        self.vx_n = 0
        self.policy_steps = 0
        hm = card.height_map
        self.grid = hm.points() if hm is not None and "height_map" in card.io.estimates else None
        legs = [name.split("_")[0] for name in card.joint_names[::3]]
        sdk_legs = ["FL", "FR", "HL", "HR"]
        self.foot_order = np.array([sdk_legs.index(leg) for leg in legs]) if sorted(legs) == sorted(sdk_legs) else None
        self.settle_end = spec.settle_s
        self.safety_detail = ""

    @property
    def command(self) -> tuple[float, float, float]:
        if not self.started or self.robot.clock.now() - self.t0 < self.settle_end:
            return (0.0, 0.0, 0.0)
        return self.monitor.command

    def true_height_map(self, truth: Any) -> Any:
        """The card's height-map grid around the base (yaw frame), in metres: clip(base_z - offset - h, +-clip)."""
        import numpy as np

        hm = self.card.height_map
        yaw = float(truth.rpy[2])
        c, s = np.cos(yaw), np.sin(yaw)
        pts = self.grid @ np.array([[c, s], [-s, c]]) + truth.base_pos[:2]
        h = self.robot.terrain_heights(pts)
        return np.clip(truth.base_pos[2] - hm.offset - h, -hm.clip, hm.clip)

    def observe(self, record: Any) -> None:
        import math

        import numpy as np

        truth = record.ground_truth
        if truth is None:
            return
        mode = getattr(record.mode, "value", record.mode)
        t = float(truth.time)
        if not self.started:
            if mode != "POLICY":
                self.prev_truth = truth
                return
            self.started, self.t0, self.x0 = True, t - self.card.control.period_s, float(truth.base_pos[0])
            self.monitor.start(self.t0 + self.settle_end, self.x0)
        # estimator errors against the truth when the state was read
        if record.action is not None:
            self.policy_steps += 1
        if record.estimates and self.prev_truth is not None:
            self._add_estimates(record.estimates, self.prev_truth)
        self.prev_truth = truth
        rpy = truth.rpy
        ground = float(self.robot.terrain_heights(truth.base_pos[None, :2])[0])
        height = float(truth.base_pos[2]) - ground
        self.max_roll = max(self.max_roll, abs(math.degrees(rpy[0])))
        self.max_pitch = max(self.max_pitch, abs(math.degrees(rpy[1])))
        self.max_torque = max(self.max_torque, float(np.max(np.abs(truth.tau))))
        self.min_height = min(self.min_height, height)
        if record.velocity_command is not None and record.velocity_command[0] > 0:
            self.vx_err_sq += (float(truth.lin_vel_body[0]) - float(record.velocity_command[0])) ** 2
            self.vx_n += 1
        if record.index % self.traj_every == 0:
            for key, value in zip(self.traj, (t - self.t0, *truth.base_pos, *rpy)):
                self.traj[key].append(round(float(value), 6))
        if t - self.t0 < self.settle_end - 1e-9:
            return
        safety = None
        if mode in ("DAMP", "RELEASE"):
            self.safety_detail = record.mode_reason
            safety = record.mode_reason or "damping"
            fault = getattr(record.safety, "fault", None)
            if getattr(fault, "value", fault) == "attitude":
                rpy = np.array([math.pi, math.pi, 0.0])  # the guard's attitude cutoff: a fall by attitude
        self.monitor.update(t, float(truth.base_pos[0]), rpy, height, bool(truth.body_collision), safety)

    def _add_estimates(self, estimates: dict[str, Any], truth: Any) -> None:
        import numpy as np

        for name, value in estimates.items():
            v = np.asarray(value, dtype=np.float64).ravel()
            if name == "v_hat" and v.size >= 3:
                self.estimates[name].add(v[:3] - truth.lin_vel_body)
            elif name == "foot_clearance" and v.size == 4 and self.foot_order is not None:
                self.estimates[name].add(v - truth.foot_clearance[self.foot_order])
            elif name == "height_map" and self.grid is not None and v.size == len(self.grid):
                self.estimates[name].add(v / self.card.height_map.scale - self.true_height_map(truth))

    def done(self, record: Any) -> bool:
        return self.monitor.done


class _PhaseCommand:
    """The controller's command source during a trial: the current phase's command."""

    def __init__(self, observer: _TrialObserver) -> None:
        self.observer = observer

    def command(self, t: float) -> Any:
        import numpy as np

        return np.asarray(self.observer.command, dtype=np.float64)


def run_trial(
    spec: TrialSpec,
    observers: tuple[Any, ...] = (),
    *,
    record_dir: str | Path | None = None,
    profile: Any = None,
    runner: Any = None,
) -> TrialResult:
    """Run ``spec`` through the real :class:`~pie_deploy.control.controller.Controller` on SimRobot (+ SimDepthCamera
    when the policy has depth) in lockstep; ``observers`` get every
    :class:`~pie_deploy.control.controller.StepRecord`. ``record_dir`` records the trial as a bag there (one directory
    per trial, named after it). ``runner`` replaces the spec's policy (anything the controller accepts as a policy;
    benchmarks and tests). Deterministic for a given spec and policy file: every random number comes from the spec's
    seed."""
    import time

    from hal.sim.camera import SimDepthCamera
    from hal.sim.robot import SimRobot, Spawn
    from pie_deploy.config.profile import load_profile
    from pie_deploy.control.controller import Controller

    wall0 = time.perf_counter()
    profile = profile if profile is not None else load_profile()
    runner = runner if runner is not None else load_runner(spec, profile)
    card = runner.card
    rand = spec.randomisation
    track = build_terrain(spec.terrain)
    sim_profile = _camera_profile(profile, rand) if card.depth is not None else profile
    robot = SimRobot(
        sim_profile,
        track.terrain,
        control_dt=card.control.period_s,
        seed=spec.seed,
        dynamics=_dynamics(rand),
        spawn=Spawn("standing", x=track.start_x),
    )
    camera = None
    if card.depth is not None:
        camera = SimDepthCamera(
            robot,
            width=card.depth.source_width,
            height=card.depth.source_height,
            rate_hz=card.depth.rate_hz,
            true_mount=_true_mount(profile, rand),
            errors=spec.camera_errors,
            seed=(spec.seed * 7919 + CAMERA_STREAM) & 0xFFFFFFFF,
        )
    watcher = _TrialObserver(spec, card, robot, track)
    all_observers = [watcher.observe, *observers]
    recorder = None
    if record_dir is not None:
        recorder = _open_recorder(Path(record_dir) / _SAFE.sub("_", spec.name), spec, profile, card, robot)
        all_observers.append(recorder.observe)
    controller = Controller(
        robot,
        camera,
        runner,
        profile,
        robot.clock,
        _PhaseCommand(watcher),
        observers=all_observers,
        auto=True,
        skip_stand_up=True,
        record_ground_truth=True,
    )
    try:
        controller.run(duration_s=spec.time_limit_s + 2.0, stop=watcher.done)
    finally:
        result = _result(spec, watcher, robot, time.perf_counter() - wall0)
        if recorder is not None:
            _close_recorder(recorder, spec, card, result, robot.clock.now())
    return result


def _result(spec: TrialSpec, w: _TrialObserver, robot: Any, wall_s: float) -> TrialResult:
    mon = w.monitor
    if not mon.done:  # the controller stopped before the monitor decided (never started, or ran out of time)
        mon.reason, mon.done = ("safety" if w.safety_detail else "timeout"), True
        if len(mon.phase_results) < len(spec.phases):
            mon.phase_results.append(PhaseResult(mon.phase.name, False, mon.reason, 0.0, 0.0))
    reason = mon.reason or "timeout"
    traj = w.traj
    distance = (traj["x"][-1] - w.x0) if traj["x"] else 0.0
    elapsed = (traj["t"][-1]) if traj["t"] else 0.0
    metrics = {
        "distance_m": round(distance, 6),
        "mean_vx": round(distance / elapsed, 6) if elapsed > 0 else 0.0,
        "vx_rmse": round((w.vx_err_sq / w.vx_n) ** 0.5, 6) if w.vx_n else float("nan"),
        "max_roll_deg": round(w.max_roll, 4),
        "max_pitch_deg": round(w.max_pitch, 4),
        "max_torque_nm": round(w.max_torque, 4),
        "min_base_height_m": round(w.min_height, 6) if w.min_height != float("inf") else float("nan"),
        "policy_steps": float(w.policy_steps),
    }
    return TrialResult(
        trial_id=trial_id(spec),
        spec=spec,
        outcome="success" if reason == "completed" else "fail",
        reason=reason,
        phase=mon.phase_results[-1].name if mon.phase_results else spec.phases[0].name,
        sim_time_s=round(float(robot.clock.now()), 6),
        phases=mon.phase_results,
        terminated_level=mon.terminated_level(),
        metrics=metrics,
        estimates={k: v for k, v in w.estimates.items() if v.n},
        trajectory=traj,
        detail=w.safety_detail,
        wall_s=wall_s,
    )


# ---- recording -------------------------------------------------------------------------------------------------


def _open_recorder(path: Path, spec: TrialSpec, profile: Any, card: Any, robot: Any) -> Any:
    """A bag for one trial; the recorder adds the terrain height and the true height map to the ground truth."""
    from pie_deploy import __version__
    from pie_deploy.recording.recorder import Recorder, TrialInfo

    rec = Recorder(
        path, list(profile.joints.names), terrain_heights=robot.terrain_heights, height_map=card.height_map
    ).open()
    rec.write_trial_info(0.0, _trial_info(spec, card, __version__, TrialInfo))
    return rec


def _trial_info(spec: TrialSpec, card: Any, version: str, info_cls: Any, **changes: Any) -> Any:
    return info_cls(
        robot="sim",
        scenario=f"{spec.suite}/{spec.name}",
        terrain=spec.terrain.label,
        level=spec.terrain.level,
        seed=spec.seed,
        policy=spec.policy,
        policy_sha256=spec.policy_sha256,
        card_json=card.to_json(),
        tool_version=version,
        extra={"trial_id": trial_id(spec)},
        **changes,
    )


def _close_recorder(rec: Any, spec: TrialSpec, card: Any, result: TrialResult, stamp: float) -> None:
    from pie_deploy import __version__
    from pie_deploy.recording.recorder import TrialInfo

    info = _trial_info(
        spec,
        card,
        __version__,
        TrialInfo,
        outcome="success" if result.success else "failure",
        reason=result.reason,
        duration=result.sim_time_s,
        distance=float(result.metrics.get("distance_m", 0.0)),
        terminated_level=float("nan") if result.terminated_level is None else float(result.terminated_level),
    )
    rec.write_trial_info(stamp, info)
    rec.close()
