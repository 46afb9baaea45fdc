"""A recording killed mid-trial is recovered up to its last flushed chunk, losing at most about a second; Ctrl-C
closes the bag properly; cutting an MCAP file anywhere leaves a readable prefix."""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from typer.testing import CliRunner

from hal.types import RobotState
from pie_deploy.cli import app
from pie_deploy.errors import UserError
from pie_deploy.recording.bag import find_bags, is_unclosed, open_bag, recover, scan_mcap
from pie_deploy.recording.recorder import Recorder, RecorderConfig, TrialInfo

NAMES = [f"j{i}" for i in range(12)]

#: A child process recording in real time: 1 kHz state (q[0] = index), 50 Hz policy steps, 10 Hz depth input.
#: After each state it writes the stamp it produced into PROGRESS (8 bytes, overwritten in place). With OUTCOME_AT
#: (ms, -1: never) the trial ends there: its outcome goes into the trial info and the recording goes on (the release).
CHILD = textwrap.dedent(
    """
    import os, struct, sys, time
    import numpy as np
    from hal.types import RobotState
    from pie_deploy.recording.recorder import Recorder, RecorderConfig, TrialInfo
    bag, progress, writer, outcome_at = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    fd = os.open(progress, os.O_RDWR | os.O_CREAT)
    rec = Recorder(bag, [f"j{i}" for i in range(12)], RecorderConfig(flush_period_s=0.5, writer=writer))
    try:
        with rec:
            rec.write_trial_info(0.0, TrialInfo(scenario="flat", level=1))
            t0 = time.monotonic()
            state = RobotState()
            i = 0
            print("started", flush=True)
            while True:
                deadline = t0 + i * 0.001
                while time.monotonic() < deadline:
                    time.sleep(0.0002)
                state.stamp = i * 0.001
                state.q[0] = i
                rec.write_state(state)
                if i % 20 == 0:
                    rec.write_policy_step(state.stamp, i // 20, np.zeros(12), {"v_hat": np.zeros(3)})
                if i % 100 == 0:
                    rec.write_depth_input(state.stamp, np.zeros((58, 87), np.float32))
                if i == outcome_at:
                    rec.write_trial_info(state.stamp, TrialInfo(scenario="flat", level=1, outcome="success",
                                                                reason="completed"))
                os.pwrite(fd, struct.pack("<d", state.stamp), 0)
                i += 1
    except KeyboardInterrupt:
        pass
    print("closed", rec.stats.written, flush=True)
    """
)


def _start(
    tmp_path: Path, writer: str = "thread", outcome_at_ms: int = -1
) -> tuple[subprocess.Popen, Path, Path]:
    bag, progress = tmp_path / "bag", tmp_path / "progress"
    progress.write_bytes(b"\0" * 8)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    args = [sys.executable, "-c", CHILD, str(bag), str(progress), writer, str(outcome_at_ms)]
    child = subprocess.Popen(args, stdout=subprocess.PIPE, text=True, env=env)
    assert child.stdout is not None
    assert child.stdout.readline().strip() == "started"
    return child, bag, progress


def _wait_for_data(progress: Path, seconds: float, timeout_s: float = 30.0) -> None:
    end = time.monotonic() + timeout_s
    while struct.unpack("<d", progress.read_bytes())[0] < seconds:
        assert time.monotonic() < end, "the recording child made no progress"
        time.sleep(0.05)


def test_sigkill_mid_trial_loses_at_most_one_second(tmp_path: Path) -> None:
    child, bag, progress = _start(tmp_path)
    try:
        _wait_for_data(progress, 2.8)  # not on a flush boundary
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    produced_s = struct.unpack("<d", progress.read_bytes())[0]
    assert is_unclosed(bag)
    recovered = open_bag(bag)
    assert recovered.recovered and recovered.scan is not None and recovered.scan.truncated
    states = [m for topic, _, m in recovered.messages(["/joint_states"])]
    last_s = recovered.last_stamp_ns() * 1e-9
    loss_s = produced_s - last_s
    print(f"produced up to {produced_s:.3f} s, recovered up to {last_s:.3f} s: lost {loss_s:.3f} s")
    assert -1e-9 <= loss_s <= 1.0  # 0 within the stamps' nanosecond (see the writer-process test below)
    # What comes back is an unbroken prefix of what the loop produced.
    np.testing.assert_array_equal([s.position[0] for s in states], np.arange(len(states)))
    assert len(states) >= 1500
    topics = recovered.topics
    assert topics["/pie/trial_info"].count == 1 and topics["/pie/policy_step"].count >= 75
    # recover() writes a proper bag any tool reads, with the same messages.
    fixed = recover(bag)
    with AnyReader([fixed]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/joint_states"] == len(states)
    assert not open_bag(fixed).recovered
    assert find_bags([tmp_path]) == [fixed]  # the report counts the trial once


def test_sigkill_with_the_writer_process_still_closes_the_bag(tmp_path: Path) -> None:
    """With ``writer="process"`` the writer notices that the loop's process died and closes the bag itself."""
    child, bag, progress = _start(tmp_path, "process")
    try:
        _wait_for_data(progress, 1.3)
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    produced_s = struct.unpack("<d", progress.read_bytes())[0]
    end = time.monotonic() + 30
    while not (bag / "metadata.yaml").exists():
        assert time.monotonic() < end, "the writer process did not close the bag"
        time.sleep(0.05)
    time.sleep(0.2)  # metadata.yaml is written last, by rename
    bag_read = open_bag(bag)
    assert not bag_read.recovered
    states = [m.position[0] for _, _, m in bag_read.messages(["/joint_states"])]
    np.testing.assert_array_equal(states, np.arange(len(states)))
    loss_s = produced_s - bag_read.last_stamp_ns() * 1e-9
    print(f"writer process: produced up to {produced_s:.3f} s, closed bag up to {states[-1] * 1e-3:.3f} s")
    # Only the last batch (<= 20 ms) and what the pipe held; on a loaded 2-core machine the producer can run ahead of
    # the writer by a few batches before the kill, so the bound is the recorder's promise (well under 1 s), not 20 ms.
    # Nothing lost is a loss of 0 within the stamps' nanosecond (seconds as a float minus nanoseconds times 1e-9 came
    # out -2.2e-16 s when the writer had every message).
    assert -1e-9 <= loss_s <= 0.5


def test_ctrl_c_finalises_the_bag(tmp_path: Path) -> None:
    child, bag, progress = _start(tmp_path)
    try:
        _wait_for_data(progress, 0.5)
        child.send_signal(signal.SIGINT)
        out, _ = child.communicate(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == 0 and "closed" in out
    assert (bag / "metadata.yaml").exists() and not is_unclosed(bag)
    written = int(out.split()[-1])
    with AnyReader([bag]) as reader:
        assert sum(c.msgcount for c in reader.connections) == written


def _small_bag(tmp_path: Path, n: int = 3000) -> Path:
    bag = tmp_path / "src"
    state = RobotState()
    with Recorder(bag, NAMES, RecorderConfig(flush_period_s=0.2)) as rec:
        rec.write_trial_info(0.0, TrialInfo(scenario="gap"))
        for i in range(n):
            state.stamp = i * 0.001
            state.q[0] = i
            rec.write_state(state)
    return bag / "src.mcap"


@pytest.mark.parametrize("fraction", [0.0, 0.01, 0.2, 0.5, 0.77, 0.999])
def test_cut_anywhere_gives_a_readable_prefix(tmp_path: Path, fraction: float) -> None:
    src = _small_bag(tmp_path)
    data = src.read_bytes()
    full = scan_mcap(src)
    assert not full.truncated and len([m for m in full.messages if m[0] == 2]) == 3000
    cut_dir = tmp_path / "cut"
    cut_dir.mkdir()
    cut = cut_dir / "cut.mcap"
    cut.write_bytes(data[: max(8, int(len(data) * fraction))])
    header_end = 8 + 9 + int.from_bytes(data[9:17], "little")  # magic, then the header record
    if len(cut.read_bytes()) < header_end:  # killed before the header record was whole: not a bag, one line
        with pytest.raises(UserError, match="no complete header record after the magic"):
            open_bag(cut_dir)
        return
    bag = open_bag(cut_dir)
    assert bag.recovered
    states = [m.position[0] for _, _, m in bag.messages(["/joint_states"])] if "/joint_states" in bag.topics else []
    np.testing.assert_array_equal(states, np.arange(len(states)))
    assert len(states) <= 3000
    if fraction >= 0.5:
        assert len(states) >= 3000 * (fraction - 0.25)  # chunks of 0.2 s: little beyond the cut is lost


def test_flushes_follow_message_time_in_faster_than_real_time_runs(tmp_path: Path) -> None:
    """A simulated trial produces seconds of data in milliseconds: chunks still close every flush period."""
    src = _small_bag(tmp_path, n=3000)  # 3 s of stamps at 0.2 s per chunk
    scan = scan_mcap(src)
    assert scan.chunks >= 14


def test_recover_verb(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    from pie_deploy.cli import run

    src = _small_bag(tmp_path)
    cut_dir = tmp_path / "cut"
    cut_dir.mkdir()
    data = src.read_bytes()
    (cut_dir / "cut.mcap").write_bytes(data[: len(data) // 2])
    monkeypatch.setattr(sys, "argv", ["pie-deploy", "record", "recover", str(cut_dir)])
    try:
        run()
    except SystemExit as exc:
        assert not exc.code
    out = capsys.readouterr().out
    assert f"{cut_dir}-recovered:" in out and "bytes after the last complete chunk dropped" in out
    assert not open_bag(tmp_path / "cut-recovered").recovered
    monkeypatch.setattr(sys, "argv", ["pie-deploy", "record", "recover", str(src.parent)])
    with pytest.raises(SystemExit) as exc:
        run()
    assert exc.value.code == 2 and "nothing to recover" in capsys.readouterr().err


#: Ten evenly spaced moments of a 3 s recording, the first inside its first 100 ms; the trial's outcome is written
#: at OUTCOME_AT_S, between the fifth and the sixth.
KILL_MOMENTS_S = [0.05 + 0.3 * k for k in range(10)]
OUTCOME_AT_S = 1.5


@pytest.mark.parametrize("kill_s", KILL_MOMENTS_S, ids=[f"{t:.2f}s" for t in KILL_MOMENTS_S])
def test_sigkill_at_any_moment_leaves_a_recoverable_bag_that_says_what_ran(tmp_path: Path, kill_s: float) -> None:
    """Each bag recovers with at most 1 s lost, and ``report`` counts the trial exactly when its outcome had been
    written before the kill (a success on flat level 1), and names it as without an outcome otherwise."""
    child, bag, progress = _start(tmp_path, outcome_at_ms=round(OUTCOME_AT_S * 1000))
    try:
        _wait_for_data(progress, kill_s)
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    produced_s = struct.unpack("<d", progress.read_bytes())[0]
    recovered = open_bag(bag)
    topics = recovered.topics
    assert topics["/pie/trial_info"].count >= 1  # on disk before the first state, even when killed at once
    last = recovered.last_stamp_ns()
    last_s = last * 1e-9 if last is not None else 0.0
    assert produced_s - last_s <= 1.0, (produced_s, last_s)
    fixed = recover(bag)
    assert not open_bag(fixed).recovered and find_bags([tmp_path]) == [fixed]
    ended = kill_s > OUTCOME_AT_S
    assert topics["/pie/trial_info"].count == 1 + ended
    result = CliRunner().invoke(app, ["report", str(tmp_path), "--no-html", "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["bags"] == 1 and doc["with_outcome"] == int(ended)
    assert doc["success"] == ({"flat": {"1": {"successes": 1, "trials": 1, "rate": 1.0}}} if ended else {})
    assert doc["unknown_outcome"] == ([] if ended else [str(fixed)])
    assert f"1 bag(s), {int(ended)} with an outcome" in result.stderr
