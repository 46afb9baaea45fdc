"""Trial specs, ids, randomisation draws, suites and the termination rules (no simulator needed here)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from hal.sim.camera import CameraErrors
from hal.sim.randomisation import RandomisationRanges, draw
from pie_deploy.config.randomisation import randomisation_from_dict
from pie_deploy.errors import ConfigError, UserError
from pie_deploy.simcheck.suites import available_suites, expand, load_suite, with_overrides
from pie_deploy.simcheck.trials import (
    ErrorStats,
    Phase,
    Termination,
    TerrainRef,
    TrialMonitor,
    TrialSpec,
    spec_from_id,
    trial_id,
)
from tests.support.policies import make_constant_policy


def _spec(**changes) -> TrialSpec:
    base = TrialSpec(
        suite="t",
        name="x",
        seed=3,
        terrain=TerrainRef(),
        phases=[
            Phase("stand", (0.0, 0.0, 0.0), 1.0),
            Phase("walk", (0.5, 0.0, 0.0), 4.0, goal="distance", distance_m=1.0),
        ],
        randomisation=draw(3),
    )
    return replace(base, **changes)


# ---- randomisation ---------------------------------------------------------------------------------------------


def test_draw_is_deterministic_and_inside_table_ii():
    ranges = RandomisationRanges()
    draws = [draw(seed) for seed in range(200)]
    assert draws[:5] == [draw(seed) for seed in range(5)]
    assert len({d.friction for d in draws}) == 200  # different seeds, different draws
    for d in draws:
        assert -1.0 <= d.payload_kg <= 2.0
        assert 0.9 <= d.kp_factor <= 1.1 and 0.9 <= d.kd_factor <= 1.1 and 0.9 <= d.motor_strength <= 1.1
        assert all(-0.05 <= c <= 0.05 for c in d.com_shift_m)
        assert 0.2 <= d.friction <= 1.2
        assert 0.5 <= d.initial_joint_factor <= 1.5
        assert 0.0 <= d.system_delay_s <= 0.015
        assert all(-0.01 <= c <= 0.01 for c in d.camera_position_offset_m)
        assert -1.0 <= d.camera_pitch_offset_deg <= 1.0
        assert 86.0 <= d.camera_hfov_deg <= 88.0
    # The draws cover the ranges (not stuck at one end).
    delays = [d.system_delay_s for d in draws]
    assert min(delays) < 0.002 and max(delays) > 0.013
    assert ranges.friction == (0.2, 1.2)


def test_no_randomisation_is_nominal():
    d = draw(7, RandomisationRanges.none())
    assert d == randomisation_from_dict({})
    half = RandomisationRanges().scaled(0.5)
    assert half.friction == pytest.approx((0.6, 1.1)) and half.system_delay_s == pytest.approx((0.0, 0.0075))


def test_bad_ranges_name_the_field():
    from pie_deploy.config.randomisation import ranges_from_dict

    with pytest.raises(ConfigError, match="friction"):
        ranges_from_dict({"friction": [1.2, 0.2]}, "suite.yaml")


# ---- trial ids -------------------------------------------------------------------------------------------------


def test_trial_id_round_trips_the_whole_spec():
    spec = _spec(camera_errors=CameraErrors(depth_noise_std=0.1), labels={"terrain": "flat", "level": 3})
    token = trial_id(spec)
    assert token.startswith("t.x.s3.t1")
    assert all(c.isalnum() or c in "._-" for c in token)  # shell-safe
    assert spec_from_id(token) == spec
    # Different trials, different ids.
    assert trial_id(replace(spec, seed=4)) != token
    assert trial_id(replace(spec, randomisation=draw(4))) != token


def test_trial_id_leaves_paths_out_but_keeps_the_policy_hash(tmp_path):
    policy = tmp_path / "p.onnx"
    policy.write_bytes(b"abc")
    spec = _spec().with_policy(policy)
    decoded = spec_from_id(trial_id(spec))
    assert decoded.policy == "" and decoded.policy_sha256 == spec.policy_sha256 != ""


@pytest.mark.parametrize("token", ["nonsense", "a.b.s1.t1!!!!", "a.b.s1.x9abc"])
def test_damaged_ids_are_user_errors(token):
    with pytest.raises(UserError):
        spec_from_id(token)


# ---- suites ----------------------------------------------------------------------------------------------------


def test_shipped_suites_load_and_expand():
    assert {"smoke", "paper-table3", "levels", "camera-errors"} <= set(available_suites())
    smoke = expand(load_suite("smoke"))
    assert len(smoke) == 1
    (s,) = smoke
    assert [p.name for p in s.phases] == ["stand", "walk"]
    assert s.phases[0].duration_s == 5.0 and s.phases[0].command == (0.0, 0.0, 0.0)
    assert s.phases[1].command[0] == 0.5 and s.phases[1].distance_m == 3.0
    table3 = load_suite("paper-table3")
    specs = expand(with_overrides(table3, robots=3, variants=2))
    assert len(specs) == 3 * 2 * 3  # terrains x columns x robots
    assert all(s.terrain.column for s in specs)
    assert {s.terrain.kind for s in specs} == {"gap", "stairs", "step"}
    levels = expand(load_suite("levels"))
    assert {(s.terrain.kind, s.terrain.level) for s in levels} == {
        (k, lv) for k in ("step", "gap", "stairs", "hurdle", "ramp") for lv in range(1, 11)
    }
    cam = expand(with_overrides(load_suite("camera-errors"), robots=1))
    assert {s.labels["camera_error"] for s in cam} == {
        "displacement_x",
        "position_noise",
        "pitch_noise_deg",
        "depth_noise_std",
        "salt_pepper_prob",
    }
    assert all(s.terrain.level == 10 for s in cam)
    # One error kind at a time.
    assert all(sum(1 for v in vars(s.camera_errors).values() if v) <= 1 for s in cam)


def test_expansion_is_a_pure_function_of_the_suite():
    suite = with_overrides(load_suite("paper-table3"), robots=2, variants=1)
    a, b = expand(suite), expand(suite)
    assert a == b
    assert len({s.seed for s in a}) == len(a)
    assert len({s.randomisation.friction for s in a}) == len(a)
    assert expand(with_overrides(suite, seed=1))[0].seed != a[0].seed


def test_bad_suite_file_names_the_field(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("name: bad\ngroups:\n  - name: g\n    terrains: [lava]\n    phases: []\n")
    with pytest.raises(ConfigError, match=r"groups\[0\].terrains"):
        load_suite(path)
    with pytest.raises(UserError, match="unknown suite"):
        load_suite("no-such-suite")


# ---- termination rules -----------------------------------------------------------------------------------------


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


# ---- closed loop: the real controller on the simulated robot ---------------------------------------------------

REPO = __import__("pathlib").Path(__file__).resolve().parents[2]
BLIND = REPO / "policies" / "blind_reference.onnx"
PIE = REPO / "policies" / "pie_reference.onnx"


@pytest.fixture(scope="module")
def zero_policy(tmp_path_factory):
    return make_constant_policy(tmp_path_factory.mktemp("zero"))


def _smoke(policy, card=None) -> TrialSpec:
    (spec,) = expand(load_suite("smoke"))
    return spec.with_policy(policy, card)


def _short(spec: TrialSpec, seconds: float = 2.0) -> TrialSpec:
    phases = [replace(p, duration_s=min(p.duration_s, seconds)) for p in spec.phases]
    return replace(spec, phases=phases)


def test_zero_action_policy_stands_but_does_not_walk(zero_policy):
    from pie_deploy.simcheck.trials import run_trial

    result = run_trial(_smoke(*zero_policy))
    stand, walk = result.phases
    assert stand.name == "stand" and stand.success and stand.duration_s == pytest.approx(5.0, abs=0.03)
    assert walk.name == "walk" and not walk.success and walk.reason == "stuck"
    assert result.outcome == "fail" and result.reason == "stuck" and result.phase == "walk"
    assert abs(result.metrics["distance_m"]) < 0.1
    assert result.metrics["min_base_height_m"] > 0.25  # held up by PD the whole time
    assert result.metrics["vx_rmse"] == pytest.approx(0.5, abs=0.05)  # commanded 0.5 m/s, stood still
    assert result.trajectory["t"][0] == pytest.approx(0.0, abs=0.03)
    assert len(result.trajectory["x"]) == pytest.approx(result.sim_time_s / 0.1, abs=2)


@pytest.mark.parametrize("policy", [BLIND, PIE], ids=["blind", "pie"])
def test_untrained_reference_fails_deterministically_with_the_reason(policy):
    from pie_deploy.simcheck.trials import run_trial

    spec = _smoke(policy)
    first, again = run_trial(spec), run_trial(spec)
    assert first.outcome == "fail"
    assert first.reason in ("body_collision", "fall_attitude", "fall_height")
    assert first.phase == "stand" and first.sim_time_s < 5.0  # it never stands
    assert first.comparable() == again.comparable()
    if policy == PIE:  # the estimator is measured against the simulator's truth
        assert set(first.estimates) == {"v_hat", "foot_clearance", "height_map"}
        for stats in first.estimates.values():
            assert stats.n > 0 and math.isfinite(stats.rmse) and stats.rmse >= abs(stats.bias)


def test_replaying_a_trial_id_reproduces_outcome_and_trajectory():
    from pie_deploy.simcheck.trials import run_trial

    specs = expand(with_overrides(load_suite("levels"), robots=1))
    spec = next(s for s in specs if s.terrain.kind == "stairs" and s.terrain.level == 3).with_policy(PIE)
    original = run_trial(spec)
    replayed = run_trial(spec_from_id(original.trial_id).with_policy(PIE))
    assert replayed.comparable() == original.comparable()
    assert replayed.trajectory == original.trajectory and len(original.trajectory["x"]) > 3


def test_a_policy_that_tips_the_robot_over_ends_by_attitude_through_the_guard(tmp_path):
    from pie_deploy.simcheck.trials import run_trial
    action = [0.0, 0.0, 4.0, 0.0, 0.0, -3.0] * 2  # left knees fold, right knees stretch: it rolls over
    result = run_trial(_smoke(*make_constant_policy(tmp_path, action, name="tip")))
    assert result.reason == "fall_attitude" and result.phase == "stand"
    assert "roll" in result.detail and result.metrics["max_roll_deg"] > 30.0


def test_one_and_two_workers_give_identical_results(zero_policy):
    from pie_deploy.simcheck.check import run_trials

    table3 = with_overrides(load_suite("paper-table3"), robots=1, variants=1)
    specs = [s.with_policy(BLIND) for s in expand(table3)]  # three columns, each ends within about a second
    specs.append(_short(_smoke(*zero_policy), 1.0))
    one = run_trials(specs, workers=1)
    two = run_trials(specs, workers=2)
    assert [r.comparable() for r in one] == [r.comparable() for r in two]
    assert [r.spec.name for r in two] == [s.name for s in specs]
    assert all(r.terminated_level == 1 for r in one[:3])  # falls in the first level of each column
    assert one[3].phases[0].success


def test_true_height_map_follows_the_base_pose():
    from hal.sim.robot import SimRobot, Spawn
    from pie_deploy.config.profile import load_profile
    from pie_deploy.policy.card import card_from_dict, pie_reference_card_dict
    from pie_deploy.simcheck.trials import _TrialObserver, build_terrain

    card = card_from_dict(pie_reference_card_dict())
    ref = TerrainRef(kind="step", level=10)
    track = build_terrain(ref)  # a 0.75 m block from x = 1.5 to 2.5
    assert track.level_starts == [0.0] and track.finish_x == pytest.approx(1.5 + 1.0 + 1.0)
    hm = card.height_map
    px = hm.points()[:, 0]
    # Facing +x at x = 1.05 the block lies ahead (px >= 0.5); facing -x it lies behind (px <= -0.5).
    for yaw, on_step in ((0.0, px > 0.45), (math.pi, px < -0.45)):
        robot = SimRobot(load_profile(), track.terrain, spawn=Spawn("standing", x=1.05, yaw=yaw))
        truth = robot.ground_truth()
        values = _TrialObserver(_spec(terrain=ref), card, robot, track).true_height_map(truth)
        expected = np.clip(truth.base_pos[2] - hm.offset - np.where(on_step, 0.75, 0.0), -hm.clip, hm.clip)
        np.testing.assert_allclose(values, expected, atol=1e-9)
        assert on_step.sum() == 4 * 11


def test_record_writes_a_bag_per_trial_with_its_outcome(zero_policy, tmp_path):
    import json

    from pie_deploy.recording.bag import open_bag
    from pie_deploy.simcheck.trials import run_trial

    spec = replace(_short(_smoke(*zero_policy), 1.0), phases=[Phase("stand", (0.0, 0.0, 0.0), 1.0)])
    result = run_trial(spec, record_dir=tmp_path)
    bag = open_bag(tmp_path / spec.name)
    info = json.loads(bag.custom_data["pie_deploy.trial_info"])
    assert info["outcome"] == "success" and info["reason"] == "completed"
    assert info["extra"]["trial_id"] == result.trial_id
    topics = bag.topics
    assert topics["/pie/ground_truth"].count >= 49 and topics["/pie/policy_step"].count >= 49
