"""The fixed-rate loop keeps an absolute grid of deadlines, skips (and counts) overrun periods, keeps the gc out
of the hot path, and runs on simulated time without sleeping."""

from __future__ import annotations

import gc
import time

import pytest

from hal.clock import MonotonicClock, SimClock
from pie_deploy.control.loop import RateLoop


class ScriptedClock:
    """A clock whose time moves only when the loop sleeps or the test says work took time."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t
        self.sleeps: list[float] = []

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline: float) -> None:
        self.sleeps.append(deadline)
        self.t = max(self.t, deadline)

    def work(self, dt: float) -> None:
        self.t += dt


def test_deadlines_stay_on_the_grid_whatever_the_work_takes():
    clock = ScriptedClock()
    loop = RateLoop(clock, 0.02, manage_gc=False)
    stamps = []
    for k in range(200):
        stamps.append(loop.tick())
        clock.work(0.001 + 0.015 * ((k * 7) % 10) / 10)  # 1..14.5 ms of varying work
        loop.done()
    assert stamps == [pytest.approx(100.0 + k * 0.02, abs=1e-9) for k in range(200)]
    s = loop.stats.summary()
    assert s.periods == 200 and s.overruns == 0 and s.missed == 0
    assert s.period_error_max_s == pytest.approx(0.0, abs=1e-9)
    assert s.rate_hz == pytest.approx(50.0)


def test_a_sleep_after_work_loop_would_drift_but_this_one_does_not():
    clock = ScriptedClock(0.0)
    loop = RateLoop(clock, 0.01, manage_gc=False)
    for _ in range(100):
        loop.tick()
        clock.work(0.004)
        loop.done()
    # 100 periods of 10 ms: the 100th starts at 0.99 s; sleep-after-work would start it at 99 * 14 ms = 1.386 s.
    assert loop.deadline == pytest.approx(0.99)


def test_overrun_skips_missed_deadlines_and_keeps_the_grid():
    clock = ScriptedClock(0.0)
    loop = RateLoop(clock, 0.01, manage_gc=False)
    loop.tick()
    clock.work(0.002)
    loop.done()
    loop.tick()  # deadline 0.01
    clock.work(0.035)  # ends at 0.045: past the deadlines at 0.02, 0.03, 0.04
    loop.done()
    stamp = loop.tick()
    # The latest grid point already passed, started at once: not 0.02 (no burst of stale periods), not 0.045 (the
    # grid does not move), and the two periods in between are counted as missed.
    assert stamp == pytest.approx(0.04)
    assert loop.stats.overruns == 1 and loop.stats.missed == 2
    clock.work(0.001)
    loop.done()
    assert loop.tick() == pytest.approx(0.05)


def test_sim_clock_runs_without_sleeping():
    clock = SimClock()
    loop = RateLoop(clock, 0.02)
    wall = time.perf_counter()
    with loop:
        for _ in range(5000):  # 100 s of simulated time
            loop.tick()
            clock.advance(0.02)  # what SimRobot.send does in lockstep
            loop.done()
    assert time.perf_counter() - wall < 5.0  # 100 s simulated; a sleeping loop would take 100 s
    s = loop.stats.summary()
    assert s.periods == 5000 and s.overruns == 0 and s.missed == 0
    assert clock.now() == pytest.approx(100.0)
    assert s.gc_collections >= 5000 // 500 - 1  # forced collections with no slack


def test_gc_is_disabled_inside_and_restored_after():
    assert gc.isenabled()
    loop = RateLoop(SimClock(), 0.02)
    with loop:
        assert not gc.isenabled()
    assert gc.isenabled()
    with RateLoop(SimClock(), 0.02, manage_gc=False):
        assert gc.isenabled()


def test_gc_is_restored_after_an_exception():
    with pytest.raises(RuntimeError), RateLoop(SimClock(), 0.02):
        raise RuntimeError("boom")
    assert gc.isenabled()


def test_real_clock_collects_in_slack():
    loop = RateLoop(MonotonicClock(), 0.05)  # 50 ms: slack remains even on a loaded machine
    with loop:
        for _ in range(10):
            loop.tick()
            loop.done()  # nearly the whole period is slack
    s = loop.stats.summary()
    assert s.gc_collections == 10
    assert s.periods == 10 and s.period_error_p50_s >= 0.0


REALTIME_PROBE = """
import os
from pie_deploy.control.loop import RateLoop, apply_realtime
from hal.clock import SimClock
cpu = max(os.sched_getaffinity(0))
notes = apply_realtime(priority=10, cpus={cpu})
print(repr(notes))
os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
before = (os.sched_getscheduler(0), os.sched_getaffinity(0))
with RateLoop(SimClock(), 0.02, rt_priority=10, cpus={cpu}) as loop:
    inside = (os.sched_getscheduler(0), os.sched_getaffinity(0))
print(repr((before == (os.sched_getscheduler(0), os.sched_getaffinity(0)), inside, loop.notes)))
"""


def test_realtime_requests_never_raise_say_what_happened_and_are_undone():
    # In a child process: SCHED_FIFO, where permitted, must never leak into the test process.
    import ast
    import os
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", REALTIME_PROBE], capture_output=True, text=True, timeout=60, check=True)
    lines = out.stdout.strip().splitlines()
    notes = ast.literal_eval(lines[0])
    assert len(notes) == 2 and "CPU" in notes[0]
    assert "SCHED_FIFO priority 10" in notes[1] or "not applied" in notes[1]
    restored, inside, loop_notes = ast.literal_eval(lines[1])
    assert restored  # policy and CPU set back as they were after the loop
    if "SCHED_FIFO priority 10" in loop_notes:
        assert inside[0] == os.SCHED_FIFO


def test_bad_period_is_refused():
    with pytest.raises(ValueError):
        RateLoop(SimClock(), 0.0)
