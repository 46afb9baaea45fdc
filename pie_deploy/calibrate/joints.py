"""Joint checks: ``pie-deploy calibrate joints``.

Two stages, both on readings as the bus delivers them (rad, SDK order):

1. **Known pose.** With the robot hanging or lying in a pose the operator knows (legs resting against their
   stops, or held in a jig), the readings against the expected pose give per-joint offsets (reading minus true),
   sign errors (the reading is the expected value negated), swapped pairs (two readings match each other's
   expected values) and readings outside the joint limits.
2. **Motion.** After the operator confirms, every joint is held at low gain at its current reading while one joint
   at a time is moved a small amplitude and back. The joint must move by name, in the commanded direction: the
   readings show whether command and reading agree, the operator (a person watching, or the simulated operator)
   whether the right leg moved the right way. A motion that shows up on another joint, both ways, names the
   swapped pair; a swap wired consistently through command and reading is only visible to the operator.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hal.base import JointBus
from hal.clock import Clock
from hal.joints import JointLimits
from hal.types import JointCommand, RobotState
from pie_deploy.calibrate.operator import MotionObservation, Operator
from pie_deploy.calibrate.sampling import sample


@dataclass(frozen=True)
class PoseFinding:
    """One finding. Known-pose stage ``kind``: offset, sign, swap, limit, mismatch; motion stage: still, direction,
    crossed (a motion on the first joint moved the second), swap, hold (holding every joint moved some)."""

    kind: str
    joints: tuple[str, ...]
    message: str


@dataclass(frozen=True)
class PoseResult:
    reading: np.ndarray  # mean reading (12,)
    expected: np.ndarray  # (12,)
    offset: np.ndarray  # reading - expected, 0 where a sign or swap explains the difference (12,)
    findings: list[PoseFinding]
    tolerance: float
    #: Indices the pose could not explain by an offset (sign, swap, mismatch): the motion stage does not move them.
    suspect: frozenset[int] = frozenset()

    @property
    def swapped_pairs(self) -> list[tuple[str, str]]:
        return [(f.joints[0], f.joints[1]) for f in self.findings if f.kind == "swap"]

    @property
    def sign_errors(self) -> list[str]:
        return [f.joints[0] for f in self.findings if f.kind == "sign"]


def analyse_pose(
    readings: np.ndarray,
    expected: np.ndarray,
    joints: JointLimits,
    tolerance: float = 0.03,
    max_offset: float = 0.35,
) -> PoseResult:
    """Compare readings (N, 12) or (12,) with the expected pose (12,).

    ``tolerance`` (rad) is how well the pose is known: differences below it are not reported. A difference
    up to ``max_offset`` is an encoder offset; beyond it the joint is checked for a sign error (reading close to
    minus the expected value) and for a swap (two readings close to each other's expected values), otherwise it is a
    mismatch (wrong pose or a re-zeroed joint far off). Readings outside [lower, upper] are flagged too.
    """
    r = np.asarray(readings, dtype=np.float64)
    reading = r.mean(axis=0) if r.ndim == 2 else r
    e = np.asarray(expected, dtype=np.float64)
    names = joints.names
    diff = reading - e
    offset = np.where(np.abs(diff) > tolerance, diff, 0.0)
    findings: list[PoseFinding] = []
    suspect: dict[int, PoseFinding] = {}
    big = [i for i in range(len(e)) if abs(diff[i]) > max_offset]
    for i in big:  # swaps first: a pair explains two large differences at once
        if i in suspect:
            continue
        for j in big:
            if j <= i or j in suspect:
                continue
            if abs(reading[i] - e[j]) < 2 * tolerance and abs(reading[j] - e[i]) < 2 * tolerance:
                f = PoseFinding(
                    "swap",
                    (names[i], names[j]),
                    f"{names[i]} reads {reading[i]:+.3f} and {names[j]} reads {reading[j]:+.3f} rad: "
                    f"each matches the other's expected value, {names[i]} and {names[j]} are swapped",
                )
                suspect[i] = suspect[j] = f
                findings.append(f)
                break
    for i in big:
        if i in suspect:
            continue
        if abs(reading[i] + e[i]) < 2 * tolerance and abs(e[i]) > 2 * tolerance:
            f = PoseFinding(
                "sign",
                (names[i],),
                f"{names[i]} reads {reading[i]:+.3f} rad where {e[i]:+.3f} is expected: its sign is flipped",
            )
        else:
            f = PoseFinding(
                "mismatch",
                (names[i],),
                f"{names[i]} reads {reading[i]:+.3f} rad where {e[i]:+.3f} is expected "
                f"({diff[i]:+.3f}): too far for an encoder offset; check the pose and the joint",
            )
        suspect[i] = f
        findings.append(f)
    for i in range(len(e)):
        if i in suspect:
            offset[i] = 0.0
        elif offset[i] != 0.0:
            findings.append(PoseFinding("offset", (names[i],), f"{names[i]} offset {offset[i]:+.4f} rad"))
    lo, hi = joints.lower_array, joints.upper_array
    for i in np.nonzero((reading < lo) | (reading > hi))[0]:
        findings.append(
            PoseFinding(
                "limit",
                (names[i],),
                f"{names[i]} reads {reading[i]:+.3f} rad, outside its limits [{lo[i]:+.3f}, {hi[i]:+.3f}]",
            )
        )
    return PoseResult(reading, e, offset, findings, tolerance, frozenset(suspect))


# --- motion stage -------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MotionConfig:
    """Low-gain, small-amplitude motion: ramp to ``amplitude`` (rad) over ``ramp_s``, hold ``hold_s``, ramp back."""

    amplitude: float = 0.1
    kp: float = 20.0
    kd: float = 0.5
    ramp_s: float = 0.4
    hold_s: float = 0.4
    settle_s: float = 0.3
    period_s: float = 0.02
    #: A joint "moved" when its reading changed by more than this fraction of the amplitude.
    response_fraction: float = 0.4
    #: After the initial hold no joint may sit further than this from its target (rad): gravity sag at low gain
    #: stays well below it, a reading that belongs to another joint usually does not.
    hold_tolerance: float = 0.15

    def __post_init__(self) -> None:
        if not 0 < self.amplitude <= 0.2:
            raise ValueError("amplitude must be in (0, 0.2] rad")
        if not 0 < self.kp <= 30:
            raise ValueError("kp must be in (0, 30] Nm/rad for a calibration motion")


_LEG_WORDS = {"FL": "front-left", "FR": "front-right", "HL": "hind-left", "HR": "hind-right"}


def describe_motion(name: str, delta: float) -> str:
    """What a positive or negative change of joint ``name`` looks like (Lite3 axes: HipX about -x, HipY and Knee
    about -y; +HipX moves every foot towards the robot's right, +HipY swings the thigh forward, +Knee folds)."""
    leg, kind = name.split("_", 1)
    where = _LEG_WORDS.get(leg, leg)
    up = delta > 0
    if kind == "HipX":
        return f"the {where} leg swings out to the robot's {'right' if up else 'left'}"
    if kind == "HipY":
        return f"the {where} thigh swings {'forward' if up else 'backward'}"
    return f"the {where} knee {'folds (bends more)' if up else 'opens (straightens)'}"


@dataclass(frozen=True)
class JointMotion:
    """The response to a motion commanded on ``joint``: ``response`` is the change of every reading (12,) at the
    end of the hold, ``delta`` the commanded change."""

    joint: int
    delta: float
    response: np.ndarray
    observation: MotionObservation | None = None

    @property
    def own(self) -> float:
        return float(self.response[self.joint])

    @property
    def strongest(self) -> int:
        return int(np.argmax(np.abs(self.response)))


@dataclass(frozen=True)
class MotionResult:
    motions: list[JointMotion]
    findings: list[PoseFinding] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)

    @property
    def swapped_pairs(self) -> list[tuple[str, str]]:
        return [(f.joints[0], f.joints[1]) for f in self.findings if f.kind == "swap"]

    @property
    def ok(self) -> bool:
        return not self.findings


def analyse_motions(motions: list[JointMotion], names: list[str], response_fraction: float = 0.4) -> list[PoseFinding]:
    """Judge each motion. The operator's observation, where there is one, decides which joint physically moved and
    whether in the described direction (a swap wired consistently through command and reading looks healthy in the
    readings). Then the readings: the commanded joint must move by at least ``response_fraction`` of the commanded
    change, in its direction, and more than any other joint. A motion on A that moves B, and one on B that moves A,
    name the swapped pair A/B; one-sided, it is reported as "a motion commanded on A moved B"."""
    findings: list[PoseFinding] = []
    moved_other: dict[int, int] = {}
    for m in motions:
        need = response_fraction * abs(m.delta)
        k = m.strongest
        seen = m.observation
        if seen is not None and seen.moved is not None and seen.moved != names[m.joint] and seen.moved in names:
            moved_other[m.joint] = names.index(seen.moved)  # the reading agrees, but another joint moved
        elif seen is not None and seen.moved is None:
            findings.append(
                PoseFinding("still", (names[m.joint],), f"{names[m.joint]} did not move as seen by the operator")
            )
        elif seen is not None and not seen.as_expected:
            findings.append(
                PoseFinding(
                    "direction",
                    (names[m.joint],),
                    f"{names[m.joint]} moved the wrong way as seen by the operator "
                    f"(expected: {describe_motion(names[m.joint], m.delta)})",
                )
            )
        elif k != m.joint and abs(m.response[k]) >= need:
            moved_other[m.joint] = k
        elif abs(m.own) < need:
            findings.append(
                PoseFinding(
                    "still",
                    (names[m.joint],),
                    f"{names[m.joint]} did not move: commanded {m.delta:+.3f} rad, read {m.own:+.3f} rad",
                )
            )
        elif np.sign(m.own) != np.sign(m.delta):
            findings.append(
                PoseFinding(
                    "direction",
                    (names[m.joint],),
                    f"{names[m.joint]} moved the wrong way: commanded {m.delta:+.3f} rad, read {m.own:+.3f} rad",
                )
            )
    done: set[int] = set()
    for a, b in moved_other.items():
        if a in done:
            continue
        if moved_other.get(b) == a:
            findings.append(
                PoseFinding(
                    "swap",
                    (names[min(a, b)], names[max(a, b)]),
                    f"a motion on {names[a]} moves {names[b]} and one on {names[b]} moves "
                    f"{names[a]}: {names[min(a, b)]} and {names[max(a, b)]} are swapped",
                )
            )
            done |= {a, b}
        else:
            findings.append(
                PoseFinding("crossed", (names[a], names[b]), f"a motion commanded on {names[a]} moved {names[b]}")
            )
            done.add(a)
    return findings


def _mean_q(states: list[RobotState]) -> np.ndarray:
    return np.mean([s.q for s in states], axis=0)


def run_motions(
    bus: JointBus,
    clock: Clock,
    joints: JointLimits,
    config: MotionConfig,
    operator: Operator | None = None,
    order: list[int] | None = None,
    skip: frozenset[int] = frozenset(),
) -> MotionResult:
    """Stage 2 on a connected bus, one joint at a time (SDK order unless ``order``); joints in ``skip`` are held but
    not moved. Every joint is held at its reading at low gain. Blocks for about
    (2 ramp + hold + settle) per joint. Before any motion, a hold of ``settle_s`` must move nothing: if it does,
    the readings and the commands disagree and the stage stops with that finding.

    Targets always stay inside the soft limits: the motion goes the other way where +amplitude would leave them.
    """
    names = joints.names
    kp = np.full(len(names), config.kp)
    kd = np.full(len(names), config.kd)

    def hold(target: np.ndarray, seconds: float) -> list[RobotState]:
        target = target.copy()
        return sample(
            bus, clock, seconds, config.period_s, command=lambda t: JointCommand.hold(target, kp, kd, clock.now())
        )

    def step(target: np.ndarray) -> RobotState:
        return hold(target, config.period_s)[-1]

    hold_q = bus.read_state().q.copy()  # every joint's target, fixed for the whole stage
    settle = hold(hold_q, config.settle_s)
    drift = np.abs(settle[-1].q - hold_q)
    if np.any(drift > config.hold_tolerance):
        moved = [names[i] for i in np.nonzero(drift > config.hold_tolerance)[0]]
        return MotionResult(
            [],
            [
                PoseFinding(
                    "hold",
                    tuple(moved),
                    "holding every joint at its own reading moved "
                    + ", ".join(moved)
                    + ": readings and commands disagree (swapped or mis-mapped joints?)",
                )
            ],
        )
    motions: list[JointMotion] = []
    skipped = [names[i] for i in sorted(skip)]
    n_ramp = max(1, round(config.ramp_s / config.period_s))
    for j in order if order is not None else range(len(names)):
        if j in skip:
            continue
        before = _mean_q(hold(hold_q, config.period_s * 2))
        delta = config.amplitude
        if hold_q[j] + delta > joints.soft_upper[j]:
            delta = -delta
        if hold_q[j] + delta < joints.soft_lower[j]:
            skipped.append(names[j])
            continue
        description = describe_motion(names[j], delta)
        if operator is not None:
            operator.watch(names[j], description)
        target = hold_q.copy()
        for k in range(1, n_ramp + 1):
            target[j] = hold_q[j] + delta * (0.5 - 0.5 * np.cos(np.pi * k / n_ramp))
            step(target)
        end = hold(target, config.hold_s)
        response = _mean_q(end[-3:]) - before
        seen = operator.observe(names[j], description) if operator is not None else None
        for k in range(n_ramp - 1, -1, -1):
            target[j] = hold_q[j] + delta * (0.5 - 0.5 * np.cos(np.pi * k / n_ramp))
            step(target)
        hold(hold_q, config.settle_s)
        motions.append(JointMotion(j, delta, response, seen))
    return MotionResult(motions, analyse_motions(motions, names, config.response_fraction), skipped)


@dataclass(frozen=True)
class JointCalibration:
    pose: PoseResult
    motion: MotionResult | None

    @property
    def findings(self) -> list[PoseFinding]:
        return self.pose.findings + (self.motion.findings if self.motion is not None else [])

    @property
    def problems(self) -> list[PoseFinding]:
        """Findings that a position offset does not correct."""
        return [f for f in self.findings if f.kind != "offset"]

    @property
    def swapped_pairs(self) -> list[tuple[str, str]]:
        pairs = self.pose.swapped_pairs + (self.motion.swapped_pairs if self.motion is not None else [])
        return list(dict.fromkeys(pairs))


def calibrate_joints(
    bus: JointBus,
    clock: Clock,
    joints: JointLimits,
    expected: np.ndarray,
    operator: Operator,
    config: MotionConfig | None = None,
    pose_tolerance: float = 0.03,
    pose_samples_s: float = 0.5,
    move: bool = True,
) -> JointCalibration:
    """Both stages on a connected bus whose readings are raw (no position offset applied by the driver).

    The pose stage sends nothing (a real bus streams damping). The motion stage runs only when ``move`` and the
    operator confirms; joints the pose stage could not explain by an offset, or read outside their limits, are held
    but not moved.
    """
    config = config or MotionConfig()
    expected = np.asarray(expected, dtype=np.float64)
    if expected.shape != (len(joints.names),):
        raise ValueError(f"expected pose needs {len(joints.names)} values, got {expected.shape}")
    operator.instruct("Hang the robot (or lay it down) in the known pose and keep it still.", "pose")
    states = sample(bus, clock, pose_samples_s, config.period_s, on_tick=lambda t: operator.tick("pose", t))
    pose = analyse_pose(np.array([s.q for s in states]), expected, joints, pose_tolerance)
    if not move:
        return JointCalibration(pose, None)
    question = (
        f"Next, each joint moves {config.amplitude:.2f} rad and back at kp {config.kp:g}, one at a time: the robot "
        "must hang free with nothing near its legs. Start?"
    )
    if not operator.confirm(question):
        return JointCalibration(pose, None)
    skip = set(pose.suspect)
    skip |= {joints.names.index(f.joints[0]) for f in pose.findings if f.kind == "limit"}
    motion = run_motions(bus, clock, joints, config, operator, skip=frozenset(skip))
    return JointCalibration(pose, motion)
