"""Diagnoses: when a term disagrees, name the known mistake whose pattern the error matches (joint permutation,
left/right mirror, degrees for radians, gyro frame, quaternion order, a constant scale factor, depth clip range or
normalisation, a one-frame delay)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from hal.geometry import quat_to_rpy, rpy_to_matrix
from hal.joints import normalise_joint_name
from pie_deploy.control.observation import projected_gravity
from pie_deploy.parity.log import ParityLog
from pie_deploy.parity.rebuild import rebuild_depth
from pie_deploy.policy.card import DepthSpec, PolicyCard


def first_over(err: np.ndarray, tol: float) -> int | None:
    over = np.nonzero(err.reshape(err.shape[0], -1).max(axis=1) > tol)[0]
    return int(over[0]) if over.size else None


def matches(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    return bool(a.size) and float(np.max(np.abs(a - b))) <= tol


def scale_diagnosis(name: str, logged: np.ndarray, rebuilt: np.ndarray, clip: float, tol: float) -> str | None:
    """logged = c x rebuilt: degrees for radians (c = pi/180 or 180/pi) or another constant factor."""
    keep = (np.abs(rebuilt) < 0.999 * clip) & (np.abs(logged) < 0.999 * clip)
    r, lg = rebuilt[keep], logged[keep]
    denom = float(np.dot(r, r))
    if r.size < 3 or denom < 1e-12:
        return None
    c = float(np.dot(lg, r) / denom)
    if not matches(lg, c * r, tol + 1e-5 * float(np.max(np.abs(lg)))) or abs(c - 1.0) < 1e-6 or abs(c) < 1e-9:
        return None
    if abs(c * 180.0 / math.pi - 1.0) < 2e-3:
        return f"degrees for radians: the deployment's {name} is 57.3x the training's (a value in deg used as rad)"
    if abs(c * math.pi / 180.0 - 1.0) < 2e-3:
        return f"degrees for radians: the training's {name} is 57.3x the deployment's (rad where deg were used)"
    return f"constant scale factor: training's {name} = {c:.6g} x the deployment's (check the card's scale)"


def delay_diagnosis(name: str, logged: np.ndarray, rebuilt: np.ndarray, tol: float) -> str | None:
    if matches(logged[1:], rebuilt[:-1], tol) and not matches(logged[1:], rebuilt[1:], tol):
        return f"one-frame delay: the training's {name} at step t is the deployment's at t-1"
    if matches(logged[:-1], rebuilt[1:], tol) and not matches(logged[:-1], rebuilt[:-1], tol):
        return f"one-frame delay: the deployment's {name} lags the training's by one step"
    return None


def mirrored(names: list[str]) -> list[int]:
    swap = {"FL": "FR", "FR": "FL", "HL": "HR", "HR": "HL"}
    return [names.index(swap[n[:2]] + n[2:]) if n[:2] in swap else i for i, n in enumerate(names)]


def joint_diagnosis(
    name: str, logged: np.ndarray, rebuilt: np.ndarray, card: PolicyCard, tol: float, slice_scale: np.ndarray
) -> str | None:
    """Match every deployed column to a training column (with sign): a permutation or the left/right mirror."""
    names = [normalise_joint_name(n) for n in card.joint_names]
    offset = card.control.stand_pose_array if name == "joint_pos" else np.zeros(12)
    lg = logged / slice_scale + offset  # absolute, unscaled: a moved joint keeps its value
    rb = rebuilt / slice_scale + offset
    tol_abs = tol / float(np.min(np.abs(slice_scale)) or 1.0)
    mirror = mirrored(names)
    mapping, signs = [], []
    for i in range(12):
        preferred = [i, mirror[i], *range(12)]
        found = None
        for j in preferred:
            for sign in (1.0, -1.0):
                if matches(rb[:, i], sign * lg[:, j], tol_abs):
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


def gyro_frame_diagnosis(log: ParityLog, logged: np.ndarray, rebuilt: np.ndarray, scale, tol: float) -> str | None:
    rot = rpy_to_matrix(quat_to_rpy(log.base_quat, log.quat_order))  # body-to-world
    body = logged / scale
    deployed = rebuilt / scale
    tol_abs = tol / float(np.min(np.abs(scale)))
    if matches(deployed, np.einsum("tij,tj->ti", rot, body), tol_abs):
        return "gyro frame: the deployment's angular velocity is in the world frame, training used the body frame"
    if matches(body, np.einsum("tij,tj->ti", rot, deployed), tol_abs):
        return "gyro frame: the training's angular velocity is in the world frame, the deployment's in the body frame"
    return None


def quat_diagnosis(log: ParityLog, logged: np.ndarray, scale, tol: float) -> str | None:
    other = "xyzw" if log.quat_order == "wxyz" else "wxyz"
    gravity = projected_gravity(quat_to_rpy(log.base_quat, other)) * scale
    if matches(logged, gravity, tol):
        return f"quaternion order: the log's quaternions are {other}, not {log.quat_order} as it states"
    q = log.base_quat.astype(np.float64).copy()
    vector = slice(1, 4) if log.quat_order == "wxyz" else slice(0, 3)
    q[:, vector] *= -1.0  # conjugate: world-to-body read as body-to-world
    if matches(logged, projected_gravity(quat_to_rpy(q, log.quat_order)) * scale, tol):
        return "quaternion convention: the log's quaternions rotate world to body, not body to world"
    return None


def depth_diagnosis(log: ParityLog, spec: DepthSpec, logged: np.ndarray, tol: float) -> str | None:
    for delay in (spec.delay_frames + 1, spec.delay_frames - 1, spec.delay_frames + 2):
        if delay < 0:
            continue
        shifted = rebuild_depth(log, dataclasses.replace(spec, delay_frames=delay))
        if matches(shifted, logged, tol):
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
