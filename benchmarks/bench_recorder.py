"""Recorder cost on the control loop and write throughput, measured against baselines in the same run.

1. Loop cost: a 50 Hz loop on the wall clock (absolute deadlines, as on the robot) doing a representative period
   (the blind reference policy through onnxruntime plus observation-sized numpy work), in alternating blocks
   without and with recording (so the machine's load hits both alike); the recorder is fed a full robot's rate:
   20 states per period (1 kHz), one policy step, joint command, velocity command,
   loop timing and ground truth per period, and every 5th period an 848x480 z16 depth frame and the network input.
   Prints compute time per period and wake-up error (p50/p99) for both, and their ratio.
2. Throughput: seconds of recorded data written per second of wall time (headroom) for 1 kHz state, 50 Hz policy
   steps, 10 Hz 848x480 depth, and all of them together, each pushed as fast as the writer drains.

Run: ``python benchmarks/bench_recorder.py [--seconds 6] [--short]``.

``--short`` (CI) runs the loop for 1 s per case with each writer and every throughput stream for 0.5 s of data,
and checks that they ran what they name: the loop's periods (half of them recording), and every message fed is
in the bag read back (per topic, against the ``write_*`` calls; in all, against what the writer counted), none
dropped. It prints no timing; exit 1 and a FAILED line when a check fails.
"""

from __future__ import annotations

import argparse
import resource
import shutil
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from hal.clock import MonotonicClock
from hal.types import CameraIntrinsics, DepthFrame, JointCommand, RobotState
from pie_deploy.recording.recorder import GroundTruthSample, Recorder, RecorderConfig

ROOT = Path(__file__).resolve().parent.parent
NAMES = [f"{leg}_{j}" for leg in ("FL", "FR", "HL", "HR") for j in ("HipX", "HipY", "Knee")]
INTR = CameraIntrinsics(848, 480, 420.0, 420.0, 424.0, 240.0)


class Timings:
    compute_s = 0.001
    period_error_s = 0.0


def _workload():
    """One period of controller work: the blind reference policy plus observation-sized numpy."""
    from pie_deploy.config.profile import load_profile
    from pie_deploy.policy.runner import PolicyRunner

    runner = PolicyRunner.load(ROOT / "policies" / "blind_reference.onnx", profile=load_profile())
    obs = np.zeros(runner.card.proprio_input_shape, dtype=np.float32)
    rng = np.random.default_rng(0)

    def work() -> np.ndarray:
        obs[...] = rng.standard_normal(obs.shape).astype(np.float32) * 0.1
        return runner.step(obs).action

    return work


def _feed(rec: Recorder, i: int, t: float, state: RobotState, action: np.ndarray, depth: np.ndarray) -> None:
    for k in range(20):
        state.stamp = t + k * 0.001
        rec.write_state(state)
    rec.write_policy_step(
        t, i, action, {"v_hat": action[:3], "foot_clearance": action[:4], "height_map": np.zeros(187)}
    )
    rec.write_command(JointCommand.hold(action.astype(np.float64), 30.0, 1.0, stamp=t))
    rec.write_cmd_vel(t, 0.5, 0.0, 0.0)
    rec.write_loop_timing(t, Timings)
    rec.write_ground_truth(
        t,
        GroundTruthSample(
            np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(4), np.zeros(187)
        ),
    )
    if i % 5 == 0:
        rec.write_depth(DepthFrame(t, depth, INTR, index=i // 5))
        rec.write_depth_input(t, np.zeros((1, 2, 58, 87), np.float32))
    rec.end_period()  # as Recorder.observe does at the end of each period


def loop(seconds: float, rec: Recorder, work, block: int = 25, settle: int = 10) -> dict[str, np.ndarray]:
    """A 50 Hz loop for ``2 * seconds`` alternating blocks of ``block`` periods without and with recording (the
    recorder stays open), so that the machine's load hits both alike. The first ``settle`` periods of each block
    without recording are left out (the writer may still drain the previous block). Returns compute and wake-up
    error (s) per period for "baseline" and "recording", and the loop thread's context switches during the compute
    of each period: ``*_waits`` (voluntary: it blocked, e.g. on the GIL) and ``*_preempted`` (involuntary: the
    operating system gave its core to another thread)."""
    clock = MonotonicClock()
    n = int(seconds * 50) * 2
    compute, late, on = np.zeros(n), np.zeros(n), np.zeros(n, dtype=bool)
    waits, preempted = np.zeros(n), np.zeros(n)
    keep = np.ones(n, dtype=bool)
    state = RobotState()
    depth = np.random.default_rng(1).integers(300, 4000, (480, 848)).astype(np.uint16)
    t0 = clock.now() + 0.05
    for i in range(n):
        recording = (i // block) % 2 == 1
        on[i] = recording
        keep[i] = recording or i % block >= settle
        deadline = t0 + i * 0.02
        clock.sleep_until(deadline)
        r0 = resource.getrusage(resource.RUSAGE_THREAD)
        start = time.perf_counter()
        late[i] = clock.now() - deadline
        action = work()
        if recording:
            _feed(rec, i, deadline - t0, state, action, depth)
        compute[i] = time.perf_counter() - start
        r1 = resource.getrusage(resource.RUSAGE_THREAD)
        waits[i], preempted[i] = r1.ru_nvcsw - r0.ru_nvcsw, r1.ru_nivcsw - r0.ru_nivcsw
    base, with_rec = keep & ~on, keep & on
    out = {}
    for name, mask in (("baseline", base), ("recording", with_rec)):
        for key, values in (("compute", compute), ("late", late), ("waits", waits), ("preempted", preempted)):
            out[f"{name}_{key}"] = values[mask]
    return out


def push(rec: Recorder, kind: str, seconds: float) -> float:
    """Wall s for ``seconds`` of one stream kind pushed flat out into ``rec`` (opened and closed here; the writer's
    start-up is not counted)."""
    state = RobotState()
    action = np.zeros(12, np.float32)
    depth = np.random.default_rng(2).integers(300, 4000, (480, 848)).astype(np.uint16)
    rec.open()
    start = time.perf_counter()
    try:
        for i in range(int(seconds * 50)):
            t = i * 0.02
            if kind in ("state", "all"):
                for k in range(20):
                    state.stamp = t + k * 0.001
                    rec.write_state(state)
            if kind in ("policy", "all"):
                rec.write_policy_step(t, i, action, {"v_hat": action[:3], "foot_clearance": action[:4]})
                rec.write_command(JointCommand(stamp=t))
                rec.write_cmd_vel(t, 0.5, 0.0, 0.0)
            if kind in ("depth", "all") and i % 5 == 0:
                rec.write_depth(DepthFrame(t, depth, INTR, index=i // 5))
                rec.write_depth_input(t, np.zeros((58, 87), np.float32))
    finally:
        rec.close()
    return time.perf_counter() - start


def _push_recorder(path: Path, writer: str) -> Recorder:
    return Recorder(path, NAMES, RecorderConfig(queue_size=10**6, writer=writer))


def throughput(kind: str, seconds: float, tmp: Path, writer: str = "thread") -> tuple[float, float, float]:
    """(data seconds per wall second, MB/s written, dropped fraction) for one stream kind pushed flat out."""
    rec = _push_recorder(tmp / f"tp-{kind}-{writer}", writer)
    wall = push(rec, kind, seconds)
    total = rec.stats.queued + rec.stats.dropped
    return seconds / wall, rec.stats.bytes / wall / 1e6, rec.stats.dropped / max(1, total)


# ---- the short mode (CI): what ran, never a timing -------------------------------------------------------------

#: The topic each ``write_*`` call puts exactly one message on (the one-to-one ones; see `Recorder`).
ONE_MESSAGE = {
    "write_state": "/joint_states",
    "write_policy_step": "/pie/policy_step",
    "write_command": "/pie/joint_command",
    "write_cmd_vel": "/cmd_vel",
    "write_loop_timing": "/pie/loop_timing",
    "write_depth": "/camera/depth/image_raw",
    "write_depth_input": "/pie/depth_input",
}
SHORT_S = 1.0  #: the short mode's loop seconds per case
#: The throughput measurements: (stream kind, writer).
THROUGHPUT = (("state", "thread"), ("policy", "thread"), ("depth", "thread"), ("all", "thread"), ("all", "process"))


def count_writes(rec: Recorder) -> Counter:
    """Calls of each of ``rec``'s ``write_*`` methods in `ONE_MESSAGE` and of ``end_period`` from now on (the
    methods wrapped on this instance: the short mode only, never timed)."""
    calls: Counter = Counter()
    for name in (*ONE_MESSAGE, "end_period"):
        method = getattr(rec, name)

        def counted(*args, _method=method, _name=name, **kwargs):
            calls[_name] += 1
            return _method(*args, **kwargs)

        setattr(rec, name, counted)
    return calls


def delivery_problems(what: str, calls: Counter, got: Mapping[str, int], stats) -> list[str]:
    """Where ``got`` (messages per topic that arrived) misses what ``calls`` fed, or its total what the writer
    counted (``stats.written``); a drop is a problem too."""
    problems = [f"{what}: {topic} {got.get(topic, 0)} messages, {calls[name]} written"
                for name, topic in ONE_MESSAGE.items() if got.get(topic, 0) != calls[name]]  # fmt: skip
    if sum(got.values()) != stats.written:
        problems.append(f"{what}: {sum(got.values())} messages arrived, the writer counted {stats.written}")
    if stats.dropped:
        problems.append(f"{what}: {stats.dropped} items dropped")
    return problems


def loop_problems(what: str, r: Mapping[str, np.ndarray], calls: Counter, seconds: float = SHORT_S) -> list[str]:
    """Where `loop` did not run its periods: ``seconds * 50`` each without and with recording, the first 10 of
    each baseline block of 25 left out, and one ``end_period`` per recording period."""
    half = int(seconds * 50)
    kept = half - 10 * -(-half // 25)
    problems = []
    if len(r["recording_compute"]) != half or calls["end_period"] != half:
        problems.append(f"{what}: {len(r['recording_compute'])} recording periods ({calls['end_period']} ended), "
                        f"expected {half}")  # fmt: skip
    if len(r["baseline_compute"]) != kept:
        problems.append(f"{what}: {len(r['baseline_compute'])} baseline periods kept, expected {kept}")
    return problems


def bag_counts(path: Path) -> dict[str, int]:
    from pie_deploy.recording.bag import open_bag

    return {topic: info.count for topic, info in open_bag(path).topics.items() if info.count}


def short_check(tmp: Path) -> int:
    work = _workload()
    problems, lines = [], []
    for writer in ("thread", "process"):
        rec = Recorder(tmp / f"loop-{writer}", NAMES, RecorderConfig(writer=writer))
        calls = count_writes(rec)
        with rec:
            r = loop(SHORT_S, rec, work)
        what = f"loop, {writer} writer"
        found = loop_problems(what, r, calls) + delivery_problems(what, calls, bag_counts(rec.path), rec.stats)
        problems += found
        lines.append(f"{what}: {len(r['baseline_compute'])} baseline / {len(r['recording_compute'])} recording "
                     f"periods, {rec.stats.written} messages in the bag, {calls['write_depth']} depth frames")
    for kind, writer in THROUGHPUT:
        rec = _push_recorder(tmp / f"tp-{kind}-{writer}", writer)
        calls = count_writes(rec)
        push(rec, kind, 0.5)
        problems += delivery_problems(f"throughput {kind}, {writer} writer", calls, bag_counts(rec.path), rec.stats)
    lines.append(f"throughput: {', '.join(f'{k} ({w} writer)' for k, w in THROUGHPUT)} 0.5 s each, all in the bag")
    if problems:
        for p in problems:
            print(f"FAILED: {p}")
        return 1
    print("short: " + "; ".join(lines) + ": ok")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=6.0, help="loop seconds per case")
    ap.add_argument("--short", action="store_true", help="CI: 1 s per case, checks what ran (no timing)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-recorder-"))
    try:
        if args.short:
            return short_check(tmp)
        work = _workload()
        for _ in range(50):
            work()
        p = lambda a, q: float(np.percentile(a, q)) * 1e3  # noqa: E731
        for writer in ("thread", "process"):
            rec = Recorder(tmp / f"loop-{writer}", NAMES, RecorderConfig(writer=writer))
            with rec:
                r = loop(args.seconds, rec, work)
            base_c, base_l = r["baseline_compute"], r["baseline_late"]
            rec_c, rec_l = r["recording_compute"], r["recording_late"]
            print(
                f"loop cost, {writer} writer, 50 Hz on the wall clock, interleaved blocks: {len(base_c)} baseline / "
                f"{len(rec_c)} recording periods (ms)"
            )
            print(f"  compute per period  baseline p50 {p(base_c, 50):.3f}  p99 {p(base_c, 99):.3f}")
            print(f"                      recording p50 {p(rec_c, 50):.3f}  p99 {p(rec_c, 99):.3f}")
            r50, r99 = p(rec_c, 50) / p(base_c, 50), p(rec_c, 99) / p(base_c, 99)
            print(f"                      ratio     p50 {r50:.2f}x p99 {r99:.2f}x")
            for label, a in (("  wake-up error       baseline", base_l), ("                      recording", rec_l)):
                print(f"{label} p50 {p(a, 50):.3f}  p99 {p(a, 99):.3f}  max {p(a, 100):.3f}")
            s = rec.stats
            print(f"  recorder: {s.written} messages, {s.bytes / 1e6:.1f} MB, dropped {s.dropped}, "
                  f"max queue {s.max_queue}, flushes {s.flushes}")  # fmt: skip
        print("throughput: data seconds written per wall second (headroom; 1.0 = just real time)")
        for kind in ("state", "policy", "depth", "all"):
            headroom, mbps, dropped = throughput(kind, 5.0, tmp)
            print(f"  {kind:<7} {headroom:6.1f}x real time  {mbps:6.1f} MB/s  dropped {dropped:.1%}")
        headroom, mbps, dropped = throughput("all", 5.0, tmp, writer="process")
        print(f"  all, process writer {headroom:6.1f}x real time  {mbps:6.1f} MB/s  dropped {dropped:.1%}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
