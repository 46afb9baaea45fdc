"""Controller speed on one core: compute per control period with the reference PIE policy, the observation + guard
overhead as a ratio of policy inference, and the scheduler's period error next to a sleep-after-work loop.

1. **Compute per period.** The real :class:`~pie_deploy.control.controller.Controller` runs ``--periods`` POLICY periods
   against a bus whose ``read_state`` returns a recorded MuJoCo state (fresh stamp) and whose ``send`` does nothing,
   and a camera handing over a recorded 106x60 z16 frame at 10 Hz: what is timed is exactly what runs on the
   robot's computer per period (read, depth stack, observation, policy, guard, send), without the simulator.
   Reported: p50/p99 of the total and of each part. For reference the same controller on SimRobot +
   SimDepthCamera (physics and ray casting included) is reported too.
2. **Overhead ratio.** (observation + guard) / policy inference, medians from the same periods.
3. **Scheduler.** :class:`~pie_deploy.control.loop.RateLoop` on the monotonic clock at ``--rate`` Hz with work of
   varying length, against ``work(); sleep(period)`` on the same work. Period error two ways: each start against
   the ideal grid ``t0 + k * period`` (a sleep-after-work loop drifts by the work time every period), and each
   period's length against the nominal period.

    python benchmarks/bench_controller.py [--periods 1500] [--rate 200] [--seconds 2]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import time
from pathlib import Path

import numpy as np

from hal.base import DepthCamera, JointBus
from hal.clock import MonotonicClock, SimClock
from hal.sim.camera import SimDepthCamera
from hal.sim.robot import SimRobot
from hal.types import DepthFrame, JointCommand, RobotState
from pie_deploy.config.profile import load_profile
from pie_deploy.control.controller import Controller
from pie_deploy.control.inputs.velocity import ConstantCommand
from pie_deploy.control.loop import RateLoop
from pie_deploy.control.modes import Mode
from pie_deploy.policy.runner import PolicyRunner

ROOT = Path(__file__).resolve().parent.parent


class ReplayBus(JointBus):
    """A recorded state with a fresh stamp every period; ``send`` only advances the (simulated) clock."""

    def __init__(self, state: RobotState, period: float) -> None:
        self.clock, self.state, self.period, self.control_dt = SimClock(), state, period, period

    def connect(self) -> None: ...

    def disconnect(self) -> None: ...

    def read_state(self) -> RobotState:
        self.state.stamp = self.state.imu.stamp = self.clock.now()
        return self.state

    def send(self, command: JointCommand) -> None:
        self.clock.advance(self.period)


class ReplayCamera(DepthCamera):
    """A recorded frame re-stamped at 10 Hz of clock time."""

    def __init__(self, frame: DepthFrame, clock: SimClock) -> None:
        self.frame, self.clock, self.index = frame, clock, -1

    def connect(self) -> None: ...

    def disconnect(self) -> None: ...

    def latest(self) -> DepthFrame:
        due = int(self.clock.now() / 0.1 + 1e-9)
        if due != self.index:
            self.index = due
            self.frame = DepthFrame(due * 0.1, self.frame.depth, self.frame.intrinsics, self.frame.depth_scale, due)
        return self.frame


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q) * 1e3)


def run_controller(bus, camera, policy, profile, periods: int) -> list:
    records = []
    ctrl = Controller(bus, camera, policy, profile, bus.clock, ConstantCommand(0.5), skip_stand_up=True)
    ctrl.observers.append(records.append)
    ctrl.run(duration_s=periods * policy.card.control.period_s)
    return [r for r in records if r.mode == Mode.POLICY][10:]  # skip the first periods (warm caches)


def report(label: str, records: list) -> dict[str, float]:
    t = [r.timings for r in records]
    parts = {
        "total": [x.compute_s for x in t],
        "read": [x.read_s for x in t],
        "depth": [x.depth_s for x in t],
        "observation": [x.observation_s for x in t],
        "policy": [x.policy_s for x in t],
        "guard": [x.guard_s for x in t],
        "send": [x.send_s for x in t],
    }
    print(f"{label} ({len(records)} policy periods):")
    for name, values in parts.items():
        print(f"  {name:<12} p50 {pct(values, 50):7.3f} ms   p99 {pct(values, 99):7.3f} ms")
    return {name: float(np.median(v)) for name, v in parts.items()}


def spin(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def scheduler(rate_hz: float, seconds: float) -> None:
    period = 1.0 / rate_hz
    n = int(seconds * rate_hz)
    work = [period * (0.1 + 0.4 * ((k * 37) % 10) / 10) for k in range(n)]  # 10-50 % of the period
    clock = MonotonicClock()

    loop = RateLoop(clock, period)
    starts, deadlines = [], []
    with loop:
        for k in range(n):
            deadlines.append(loop.tick())  # the grid point this period belongs to (overruns skip grid points)
            starts.append(clock.now())
            spin(work[k])
            loop.done()
    fixed = np.asarray(starts)

    naive = []
    for k in range(n):
        naive.append(time.monotonic())
        spin(work[k])
        time.sleep(period)
    naive = np.asarray(naive)

    def errors(t: np.ndarray, grid_points: np.ndarray) -> tuple[float, float]:
        grid = np.abs(t - grid_points)  # each start against its grid point t0 + k * period
        interval = np.abs(np.diff(t) - period)  # each period's length against the nominal one
        return float(np.percentile(grid, 99) * 1e3), float(np.percentile(interval, 99) * 1e3)

    g_fixed, i_fixed = errors(fixed, np.asarray(deadlines))
    g_naive, i_naive = errors(naive, naive[0] + period * np.arange(n))
    print(
        f"scheduler at {rate_hz:g} Hz, {n} periods, work 10-50 % of the period (p99, ms; RateLoop: "
        f"{loop.stats.overruns} overruns, {loop.stats.missed} periods skipped):"
    )
    print(f"  {'':32} {'vs ideal grid':>14} {'period length':>14}")
    print(f"  {'RateLoop (absolute deadlines)':32} {g_fixed:14.3f} {i_fixed:14.3f}")
    print(f"  {'sleep-after-work':32} {g_naive:14.3f} {i_naive:14.3f}")
    print(
        f"  ratio sleep-after-work / RateLoop: grid {g_naive / max(g_fixed, 1e-9):.1f}x, "
        f"period length {i_naive / max(i_fixed, 1e-9):.1f}x"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=1500)
    parser.add_argument("--rate", type=float, default=200.0, help="scheduler test rate (Hz)")
    parser.add_argument("--seconds", type=float, default=2.0, help="scheduler test length per loop (s)")
    args = parser.parse_args()
    with contextlib.suppress(AttributeError, OSError):  # one core (the last: other benchmarks here take the first)
        os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})
    profile = load_profile()
    policy = PolicyRunner.load(ROOT / "policies" / "pie_reference.onnx", threads=1, profile=profile)
    period = policy.card.control.period_s
    d = policy.card.depth

    robot = SimRobot(profile, control_dt=period)
    camera = SimDepthCamera(robot, width=d.source_width, height=d.source_height, rate_hz=d.rate_hz)
    camera.connect()
    state, frame = robot.read_state().copy(), camera.latest()

    bus = ReplayBus(state, period)
    medians = report(
        "controller compute per period, robot side (recorded state and frame, no simulator)",
        run_controller(bus, ReplayCamera(frame, bus.clock), policy, profile, args.periods),
    )
    overhead = medians["observation"] + medians["guard"]
    print(
        f"observation + guard {overhead * 1e3:.3f} ms vs policy inference {medians['policy'] * 1e3:.3f} ms "
        f"(medians): overhead ratio {overhead / medians['policy']:.3f}"
    )
    robot = SimRobot(profile, control_dt=period)
    camera = SimDepthCamera(robot, width=d.source_width, height=d.source_height, rate_hz=d.rate_hz)
    report(
        "same controller on SimRobot + SimDepthCamera (send includes physics, depth ray casting)",
        run_controller(robot, camera, policy, profile, min(args.periods, 500)),
    )
    scheduler(args.rate, args.seconds)


if __name__ == "__main__":
    main()
