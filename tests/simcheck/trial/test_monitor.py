"""The termination rules and phase progress (no simulator), and error statistics."""

from __future__ import annotations

import math

import pytest

from pie_deploy.simcheck.trial.monitor import TrialMonitor
from pie_deploy.simcheck.trial.results import ErrorStats
from pie_deploy.simcheck.trial.spec import Phase, Termination, TerrainRef, TrialSpec
from tests.support.trials import make_spec as _spec


def _run_monitor(spec: TrialSpec, xs, dt=0.02, rpy=(0.0, 0.0, 0.0), height=0.3, collision_at=None, **kw):
    mon = TrialMonitor(spec, **kw)
    mon.start(0.0, xs(0.0))
    t = 0.0
    while not mon.done and t < 100:
        t = round(t + dt, 9)
        mon.update(t, xs(t), rpy, height, collision_at is not None and t >= collision_at)
    return mon, t


def test_stand_then_walk_completes():
    spec = _spec()
    mon, t = _run_monitor(spec, lambda t: max(0.0, t - 1.0) * 0.5)
    assert mon.reason == "completed"
    assert [p.success for p in mon.phase_results] == [True, True]
    assert mon.phase_results[1].distance_m >= 1.0
    assert t == pytest.approx(3.0, abs=0.03)


def test_standing_still_while_commanded_forward_is_stuck():
    mon, t = _run_monitor(_spec(), lambda t: 0.0)
    assert mon.reason == "stuck"
    assert [p.success for p in mon.phase_results] == [True, False]
    assert t == pytest.approx(1.0 + Termination().stuck_window_s, abs=0.03)


def test_slow_progress_times_out():
    spec = _spec(termination=Termination(stuck_distance_m=0.01))
    mon, t = _run_monitor(spec, lambda t: max(0.0, t - 1.0) * 0.1)
    assert mon.reason == "timeout" and t == pytest.approx(5.0, abs=0.03)


@pytest.mark.parametrize(
    ("kw", "reason"),
    [
        ({"rpy": (math.radians(70), 0.0, 0.0)}, "fall_attitude"),
        ({"rpy": (0.0, math.radians(-61), 0.0)}, "fall_attitude"),
        ({"height": 0.05}, "fall_height"),
        ({"collision_at": 0.5}, "body_collision"),
    ],
)
def test_falls_and_collisions_end_the_trial(kw, reason):
    mon, _ = _run_monitor(_spec(), lambda t: 0.0, **kw)
    assert mon.reason == reason
    assert mon.phase_results[-1].success is False


def test_column_terminated_level():
    spec = _spec(
        terrain=TerrainRef(kind="gap", column=True),
        phases=[Phase("column", (0.8, 0, 0), 30.0, goal="finish")],
    )
    starts = [2.0 * i for i in range(10)]
    mon, _ = _run_monitor(spec, lambda t: 0.8 * t, collision_at=9.0, level_starts=starts, finish_x=20.0)
    assert mon.reason == "body_collision" and mon.terminated_level() == 4  # x = 7.2 m: fourth level
    mon, _ = _run_monitor(spec, lambda t: 0.8 * t, level_starts=starts, finish_x=20.0)
    assert mon.reason == "completed" and mon.terminated_level() == 10


def test_error_stats_pool_and_merge():
    a, b = ErrorStats(), ErrorStats()
    a.add([1.0, -1.0])
    b.add([3.0, float("nan")])
    m = a.merge(b)
    assert m.n == 3 and m.bias == pytest.approx(1.0) and m.rmse == pytest.approx(math.sqrt(11 / 3))
    assert math.isnan(ErrorStats().rmse)


def test_contacts_count_once_per_touch_by_link_and_only_terminating_links_end_a_trial():
    from pie_deploy.simcheck.trial.monitor import ContactCounter, contact_link

    assert [contact_link(b) for b in ("TORSO", "FL_HIP", "HR_THIGH", "FR_SHANK")] == ["base", "hip", "thigh", "shank"]
    assert [contact_link(b) for b in ("FL_calf", "HR_thigh_link", "head")] == ["shank", "thigh", "base"]
    counter = ContactCounter(("base",))
    touches = [(), ("FL_SHANK",), ("FL_SHANK",), ("FL_SHANK", "FR_THIGH"), (), ("FL_SHANK",)]
    assert [counter.update(t) for t in touches] == [False] * 6
    assert counter.update(("TORSO", "FL_SHANK")) is True
    m = counter.metrics(2.0)
    assert (m["contacts_shank"], m["contacts_thigh"], m["contacts_base"], m["contacts_hip"]) == (2.0, 1.0, 1.0, 0.0)
    assert m["contacts_shank_per_m"] == 1.0 and math.isnan(counter.metrics(0.05)["contacts_shank_per_m"])


def test_termination_names_its_links():
    from pie_deploy.config.schema import build
    from pie_deploy.errors import ConfigError
    from pie_deploy.simcheck.suites import TrialGroup

    assert Termination().terminate_on == ("base",)
    with pytest.raises(ConfigError, match="terminate_on"):
        build(TrialGroup, {"name": "g", "phases": [], "termination": {"terminate_on": ["knee"]}}, "suite.yaml")


def test_the_fall_threshold_is_the_guards_cutoff_and_a_guard_attitude_fault_is_a_fall():
    from pie_deploy.config.profile import load_profile

    safety = load_profile().safety
    mon = TrialMonitor(_spec())
    assert (mon.max_roll_deg, mon.max_pitch_deg) == (safety.max_roll_deg, safety.max_pitch_deg)
    mon.start(0.0, 0.0)
    just_inside = (math.radians(safety.max_roll_deg - 1), 0.0, 0.0)
    assert not mon.update(0.02, 0.0, just_inside, 0.3)
    assert mon.update(0.04, 0.0, just_inside, 0.3, False, "safety: roll 31 deg beyond 30", "attitude")
    assert mon.reason == "fall_attitude"
    other = TrialMonitor(_spec())
    other.start(0.0, 0.0)
    assert other.update(0.02, 0.0, (0.0, 0.0, 0.0), 0.3, False, "safety: state is 60 ms old", "stale_state")
    assert other.reason == "safety"


def test_a_base_beyond_the_tracks_width_ends_the_trial_off_track_and_a_fall_comes_first():
    spec = _spec()
    mon = TrialMonitor(spec)
    mon.start(0.0, 0.0)
    assert not mon.update(0.02, 0.0, (0.0, 0.0, 0.0), 0.3, off_track=False)
    assert mon.update(0.04, 0.01, (0.0, 0.0, 0.0), 0.3, off_track=True)
    assert mon.reason == "off_track" and mon.phase_results[-1].success is False
    fallen = TrialMonitor(spec)
    fallen.start(0.0, 0.0)
    assert fallen.update(0.02, 0.0, (0.0, 0.0, 0.0), 0.05, off_track=True)
    assert fallen.reason == "fall_height"
