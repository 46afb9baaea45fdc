"""Trial throughput: simulated seconds per wall second on one core, for the whole trial path (physics, depth ray
casting and preprocessing, policy inference, observation, guard, controller, trial bookkeeping).

Three figures measured in the same run, on one core:

* bare physics: SimRobot stepping the Lite3 under a constant PD command (the baseline);
* a blind MLP trial (the untrained reference blind policy) through :func:`pie_deploy.simcheck.trial.run.run_trial`;
* a PIE trial with depth (the untrained reference PIE policy, SimDepthCamera at 10 Hz) the same way.

The untrained policies would fall within a second and end their trials, so each runs at its full inference cost
while the robot is held in the stand pose by PD (its action replaced by zeros after the real network ran, and the
card's gains raised to the stand-up gains): the cost of every step is the real one, and the trial lasts its whole
time limit. Targets: >= 10x real time per core for the blind policy, >= 5x for PIE with depth.

The three are measured in turn ``--repeats`` times and the best of each is reported (other processes on a shared
machine only ever slow a run down), each next to the bare-physics figure of the same run.

    python benchmarks/bench_trials.py [--seconds 10] [--repeats 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import yaml

from hal.sim.robot import SimRobot
from hal.types import JointCommand
from pie_deploy.config.profile import load_profile
from pie_deploy.simcheck.trial.run import run_trial
from pie_deploy.simcheck.trial.spec import Phase, TerrainRef, TrialSpec

REPO = Path(__file__).resolve().parent.parent


class ZeroAction:
    """Runs the real policy every step, then commands zero action (the robot stands by PD)."""

    def __init__(self, runner) -> None:
        self.runner, self.card = runner, runner.card
        self.uses_depth = runner.uses_depth

    def reset(self) -> None:
        self.runner.reset()

    def step(self, proprio, depth=None, depth_changed=True):
        out = self.runner.step(proprio, depth, depth_changed)
        out.action = np.zeros_like(out.action)
        return out


def bare_physics(seconds: float) -> float:
    profile = load_profile()
    robot = SimRobot(profile)
    cmd = JointCommand.hold(profile.stand.pose_array, profile.stand.kp, profile.stand.kd)
    robot.send(cmd)
    t0 = time.perf_counter()
    for _ in range(round(seconds / robot.control_dt)):
        robot.send(cmd)
    return seconds / (time.perf_counter() - t0)


def trial_rate(policy: Path, seconds: float, tmp: Path) -> tuple[float, str]:
    from pie_deploy.policy.runner import PolicyRunner

    card_yaml = tmp / f"{policy.stem}_stand.yaml"
    card_yaml.write_text(yaml.safe_dump({"control": {"kp": 100.0, "kd": 2.5}}))
    runner = ZeroAction(PolicyRunner.load(policy, card_yaml, threads=1))
    spec = TrialSpec(
        suite="bench", name=policy.stem, seed=0, terrain=TerrainRef(), phases=[Phase("stand", (0.0, 0.0, 0.0), seconds)]
    ).with_policy(policy, card_yaml)
    run_trial(replace(spec, phases=[Phase("stand", (0.0, 0.0, 0.0), 0.5)]), runner=runner)  # imports, first calls
    t0 = time.perf_counter()
    result = run_trial(spec, runner=runner)
    wall = time.perf_counter() - t0
    return result.sim_time_s / wall, f"{result.outcome} ({result.reason}), {result.sim_time_s:.1f} s simulated"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per measurement")
    parser.add_argument("--repeats", type=int, default=3, help="measurements of each; the best is reported")
    args = parser.parse_args()
    # One thread does all the work (onnxruntime intra-op 1, MuJoCo single-threaded, OpenCV told so): the figure is
    # per core. The process is not pinned, so it does not queue behind other pinned benchmarks on a shared machine.
    cv2.setNumThreads(1)
    physics = blind = pie = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(max(1, args.repeats)):
            physics = max(physics, bare_physics(args.seconds))
            rate, blind_note = trial_rate(REPO / "policies" / "blind_reference.onnx", args.seconds, Path(tmp))
            blind = max(blind, rate)
            rate, pie_note = trial_rate(REPO / "policies" / "pie_reference.onnx", args.seconds, Path(tmp))
            pie = max(pie, rate)
    print(f"bare physics (baseline):   {physics:7.1f}x real time per core")
    print(
        f"blind MLP trial:           {blind:7.1f}x real time per core ({blind / physics:.2f} of bare physics; "
        f"target >= 10x: {'met' if blind >= 10 else 'NOT met'}) [{blind_note}]"
    )
    print(
        f"PIE trial with depth:      {pie:7.1f}x real time per core ({pie / physics:.2f} of bare physics; "
        f"target >= 5x: {'met' if pie >= 5 else 'NOT met'}) [{pie_note}]"
    )


if __name__ == "__main__":
    main()
