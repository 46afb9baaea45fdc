"""Parity with training: rebuild a training log's observations with the deployment pipeline and compare.

A *reference log* (format in ``docs/parity-log.md``; one ``.npz`` file) holds, per control step, the raw robot
state a training environment had (joint positions and velocities in a named order, the base orientation as a
quaternion in a stated order, the body angular velocity), the command, the last action, the observation the
training code produced, optionally raw depth frames with the network's depth input, and optionally the action.

:func:`check_parity` feeds the raw values through the code that runs on the robot
(:mod:`pie_deploy.control.observation`, :mod:`pie_deploy.control.depth`, optionally
:class:`pie_deploy.policy.runner.PolicyRunner`) and reports the largest error per named term, per-pixel depth
statistics, the first term that disagrees, and a diagnosis where the error matches a known pattern: joint permutation,
left/right mirror, degrees for radians, gyro frame, quaternion order, a constant scale factor, depth clip range or
normalisation, a one-frame delay.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hal.geometry import quat_to_rpy, rpy_to_matrix
from hal.joints import normalise_joint_name
from hal.types import CameraIntrinsics, DepthFrame, ImuReading, RobotState
from pie_deploy.config.profile import RobotProfile, load_profile
from pie_deploy.control.depth import DepthStack
from pie_deploy.control.observation import JointMap, ObservationBuilder, ProprioHistory, projected_gravity
from pie_deploy.errors import UserError
from pie_deploy.policy.card import DepthSpec, PolicyCard, card_from_json

LOG_FORMAT = "pie-deploy-parity-log/1"
PROPRIO_KEYS = ("base_quat", "base_ang_vel", "command", "joint_pos", "joint_vel", "last_action", "obs")
DEPTH_KEYS = ("depth_raw", "depth_stamp", "depth_frame", "depth_input")
JOINT_TERMS = ("joint_pos", "joint_vel", "last_action")

# ---- the log ------------------------------------------------------------------------------------------------


@dataclass
class ParityLog:
    """One reference log in memory. Arrays are per step (first axis T) unless named otherwise; see the docs."""

    dt: float
    joint_names: list[str]
    quat_order: str
    base_quat: np.ndarray  # (T, 4) body-to-world, in quat_order
    base_ang_vel: np.ndarray  # (T, 3) rad/s, body frame
    command: np.ndarray  # (T, 3) vx m/s, vy m/s, wz rad/s
    joint_pos: np.ndarray  # (T, 12) rad, absolute, in joint_names order
    joint_vel: np.ndarray  # (T, 12) rad/s, in joint_names order
    last_action: np.ndarray  # (T, 12) raw action of step t-1, policy order
    obs: np.ndarray  # (T, obs_size) the training observation o_t
    time: np.ndarray | None = None  # (T,) s
    episode_start: np.ndarray | None = None  # (T,) bool
    action: np.ndarray | None = None  # (T, 12) raw action of step t, policy order
    depth_raw: np.ndarray | None = None  # (K, h, w) uint16 z16 frames
    depth_scale: float = 0.001
    depth_stamp: np.ndarray | None = None  # (K,) s, capture time of each raw frame
    depth_frame: np.ndarray | None = None  # (T,) int, the newest raw frame available at step t (-1: none)
    depth_input: np.ndarray | None = None  # (T, H2, H, W) float32, the network's depth input at step t
    card_json: str | None = None  # the card training used (optional)
    source: str = "<log>"

    @property
    def steps(self) -> int:
        return int(self.obs.shape[0])

    @property
    def has_depth(self) -> bool:
        return self.depth_raw is not None

    def times(self) -> np.ndarray:
        return self.time if self.time is not None else np.arange(self.steps) * self.dt

    def starts(self) -> np.ndarray:
        starts = np.zeros(self.steps, dtype=bool) if self.episode_start is None else self.episode_start.astype(bool)
        starts[0] = True
        return starts

    def card(self) -> PolicyCard | None:
        return card_from_json(self.card_json, f"{self.source}: card") if self.card_json else None

    def save(self, path: str | Path) -> None:
        """Write the compressed ``.npz`` (keys as in the docs)."""
        data: dict[str, Any] = {"format": np.array(LOG_FORMAT), "dt": np.array(self.dt)}
        data["joint_names"] = np.array(self.joint_names)
        data["quat_order"] = np.array(self.quat_order)
        data["depth_scale"] = np.array(self.depth_scale)
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                data[f.name] = value
        if self.card_json:
            data["card"] = np.array(self.card_json)
        np.savez_compressed(path, **data)

    @classmethod
    def load(cls, path: str | Path) -> ParityLog:
        """Read and check a log; a missing key or a wrong shape is one :class:`UserError` line naming it."""
        source = str(path)
        if not Path(path).is_file():
            raise UserError(f"{source}: log file not found")
        try:
            npz = np.load(path, allow_pickle=False)
        except Exception as exc:
            raise UserError(f"{source}: not a .npz parity log ({type(exc).__name__})") from None
        with npz:
            keys = set(npz.files)

            def get(key: str) -> np.ndarray:
                if key not in keys:
                    raise UserError(f"{source}: {key}: missing (see docs/parity-log.md)")
                return npz[key]

            fmt = str(get("format"))
            if fmt != LOG_FORMAT:
                raise UserError(f"{source}: format: {fmt!r} is not {LOG_FORMAT!r}")
            arrays = {k: get(k) for k in PROPRIO_KEYS}
            optional = {k: npz[k] for k in ("time", "episode_start", "action", *DEPTH_KEYS) if k in keys}
            log = cls(
                dt=float(get("dt")),
                joint_names=[str(n) for n in get("joint_names")],
                quat_order=str(get("quat_order")),
                **arrays,
                **optional,
                depth_scale=float(npz["depth_scale"]) if "depth_scale" in keys else 0.001,
                card_json=str(npz["card"]) if "card" in keys else None,
                source=source,
            )
        log.validate()
        return log

    def validate(self) -> None:
        src = self.source
        t = self.steps
        if t < 2:
            raise UserError(f"{src}: obs: need at least 2 steps, got {t}")
        if self.quat_order not in ("wxyz", "xyzw"):
            raise UserError(f"{src}: quat_order: must be 'wxyz' or 'xyzw', got {self.quat_order!r}")
        if len(self.joint_names) != 12:
            raise UserError(f"{src}: joint_names: expected 12 names, got {len(self.joint_names)}")
        widths = {"base_quat": 4, "base_ang_vel": 3, "command": 3, "joint_pos": 12, "joint_vel": 12}
        widths.update(last_action=12, action=12)
        for key, width in widths.items():
            arr = getattr(self, key)
            if arr is not None and (arr.ndim != 2 or arr.shape != (t, width)):
                raise UserError(f"{src}: {key}: expected shape ({t}, {width}), got {arr.shape}")
        for key in ("time", "episode_start", "depth_frame"):
            arr = getattr(self, key)
            if arr is not None and arr.shape != (t,):
                raise UserError(f"{src}: {key}: expected shape ({t},), got {arr.shape}")
        present = [k for k in DEPTH_KEYS if getattr(self, k) is not None]
        if present and len(present) != len(DEPTH_KEYS):
            missing = next(k for k in DEPTH_KEYS if getattr(self, k) is None)
            raise UserError(f"{src}: {missing}: missing (the depth keys come together)")
        if self.depth_raw is not None:
            assert self.depth_stamp is not None and self.depth_frame is not None and self.depth_input is not None
            if self.depth_raw.ndim != 3 or self.depth_raw.dtype != np.uint16:
                raise UserError(f"{src}: depth_raw: expected uint16 (K, h, w), got {self.depth_raw.dtype}")
            k = self.depth_raw.shape[0]
            if self.depth_stamp.shape != (k,):
                raise UserError(f"{src}: depth_stamp: expected shape ({k},), got {self.depth_stamp.shape}")
            if self.depth_frame.max() >= k or self.depth_frame.min() < -1:
                raise UserError(f"{src}: depth_frame: indices must be in -1..{k - 1}")
            if self.depth_input.ndim != 4 or self.depth_input.shape[0] != t:
                raise UserError(f"{src}: depth_input: expected (T, H2, H, W), got {self.depth_input.shape}")


# ---- results ------------------------------------------------------------------------------------------------


class _Compared:
    """A compared quantity: it agrees when no step is above the tolerance."""

    first_step: int | None

    @property
    def ok(self) -> bool:
        return self.first_step is None


@dataclass
class TermResult(_Compared):
    name: str
    max_error: float
    first_step: int | None  # first step above tolerance, None when it agrees
    worst_step: int
    worst_element: int
    diagnosis: str | None = None


@dataclass
class DepthResult(_Compared):
    max_error: float
    mean_error: float
    p99_error: float
    fraction_over: float  # of all pixels of all steps
    worst_pixel: tuple[int, int, int, int]  # step, channel, row, col
    first_step: int | None
    diagnosis: str | None = None


@dataclass
class ActionResult(_Compared):
    label: str
    max_error: float
    first_step: int | None


@dataclass
class ParityReport:
    log: str
    card: str
    steps: int
    tolerance: float
    depth_tolerance: float
    terms: list[TermResult]
    depth: DepthResult | None = None
    actions: list[ActionResult] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return (
            all(t.ok for t in self.terms) and (self.depth is None or self.depth.ok) and all(a.ok for a in self.actions)
        )

    def first_disagreement(self) -> tuple[str, int] | None:
        """(name, step) of the earliest disagreement; at equal steps the first in o_t order, depth after."""
        candidates = [(t.first_step, i, t.name) for i, t in enumerate(self.terms) if t.first_step is not None]
        if self.depth is not None and self.depth.first_step is not None:
            candidates.append((self.depth.first_step, len(self.terms), "depth"))
        if not candidates:
            return None
        step, _, name = min(candidates)
        return name, step

    def diagnosis_of(self, name: str) -> str | None:
        if name == "depth":
            return self.depth.diagnosis if self.depth else None
        return next((t.diagnosis for t in self.terms if t.name == name), None)

    def format(self) -> str:
        lines = [f"parity: {self.log} ({self.steps} steps) against card {self.card!r}"]
        lines.append(f"  {'term':<18} {'max error':>11}  {'first step':>10}  result")
        for t in self.terms:
            verdict = "ok" if t.ok else f"DISAGREES ({t.diagnosis or 'no known pattern'})"
            first = "-" if t.first_step is None else str(t.first_step)
            lines.append(f"  {t.name:<18} {t.max_error:11.3g}  {first:>10}  {verdict}")
        if self.depth is not None:
            d = self.depth
            first = "-" if d.first_step is None else str(d.first_step)
            verdict = "ok" if d.ok else f"DISAGREES ({d.diagnosis or 'no known pattern'})"
            lines.append(f"  {'depth':<18} {d.max_error:11.3g}  {first:>10}  {verdict}")
            step, ch, row, col = d.worst_pixel
            lines.append(
                f"    per pixel: mean {d.mean_error:.3g}, p99 {d.p99_error:.3g}, max {d.max_error:.3g} at step {step} "
                f"channel {ch} pixel ({row}, {col}); {100 * d.fraction_over:.2f}% over {self.depth_tolerance:g}"
            )
        for a in self.actions:
            first = "-" if a.first_step is None else str(a.first_step)
            lines.append(f"  {a.label:<22} {a.max_error:7.3g}  {first:>10}  {'ok' if a.ok else 'DISAGREES'}")
        lines.extend(f"  note: {n}" for n in self.notes)
        first = self.first_disagreement()
        if self.ok:
            lines.append(f"parity OK: every term within {self.tolerance:g} (depth {self.depth_tolerance:g})")
        elif first is None:
            lines.append(
                "observations agree, actions do not: the policy does not reproduce the log's actions from the log's "
                "own inputs (another policy file, or a different history or recurrent-state handling)"
            )
        else:
            name, step = first
            diag = self.diagnosis_of(name)
            lines.append(f"first disagreement: {name} at step {step}" + (f": {diag}" if diag else ""))
        return "\n".join(lines)


# ---- rebuilding with the deployment pipeline ----------------------------------------------------------------


def rebuild_observations(log: ParityLog, card: PolicyCard, profile: RobotProfile, quat_order: str | None = None):
    """o_t for every step by :class:`ObservationBuilder` from the log's raw state: ``(T, obs_size)`` float32."""
    log_map = JointMap(log.joint_names, profile.joints.names, source=f"{log.source}: log")
    builder = ObservationBuilder(card, profile)
    rpy = quat_to_rpy(log.base_quat, quat_order or log.quat_order)
    out = np.zeros((log.steps, card.obs_size), dtype=np.float32)
    state = RobotState(imu=ImuReading())
    for t in range(log.steps):
        state.imu.rpy[:] = rpy[t]
        state.imu.gyro[:] = log.base_ang_vel[t]
        log_map.to_sdk(log.joint_pos[t], out=state.q)
        log_map.to_sdk(log.joint_vel[t], out=state.dq)
        out[t] = builder.build(state, log.command[t], log.last_action[t])
    return out


def _depth_frames(log: ParityLog) -> list[DepthFrame | None]:
    assert log.depth_raw is not None and log.depth_stamp is not None and log.depth_frame is not None
    h, w = log.depth_raw.shape[1:]
    intr = CameraIntrinsics(w, h, 1.0, 1.0, w / 2, h / 2)  # the pipeline does not use intrinsics
    frames = [DepthFrame(float(s), log.depth_raw[k], intr, log.depth_scale, k) for k, s in enumerate(log.depth_stamp)]
    return [frames[k] if k >= 0 else None for k in log.depth_frame]


def rebuild_depth(log: ParityLog, spec: DepthSpec, upto: int | None = None) -> np.ndarray:
    """The depth input at every step (the first ``upto``) by :class:`DepthStack` from the log's raw frames:
    ``(T, H2, H, W)`` float32."""
    stack = DepthStack(spec)
    frames = _depth_frames(log)
    times = log.times()
    starts = log.starts()
    steps = log.steps if upto is None else min(upto, log.steps)
    out = np.zeros((steps, *spec.input_shape[1:]), dtype=np.float32)
    for t in range(steps):
        if starts[t] and t:
            stack.reset()
        out[t] = stack.update(frames[t], float(times[t])).array[0]
    return out


# ---- comparing and diagnosing -------------------------------------------------------------------------------


def _first_over(err: np.ndarray, tol: float) -> int | None:
    over = np.nonzero(err.reshape(err.shape[0], -1).max(axis=1) > tol)[0]
    return int(over[0]) if over.size else None


def _matches(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    return bool(a.size) and float(np.max(np.abs(a - b))) <= tol


def _scale_diagnosis(name: str, logged: np.ndarray, rebuilt: np.ndarray, clip: float, tol: float) -> str | None:
    """logged = c x rebuilt: degrees for radians (c = pi/180 or 180/pi) or another constant factor."""
    keep = (np.abs(rebuilt) < 0.999 * clip) & (np.abs(logged) < 0.999 * clip)
    r, lg = rebuilt[keep], logged[keep]
    denom = float(np.dot(r, r))
    if r.size < 3 or denom < 1e-12:
        return None
    c = float(np.dot(lg, r) / denom)
    if not _matches(lg, c * r, tol + 1e-5 * float(np.max(np.abs(lg)))) or abs(c - 1.0) < 1e-6 or abs(c) < 1e-9:
        return None
    if abs(c * 180.0 / math.pi - 1.0) < 2e-3:
        return f"degrees for radians: the deployment's {name} is 57.3x the training's (a value in deg used as rad)"
    if abs(c * math.pi / 180.0 - 1.0) < 2e-3:
        return f"degrees for radians: the training's {name} is 57.3x the deployment's (rad where deg were used)"
    return f"constant scale factor: training's {name} = {c:.6g} x the deployment's (check the card's scale)"


def _delay_diagnosis(name: str, logged: np.ndarray, rebuilt: np.ndarray, tol: float) -> str | None:
    if _matches(logged[1:], rebuilt[:-1], tol) and not _matches(logged[1:], rebuilt[1:], tol):
        return f"one-frame delay: the training's {name} at step t is the deployment's at t-1"
    if _matches(logged[:-1], rebuilt[1:], tol) and not _matches(logged[:-1], rebuilt[:-1], tol):
        return f"one-frame delay: the deployment's {name} lags the training's by one step"
    return None


def _mirror(names: list[str]) -> list[int]:
    swap = {"FL": "FR", "FR": "FL", "HL": "HR", "HR": "HL"}
    return [names.index(swap[n[:2]] + n[2:]) if n[:2] in swap else i for i, n in enumerate(names)]


def _joint_diagnosis(
    name: str, logged: np.ndarray, rebuilt: np.ndarray, card: PolicyCard, tol: float, slice_scale: np.ndarray
) -> str | None:
    """Match every deployed column to a training column (with sign): a permutation or the left/right mirror."""
    names = [normalise_joint_name(n) for n in card.joint_names]
    offset = card.control.stand_pose_array if name == "joint_pos" else np.zeros(12)
    lg = logged / slice_scale + offset  # absolute, unscaled: a moved joint keeps its value
    rb = rebuilt / slice_scale + offset
    tol_abs = tol / float(np.min(np.abs(slice_scale)) or 1.0)
    mirror = _mirror(names)
    mapping, signs = [], []
    for i in range(12):
        preferred = [i, mirror[i], *range(12)]
        found = None
        for j in preferred:
            for sign in (1.0, -1.0):
                if _matches(rb[:, i], sign * lg[:, j], tol_abs):
                    found = (j, sign)
                    break
            if found:
                break
        if found is None:
            return None
        mapping.append(found[0])
        signs.append(found[1])
    if sorted(mapping) != list(range(12)) or (mapping == list(range(12)) and all(s > 0 for s in signs)):
        return None
    flipped = [names[i] for i in range(12) if signs[i] < 0]
    if mapping == mirror:
        extra = f", sign flipped on {', '.join(flipped)}" if flipped else ""
        return f"left/right mirror: the deployment's left legs carry the training's right legs{extra}"
    pairs = [f"{names[i]}<-{names[j]}" for i, j in enumerate(mapping) if i != j]
    if not pairs:
        return f"joint sign: {', '.join(flipped)} reversed"
    more = f" (+{len(pairs) - 4} more)" if len(pairs) > 4 else ""
    return f"joint permutation: deployed<-training {', '.join(pairs[:4])}{more}"


def _gyro_frame_diagnosis(log: ParityLog, logged: np.ndarray, rebuilt: np.ndarray, scale, tol: float) -> str | None:
    rot = rpy_to_matrix(quat_to_rpy(log.base_quat, log.quat_order))  # body-to-world
    body = logged / scale
    deployed = rebuilt / scale
    tol_abs = tol / float(np.min(np.abs(scale)))
    if _matches(deployed, np.einsum("tij,tj->ti", rot, body), tol_abs):
        return "gyro frame: the deployment's angular velocity is in the world frame, training used the body frame"
    if _matches(body, np.einsum("tij,tj->ti", rot, deployed), tol_abs):
        return "gyro frame: the training's angular velocity is in the world frame, the deployment's in the body frame"
    return None


def _quat_diagnosis(log: ParityLog, logged: np.ndarray, scale, tol: float) -> str | None:
    other = "xyzw" if log.quat_order == "wxyz" else "wxyz"
    gravity = projected_gravity(quat_to_rpy(log.base_quat, other)) * scale
    if _matches(logged, gravity, tol):
        return f"quaternion order: the log's quaternions are {other}, not {log.quat_order} as it states"
    q = log.base_quat.astype(np.float64).copy()
    vector = slice(1, 4) if log.quat_order == "wxyz" else slice(0, 3)
    q[:, vector] *= -1.0  # conjugate: world-to-body read as body-to-world
    if _matches(logged, projected_gravity(quat_to_rpy(q, log.quat_order)) * scale, tol):
        return "quaternion convention: the log's quaternions rotate world to body, not body to world"
    return None


def _term_results(log: ParityLog, card: PolicyCard, rebuilt: np.ndarray, tol: float) -> list[TermResult]:
    results = []
    logged_all = log.obs.astype(np.float64)
    for term, sl in zip(card.observation.terms, card.observation.slices().values()):
        logged, deployed = logged_all[:, sl], rebuilt[:, sl].astype(np.float64)
        err = np.abs(logged - deployed)
        worst = np.unravel_index(int(np.argmax(err)), err.shape)
        result = TermResult(term.name, float(err.max()), _first_over(err, tol), int(worst[0]), int(worst[1]))
        if not result.ok:
            scale = term.scale_array
            clip = min(term.clip or math.inf, card.observation.clip)
            diagnosis = _delay_diagnosis(term.name, logged, deployed, tol)
            if diagnosis is None and term.name in JOINT_TERMS:
                diagnosis = _joint_diagnosis(term.name, logged, deployed, card, tol, scale)
            if diagnosis is None and term.name == "base_ang_vel":
                diagnosis = _gyro_frame_diagnosis(log, logged, deployed, scale, tol)
            if diagnosis is None and term.name == "projected_gravity":
                diagnosis = _quat_diagnosis(log, logged, scale, tol)
            if diagnosis is None:
                diagnosis = _scale_diagnosis(term.name, logged, deployed, clip, tol)
            result.diagnosis = diagnosis
        results.append(result)
    return results


def _depth_diagnosis(log: ParityLog, spec: DepthSpec, logged: np.ndarray, tol: float) -> str | None:
    for delay in (spec.delay_frames + 1, spec.delay_frames - 1, spec.delay_frames + 2):
        if delay < 0:
            continue
        shifted = rebuild_depth(log, dataclasses.replace(spec, delay_frames=delay))
        if _matches(shifted, logged, tol):
            older = "older" if delay > spec.delay_frames else "newer"
            return (
                f"one-frame delay: the training's depth is {abs(delay - spec.delay_frames)} frame(s) {older} "
                f"(delay_frames {delay}; the card says {spec.delay_frames})"
            )
    # Clip range / normalisation: fit logged = a * clip(d, near, far') + b over a grid of far', on the newest
    # channel of up to six steps where a new frame arrived.
    assert log.depth_frame is not None
    firsts = [int(t) for t in np.unique(log.depth_frame, return_index=True)[1] if log.depth_frame[t] >= 0]
    if not firsts:
        return None
    steps = sorted(firsts)[:: max(1, len(firsts) // 6)][:6]
    target = logged[steps, -1].ravel()

    def metric(far: float) -> np.ndarray:
        plain = dataclasses.replace(spec, far=far, norm_scale=1.0, norm_offset=0.0)
        return rebuild_depth(log, plain, upto=steps[-1] + 1)[steps, -1].ravel().astype(np.float64)

    def fit(far: float) -> tuple[float, float, float]:
        design = np.stack([metric(far), np.ones(target.size)], axis=1)
        (a, b), *_ = np.linalg.lstsq(design, target, rcond=None)
        return float(np.max(np.abs(design @ np.array([a, b]) - target))), float(a), float(b)

    scene_max = float(metric(1e3).max())
    grid = np.arange(0.2, min(scene_max, 20.0) + 0.1, 0.1)
    best = float(grid[int(np.argmin([fit(f)[0] for f in grid]))])
    fits = [(fit(f), f) for f in np.arange(max(0.05, best - 0.1), best + 0.1, 0.005)]
    (residual, a, b), far = min(fits, key=lambda x: x[0][0])
    if residual > 10 * tol:
        return None
    if abs(far - spec.far) > 0.02 * spec.far and spec.far < scene_max:
        return (
            f"depth clip range: the training clipped depth at {far:.2f} m, the card says {spec.far:g} m "
            f"(training normalisation d * {a:.4g} + {b:.4g})"
        )
    if abs(a - spec.norm_scale) > 1e-3 * abs(spec.norm_scale) or abs(b - spec.norm_offset) > 1e-3:
        return (
            f"depth normalisation: the training used d * {a:.4g} + {b:.4g}, the card says "
            f"d * {spec.norm_scale:g} + {spec.norm_offset:g}"
        )
    return None


def _depth_result(log: ParityLog, card: PolicyCard, tol: float) -> DepthResult:
    spec = card.depth
    assert spec is not None and log.depth_input is not None
    if log.depth_input.shape[1:] != spec.input_shape[1:]:
        raise UserError(
            f"{log.source}: depth_input: shape {log.depth_input.shape[1:]}, the card's input is {spec.input_shape[1:]}"
        )
    rebuilt = rebuild_depth(log, spec)
    err = np.abs(rebuilt.astype(np.float64) - log.depth_input.astype(np.float64))
    worst = tuple(int(i) for i in np.unravel_index(int(np.argmax(err)), err.shape))
    result = DepthResult(
        max_error=float(err.max()),
        mean_error=float(err.mean()),
        p99_error=float(np.percentile(err, 99)),
        fraction_over=float(np.mean(err > tol)),
        worst_pixel=worst,  # type: ignore[arg-type]
        first_step=_first_over(err, tol),
    )
    if not result.ok:
        result.diagnosis = _depth_diagnosis(log, spec, log.depth_input.astype(np.float64), tol)
    return result


def _action_results(log: ParityLog, runner: Any, rebuilt_obs: np.ndarray, tol: float) -> list[ActionResult]:
    card = runner.card
    out = []
    inputs = [("actions (log's inputs)", log.obs.astype(np.float32), log.depth_input)]
    inputs.append(("actions (deployed)", rebuilt_obs, rebuild_depth(log, card.depth) if log.has_depth else None))
    starts = log.starts()
    for label, obs, depth in inputs:
        history = ProprioHistory(card)
        actions = np.zeros((log.steps, 12), dtype=np.float64)
        for t in range(log.steps):
            if starts[t]:
                history.reset()
                runner.reset()
            proprio = history.push(obs[t])
            d = None
            if runner.uses_depth:
                if depth is None:
                    raise UserError(f"{log.source}: the policy needs depth but the log has none")
                d = np.ascontiguousarray(depth[t][None], dtype=np.float32)
            actions[t] = runner.step(proprio, d, True).action
        err = np.abs(actions - log.action)
        out.append(ActionResult(label, float(err.max()), _first_over(err, tol)))
    return out


def check_parity(
    log: ParityLog,
    card: PolicyCard | None = None,
    profile: RobotProfile | None = None,
    *,
    runner: Any = None,
    tolerance: float = 1e-4,
    depth_tolerance: float = 1e-3,
    action_tolerance: float = 1e-4,
) -> ParityReport:
    """Compare the log with the deployment pipeline (see the module doc). ``card`` defaults to the runner's card,
    then the log's own; ``runner`` (a :class:`~pie_deploy.policy.runner.PolicyRunner`) adds the action comparison."""
    profile = profile or load_profile()
    card = card or (runner.card if runner is not None else None) or log.card()
    if card is None:
        raise UserError(f"{log.source}: the log carries no card; give --card or --policy")
    if log.obs.shape[1] != card.obs_size:
        raise UserError(
            f"{log.source}: obs: {log.obs.shape[1]} values per step, card {card.name!r} has {card.obs_size}"
        )
    rebuilt = rebuild_observations(log, card, profile)
    report = ParityReport(
        log=log.source,
        card=card.name,
        steps=log.steps,
        tolerance=tolerance,
        depth_tolerance=depth_tolerance,
        terms=_term_results(log, card, rebuilt, tolerance),
    )
    if card.depth is not None and log.has_depth:
        report.depth = _depth_result(log, card, depth_tolerance)
    elif card.depth is not None:
        report.notes.append("the card has a depth spec but the log has no depth: depth not compared")
    if runner is not None:
        if log.action is None:
            report.notes.append("the log has no actions: the policy's actions were not compared")
        else:
            report.actions = _action_results(log, runner, rebuilt, action_tolerance)
    return report


def card_json(card: PolicyCard) -> str:
    return json.dumps(card.to_dict(), sort_keys=True)
