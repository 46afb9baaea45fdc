"""Controller speed on one core: compute per control period with the trained PIE policy (``pie_sim.onnx``), the
observation + guard overhead against policy inference, and the scheduler's period error next to a sleep-after-work
loop.

1. **Compute per period** (`pie_deploy.control.bench`, which an installed wheel runs on the robot's computer
   as ``python -m pie_deploy.control.bench``): the real Controller runs ``--periods`` POLICY periods against a
   bus that replays a recorded state and a camera that replays a recorded frame at 10 Hz; what is timed is what
   runs on the robot's computer per period (read, depth stack, observation, policy, guard, send). p50/p99 of the
   total and of each part, and the observation builder alone (the rest of "observation" is the policy step's
   glue). For reference the same controller on SimRobot + SimDepthCamera (physics and ray casting included).
2. **Targets.** observation + guard p50 <= 0.15 ms and <= 0.5 of inference (medians); the period's p99 <= 1.0 ms.
3. **Scheduler.** `RateLoop` on the monotonic clock at ``--rate`` Hz with work of
   varying length, against ``work(); sleep(period)`` on the same work. Period error two ways: each start against
   the ideal grid ``t0 + k * period`` (a sleep-after-work loop drifts by the work time every period), and each
   period's length against the nominal period.

``--clock cpu`` times the parts of 1. by CPU time (see `pie_deploy.control.bench`; for a shared machine).
``--baseline-tree DIR`` also measures 1. with the code in DIR (an older commit unpacked there: ``git archive
3f931ab | tar -x -C DIR``), in a subprocess, alternating with this tree's measurement ``--repeats`` times; each
side's repeat with the lowest observation + guard median is reported. ``--short`` (CI) checks that each part ran
what it names (the POLICY periods, the scheduler's periods) and prints no timing verdict.

    python benchmarks/bench_controller.py [--periods 1500] [--repeats 1] [--baseline-tree DIR] [--rate 200]
        [--seconds 2] [--short]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from hal.clock import MonotonicClock
from hal.sim.camera import SimDepthCamera
from hal.sim.robot import SimRobot
from pie_deploy.config.profile import load_profile
from pie_deploy.control import bench
from pie_deploy.control.loop import RateLoop
from pie_deploy.policy.runner import PolicyRunner

ROOT = Path(__file__).resolve().parent.parent
POLICY = ROOT / "policies" / "pie_sim.onnx"


def report(label: str, records: list) -> None:
    t = [r.timings for r in records]
    print(f"{label} ({len(records)} policy periods):")
    for name in ("compute", "read", "depth", "observation", "policy", "guard", "send", "prefetch"):
        values = np.asarray([getattr(x, f"{name}_s") for x in t]) * 1e3
        print(f"  {name:<12} p50 {np.percentile(values, 50):7.3f} ms   p99 {np.percentile(values, 99):7.3f} ms")


def baseline_measure(tree: Path, periods: int, clock: str) -> dict:
    """`bench.measure` with the code in ``tree`` (this tree's bench module run as a script over it)."""
    out = Path(os.environ.get("TMPDIR", "/tmp")) / f"bench_controller_{os.getpid()}.json"
    env = {**os.environ, "PYTHONPATH": str(tree.resolve())}
    # the tree's own policy file where it has one: the same weights, with a card that tree's code reads
    policy = tree / "policies" / POLICY.name if (tree / "policies" / POLICY.name).exists() else POLICY
    cmd = [sys.executable, bench.__file__, "--policy", str(policy), "--periods", str(periods), "--json", str(out),
           "--clock", clock]  # fmt: skip
    subprocess.run(cmd, env=env, check=True, cwd=tree, stdout=subprocess.DEVNULL)
    data = json.loads(out.read_text())
    out.unlink()
    return data


def overhead(result: dict) -> float:
    ms = result["ms"]
    return ms["observation"]["p50"] + ms["guard"]["p50"]


def spin(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def scheduler(rate_hz: float, seconds: float, quiet: bool = False) -> int:
    """Both loops on the same work; prints the table unless ``quiet``; returns RateLoop's periods."""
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

    if quiet:
        return len(starts)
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
    return len(starts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=1500)
    parser.add_argument("--repeats", type=int, default=1, help="alternating measurements of each tree")
    parser.add_argument("--baseline-tree", type=Path, help="also measure the code in this directory (older commit)")
    parser.add_argument("--rate", type=float, default=200.0, help="scheduler test rate (Hz)")
    parser.add_argument("--seconds", type=float, default=2.0, help="scheduler test length per loop (s)")
    parser.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                        help="time the parts by wall or by CPU time (shared machine: cpu)")  # fmt: skip
    parser.add_argument("--short", action="store_true", help="CI: check the runs only, no timing verdict")
    args = parser.parse_args(argv)
    bench.pin(None)  # one core (the last: other benchmarks here take the first)
    if args.short:
        problems = bench.check(bench.measure(POLICY, 60))
        n = scheduler(args.rate, 0.2, quiet=True)
        if n != round(0.2 * args.rate):
            problems.append(f"scheduler ran {n} periods, not {round(0.2 * args.rate)}")
        print("controller: 50 POLICY periods, no fault; scheduler: 40 periods" if not problems else "")
        for p in problems:
            print(f"FAILED: {p}")
        return 1 if problems else 0
    mine, base = [], []
    for _ in range(max(1, args.repeats)):
        if args.baseline_tree is not None:
            base.append(baseline_measure(args.baseline_tree, args.periods, args.clock))
        mine.append(bench.measure(POLICY, args.periods, clock=args.clock))
    problems = []
    if base:
        best = min(base, key=overhead)
        bench.print_report(f"baseline ({args.baseline_tree}), robot side", best)
        problems += [f"baseline: {p}" for p in bench.check(best)]
    best_mine = min(mine, key=overhead)
    bench.print_report("this tree, robot side (recorded state and frame, no simulator)", best_mine)
    problems += bench.check(best_mine)
    if base:
        print(f"  observation + guard p50: {overhead(best):.3f} ms -> {overhead(best_mine):.3f} ms")
    profile = load_profile()
    policy = PolicyRunner.load(POLICY, threads=1, profile=profile)
    d = policy.card.depth
    robot = SimRobot(profile, control_dt=policy.card.control.period_s)
    camera = SimDepthCamera(robot, width=d.source_width, height=d.source_height, rate_hz=d.rate_hz)
    report("same controller on SimRobot + SimDepthCamera (send includes physics, depth ray casting)",
           _sim_records(robot, camera, policy, profile, min(args.periods, 500)))  # fmt: skip
    scheduler(args.rate, args.seconds)
    for p in problems:
        print(f"FAILED: {p}")
    return 1 if problems else 0


def _sim_records(robot, camera, policy, profile, periods: int) -> list:
    from pie_deploy.control.controller import Controller
    from pie_deploy.control.inputs.velocity import ConstantCommand
    from pie_deploy.control.modes import Mode

    records: list = []
    ctrl = Controller(robot, camera, policy, profile, robot.clock, ConstantCommand(0.5), skip_stand_up=True)
    ctrl.observers.append(records.append)
    ctrl.run(duration_s=periods * policy.card.control.period_s)
    return [r for r in records if r.mode == Mode.POLICY][bench.WARM_PERIODS:]


if __name__ == "__main__":
    sys.exit(main())
