"""The control step's cost on this computer: what runs per POLICY period on the robot's computer, without a robot.

The real `Controller` runs POLICY periods against a bus whose ``read_state``
returns a recorded state (re-stamped every period) and whose ``send`` only advances a simulated clock, and a camera
that hands over a recorded z16 frame at the card's depth rate. The state and frame are recorded once at start from
the simulated Lite3 standing on flat ground (SimRobot + SimDepthCamera at the card's source resolution), so the
figures are the compute of read, depth stack, observation, policy inference, guard and send, and nothing else.

Reported (milliseconds, p50 and p99 over the periods): every part of the period, the observation builder alone
(``ObservationBuilder.build`` timed on the same state; the rest of "observation" is the policy step's glue:
command clip, history, action to target), and the figures the targets speak of: observation + guard against
inference (medians) and the period's p99.

Run it on the robot's computer from the installed wheel (onnxruntime on one intra-op thread, the process pinned
to one core)::

    python -m pie_deploy.control.bench [--policy PATH] [--periods 1500] [--cpu N] [--clock wall|cpu]

``--clock cpu`` times every part by this thread's CPU time instead of the wall clock (the controller's, the policy
runner's and the rate loop's ``perf_counter`` read ``thread_time`` for the run): on a shared machine what other
processes take is then left out, at about half a microsecond more per reading. Figures for the robot: ``wall``.

``--short`` checks that the run did what it names (the expected number of POLICY periods, no fault) and prints no
timing verdict (CI). Blocking: the run takes about ``periods`` times one period's compute (no sleeping).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
import types
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from hal.base import DepthCamera, JointBus
from hal.clock import SimClock
from hal.types import DepthFrame, JointCommand, RobotState

#: Targets (issue 26), milliseconds and ratios.
MAX_OVERHEAD_MS = 0.15
MAX_OVERHEAD_RATIO = 0.5
MAX_PERIOD_P99_MS = 1.0
#: The parts of a period reported (``total`` is the whole period's compute, `PeriodTimings.compute_s`).
PARTS = ("total", "read", "depth", "observation", "policy", "guard", "send", "prefetch")
#: Periods skipped at the start (first calls, warm caches).
WARM_PERIODS = 10


class ReplayBus(JointBus):
    """A recorded state with a fresh stamp (and tick) every period; ``send`` advances the (simulated) clock and
    makes the state's joint torques the command's PD torque (clipped to ``torque``, Nm), as a robot that follows
    its commands reports them (the link supervisor checks that)."""

    def __init__(self, state: RobotState, period: float, torque: np.ndarray) -> None:
        self.clock, self.state, self.period, self.control_dt = SimClock(), state, period, period
        self.torque = np.asarray(torque, dtype=np.float64)

    def connect(self) -> None: ...

    def disconnect(self) -> None: ...

    def read_state(self) -> RobotState:
        self.state.stamp = self.state.imu.stamp = now = self.clock.now()
        self.state.tick = round(now * 1000)
        return self.state

    def send(self, command: JointCommand) -> None:
        s = self.state
        s.tau = np.clip(command.kp * (command.q - s.q) + command.kd * (command.dq - s.dq) + command.tau_ff,
                        -self.torque, self.torque)  # fmt: skip
        self.clock.advance(self.period)


class ReplayCamera(DepthCamera):
    """A recorded frame re-stamped at ``rate_hz`` of clock time."""

    def __init__(self, frame: DepthFrame, clock: SimClock, rate_hz: float = 10.0) -> None:
        self.frame, self.clock, self.index, self.period = frame, clock, -1, 1.0 / rate_hz

    def connect(self) -> None: ...

    def disconnect(self) -> None: ...

    def latest(self) -> DepthFrame:
        due = int(self.clock.now() / self.period + 1e-9)
        if due != self.index:
            self.index = due
            f = self.frame
            self.frame = DepthFrame(due * self.period, f.depth, f.intrinsics, f.depth_scale, due)
        return self.frame


def recorded_inputs(profile: Any, card: Any) -> tuple[RobotState, DepthFrame | None]:
    """One state and (with depth) one frame of the simulated Lite3 standing on flat ground."""
    from hal.sim.camera import SimDepthCamera
    from hal.sim.robot import SimRobot

    robot = SimRobot(profile, control_dt=card.control.period_s)
    frame = None
    if card.depth is not None:
        d = card.depth
        camera = SimDepthCamera(robot, width=d.source_width, height=d.source_height, rate_hz=d.rate_hz)
        frame = camera.capture()
    return robot.read_state().copy(), frame


def run_periods(policy: Any, profile: Any, state: RobotState, frame: DepthFrame | None, periods: int) -> list[Any]:
    """``periods`` controller periods on the replayed inputs; the POLICY periods' records after the warm-up."""
    from pie_deploy.control.controller import Controller
    from pie_deploy.control.inputs.velocity import ConstantCommand
    from pie_deploy.control.modes import Mode

    card = policy.card
    bus = ReplayBus(state, card.control.period_s, profile.joints.torque_array)
    camera = None if frame is None else ReplayCamera(frame, bus.clock, card.depth.rate_hz)
    records: list[Any] = []
    ctrl = Controller(bus, camera, policy, profile, bus.clock, ConstantCommand(0.5), skip_stand_up=True)
    ctrl.observers.append(records.append)
    ctrl.run(duration_s=periods * card.control.period_s)
    return [r for r in records if r.mode == Mode.POLICY][WARM_PERIODS:]


def observation_times(policy: Any, profile: Any, state: RobotState, n: int, clock: str = "wall") -> np.ndarray:
    """Seconds per ``ObservationBuilder.build`` call on ``state`` (the observation's own share of the period)."""
    read = time.thread_time if clock == "cpu" else time.perf_counter
    from pie_deploy.control.observation import ObservationBuilder

    builder = ObservationBuilder(policy.card, profile)
    command = np.array([0.5, 0.0, 0.0])
    last = np.zeros(12, dtype=np.float32)
    times = np.empty(n)
    for i in range(n):
        t0 = read()
        builder.build(state, command, last)
        times[i] = read() - t0
    return times


@contextlib.contextmanager
def cpu_clock() -> Iterator[None]:
    """While open, the controller, the policy runner and the rate loop time their parts by this thread's CPU time
    (their module's ``time.perf_counter`` reads ``time.thread_time``)."""
    from pie_deploy.control import controller, loop
    from pie_deploy.policy import runner

    modules = (controller, loop, runner)
    shim = types.SimpleNamespace(**{k: getattr(time, k) for k in dir(time) if not k.startswith("_")})
    shim.perf_counter = time.thread_time
    saved = [m.time for m in modules]
    for m in modules:
        m.time = shim  # type: ignore[attr-defined]
    try:
        yield
    finally:
        for m, original in zip(modules, saved):
            m.time = original  # type: ignore[attr-defined]


def measure(policy_path: Path, periods: int, threads: int = 1, clock: str = "wall") -> dict[str, Any]:
    """p50/p99 (ms) of each part of the period, the observation builder alone, and the run's checks; ``clock``
    ``"cpu"`` times the parts by CPU time (`cpu_clock`)."""
    from pie_deploy.config.profile import load_profile
    from pie_deploy.policy.runner import PolicyRunner

    profile = load_profile()
    policy = PolicyRunner.load(policy_path, threads=threads, profile=profile)
    state, frame = recorded_inputs(profile, policy.card)
    with cpu_clock() if clock == "cpu" else contextlib.nullcontext():
        records = run_periods(policy, profile, state, frame, periods)
    parts: dict[str, list[float]] = {k: [] for k in PARTS}
    for r in records:
        t = r.timings
        parts["total"].append(t.compute_s)
        for name in PARTS[1:]:  # (an older tree's timings, run as a baseline, may lack a part: 0 there)
            parts[name].append(getattr(t, f"{name}_s", 0.0))
    build = observation_times(policy, profile, state, max(len(records), 1), clock)
    figures = {name: _pct(values) for name, values in parts.items()}
    figures["observation builder"] = _pct(build)
    faults = sorted({e.kind for r in records for e in r.safety_events if e.kind != "clipped"})
    return {
        "policy": policy_path.name,
        "clock": clock,
        "periods": len(records),
        "expected_periods": periods - WARM_PERIODS,  # WAIT_STATE hands over to POLICY within the first period
        "faults": faults,
        # the depth frames taken, and the periods that computed the next stack's features ahead (after their send)
        "frames": sum(bool(r.depth_changed) for r in records),
        "prefetches": sum(r.timings.prefetch_s > 0 for r in records if hasattr(r.timings, "prefetch_s")),
        "prefetch_expected": bool(getattr(policy, "prefetches_depth", False) and policy.card.depth.delay_frames > 0),
        "ms": figures,
    }


def _pct(values: Any) -> dict[str, float]:
    arr = np.asarray(values, dtype=np.float64) * 1e3
    if not arr.size:
        return {"p50": float("nan"), "p99": float("nan")}
    return {"p50": float(np.percentile(arr, 50)), "p99": float(np.percentile(arr, 99))}


def verdict(result: dict[str, Any]) -> list[str]:
    """The targets' lines: observation + guard against inference, the period's p99."""
    ms = result["ms"]
    overhead = ms["observation"]["p50"] + ms["guard"]["p50"]
    ratio = overhead / ms["policy"]["p50"]
    p99 = ms["total"]["p99"]

    def met(ok: bool) -> str:
        return "met" if ok else "NOT met"

    return [
        f"observation + guard p50 {overhead:.3f} ms (target <= {MAX_OVERHEAD_MS} ms: "
        f"{met(overhead <= MAX_OVERHEAD_MS)}), {ratio:.3f} of inference {ms['policy']['p50']:.3f} ms "
        f"(target <= {MAX_OVERHEAD_RATIO}: {met(ratio <= MAX_OVERHEAD_RATIO)})",
        f"  of which the observation builder alone p50 {ms['observation builder']['p50']:.3f} ms",
        f"period compute p99 {p99:.3f} ms (target <= {MAX_PERIOD_P99_MS} ms: {met(p99 <= MAX_PERIOD_P99_MS)})",
    ]


def print_report(label: str, result: dict[str, Any]) -> None:
    print(f"{label}: {result['policy']}, {result['periods']} policy periods, 1 intra-op thread, "
          f"{result['clock']} clock")  # fmt: skip
    for name, v in result["ms"].items():
        print(f"  {name:<20} p50 {v['p50']:7.3f} ms   p99 {v['p99']:7.3f} ms")
    for line in verdict(result):
        print(f"  {line}")


def check(result: dict[str, Any]) -> list[str]:
    """What the run promised: the expected number of POLICY periods, no fault, and (a policy that computes depth
    features ahead) a prefetch after every taken frame."""
    problems = []
    if result["periods"] != result["expected_periods"]:
        problems.append(f"{result['periods']} POLICY periods timed, expected {result['expected_periods']}")
    if result["faults"]:
        problems.append(f"safety events during the run: {', '.join(result['faults'])}")
    if result.get("prefetch_expected") and result["prefetches"] < result["frames"] - 1:
        problems.append(f"the next stack's depth features were computed ahead after {result['prefetches']} of "
                        f"{result['frames']} frames")  # fmt: skip
    return problems


def pin(cpu: int | None) -> int | None:
    """Pin this process to ``cpu`` (None: the last CPU it may use); the CPU, or None where pinning is unsupported."""
    with contextlib.suppress(AttributeError, OSError):
        chosen = max(os.sched_getaffinity(0)) if cpu is None else cpu
        os.sched_setaffinity(0, {chosen})
        return chosen
    return None


def main(argv: list[str] | None = None) -> int:
    from pie_deploy.config.resources import policies_dir

    parser = argparse.ArgumentParser(prog="python -m pie_deploy.control.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--policy", type=Path, default=None, help="ONNX policy (default: the packaged pie_sim.onnx)")
    parser.add_argument("--periods", type=int, default=1500, help="control periods to run (>= 20)")
    parser.add_argument("--cpu", type=int, default=None, help="CPU to pin to (default: the last one)")
    parser.add_argument("--clock", choices=("wall", "cpu"), default="wall", help="time the parts by (default wall)")
    parser.add_argument("--short", action="store_true", help="check the run only (CI): no timing verdict")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    policy = args.policy or policies_dir() / "pie_sim.onnx"
    if args.periods < 20:
        print("--periods must be at least 20", file=sys.stderr)
        return 2
    if not policy.is_file():
        print(f"{policy}: no such policy file", file=sys.stderr)
        return 2
    pin(args.cpu)
    result = measure(policy, 60 if args.short else args.periods, clock=args.clock)
    if args.json is not None:
        args.json.write_text(json.dumps(result))
    problems = check(result)
    if args.short:
        print(f"{result['policy']}: {result['periods']} policy periods timed, no fault" if not problems else "")
    else:
        print_report("controller compute per period, robot side (recorded state and frame, no simulator)", result)
    for p in problems:
        print(f"FAILED: {p}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
