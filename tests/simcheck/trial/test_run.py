"""Closed loop: one trial through the real controller on the simulated robot."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from pie_deploy.simcheck.suites import expand, load_suite, with_overrides
from pie_deploy.simcheck.trial.monitor import TrialObserver
from pie_deploy.simcheck.trial.run import run_trial
from pie_deploy.simcheck.trial.spec import Phase, TerrainRef, spec_from_id, trial_id
from pie_deploy.simcheck.trial.terrain import build_terrain
from tests.support.paths import BLIND_POLICY as BLIND
from tests.support.paths import PIE_POLICY as PIE
from tests.support.policies import make_constant_policy
from tests.support.trials import make_spec as _spec
from tests.support.trials import shorten as _short
from tests.support.trials import smoke_spec as _smoke


@pytest.fixture(scope="module")
def zero_policy(tmp_path_factory):
    return make_constant_policy(tmp_path_factory.mktemp("zero"))


def test_zero_action_policy_stands_but_does_not_walk(zero_policy):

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

    spec = _smoke(policy)
    first, again = run_trial(spec), run_trial(spec)
    # It sinks onto its shanks and stays there (the base never touches): it survives the stand phase, its shank
    # contacts counted rather than ending the trial, and goes nowhere when commanded to walk.
    assert first.outcome == "fail" and first.reason == "stuck" and first.phase == "walk"
    assert [p.success for p in first.phases] == [True, False]
    assert first.metrics["contacts_shank"] >= 1 and first.metrics["contacts_base"] == 0
    assert abs(first.metrics["distance_m"]) < 0.2
    assert first.comparable() == again.comparable()
    if policy == PIE:  # the estimator is measured against the simulator's truth
        assert set(first.estimates) == {"v_hat", "foot_clearance", "height_map"}
        for stats in first.estimates.values():
            assert stats.n > 0 and math.isfinite(stats.rmse) and stats.rmse >= abs(stats.bias)


def test_replaying_a_trial_id_reproduces_outcome_and_trajectory():

    specs = expand(with_overrides(load_suite("levels"), robots=1))
    spec = next(s for s in specs if s.terrain.kind == "stairs" and s.terrain.level == 3).with_policy(PIE)
    original = run_trial(spec)
    replayed = run_trial(spec_from_id(original.trial_id).with_policy(PIE))
    assert replayed.comparable() == original.comparable()
    assert replayed.trajectory == original.trajectory and len(original.trajectory["x"]) > 3


def test_a_policy_that_tips_the_robot_over_ends_by_attitude_at_the_guards_cutoff(tmp_path):
    action = [0.0, 0.0, 4.0, 0.0, 0.0, -3.0] * 2  # left knees fold, right knees stretch: it rolls over
    result = run_trial(_smoke(*make_constant_policy(tmp_path, action, name="tip")))
    assert result.reason == "fall_attitude" and result.phase == "stand"
    # One threshold: the fall is called at the guard's 30 deg roll cutoff (the profile), not at a trial-only 60.
    assert 30.0 < result.metrics["max_roll_deg"] < 40.0


def test_true_height_map_follows_the_base_pose():
    from hal.sim.robot import SimRobot, Spawn
    from pie_deploy.config.profile import load_profile
    from pie_deploy.policy.card import card_from_dict, pie_reference_card_dict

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
        values = TrialObserver(_spec(terrain=ref), card, robot, track).true_height_map(truth)
        expected = np.clip(truth.base_pos[2] - hm.offset - np.where(on_step, 0.75, 0.0), -hm.clip, hm.clip)
        np.testing.assert_allclose(values, expected, atol=1e-9)
        assert on_step.sum() == 4 * 11


def test_record_writes_a_bag_per_trial_with_its_outcome(zero_policy, tmp_path):
    import json

    from pie_deploy.recording.bag import open_bag

    spec = replace(_short(_smoke(*zero_policy), 1.0), phases=[Phase("stand", (0.0, 0.0, 0.0), 1.0)])
    result = run_trial(spec, record_dir=tmp_path)
    bag = open_bag(tmp_path / spec.name)
    info = json.loads(bag.custom_data["pie_deploy.trial_info"])
    assert info["outcome"] == "success" and info["reason"] == "completed"
    assert info["extra"]["trial_id"] == result.trial_id
    topics = bag.topics
    assert topics["/pie/ground_truth"].count >= 49 and topics["/pie/policy_step"].count >= 49


# ---- which contacts end a trial ----------------------------------------------------------------------------------

EDGE_TRACK = """name: shank_edge
description: A 0.10 m bar 0.15 m ahead of the start, so the standing Lite3's front shanks rest on its edge.
approach: 0.15
landing: 0.5
segments:
  - {kind: hurdle, size: 0.10}
"""
EDGE_SUITE = """name: edge
groups:
  - name: edge
    tracks: [tracks/shank_edge.yaml]
    randomise: false
    phases:
      - {name: stand, command: [0.0, 0.0, 0.0], duration_s: 1.0, goal: survive}
"""


@pytest.fixture(scope="module")
def edge_spec(tmp_path_factory, zero_policy):
    """The one trial of a suite that names a track file (explicit sizes) by a path beside the suite."""
    folder = tmp_path_factory.mktemp("edge")
    (folder / "tracks").mkdir()
    (folder / "tracks" / "shank_edge.yaml").write_text(EDGE_TRACK)
    (folder / "edge.yaml").write_text(EDGE_SUITE)
    (spec,) = expand(load_suite(folder / "edge.yaml"))
    return spec.with_policy(*zero_policy)


def test_a_suite_names_a_track_file_with_explicit_sizes_and_its_id_carries_it(edge_spec):
    assert edge_spec.terrain.kind == "track" and edge_spec.terrain.label == "shank_edge"
    assert edge_spec.terrain.track.segments[0].size == 0.10 and edge_spec.terrain.track.approach == 0.15
    replayed = spec_from_id(trial_id(edge_spec))  # the file's content travels in the id, not its path
    assert replayed.terrain == edge_spec.terrain
    (bar,) = build_terrain(replayed.terrain).terrain.boxes
    assert bar.top == pytest.approx(0.10) and bar.center[0] - bar.half_size[0] == pytest.approx(0.15)


@pytest.mark.parametrize("suite", ["smoke", "paper-table3", "levels", "camera-errors"])
def test_a_shank_on_an_obstacle_edge_is_counted_not_a_failure_under_the_shipped_suites(edge_spec, suite):
    (termination,) = {g.termination for g in load_suite(suite).groups}
    result = run_trial(replace(edge_spec, termination=termination))
    assert result.outcome == "success" and result.reason == "completed"
    assert result.metrics["contacts_shank"] == 2.0  # both front shanks, each touching once
    assert result.metrics["contacts_base"] == result.metrics["contacts_thigh"] == 0.0


def test_a_suite_that_terminates_on_shanks_ends_the_same_trial_by_collision(edge_spec):
    strict = replace(edge_spec.termination, terminate_on=("base", "shank"))
    result = run_trial(replace(edge_spec, termination=strict))
    assert result.outcome == "fail" and result.reason == "body_collision" and result.sim_time_s < 0.2


def test_a_phase_that_holds_heading_steers_back_to_the_track_in_yaw_rate():
    from hal.sim.robot import SimRobot, Spawn
    from pie_deploy.config.profile import load_profile
    from pie_deploy.policy.card import card_from_dict, pie_reference_card_dict
    from pie_deploy.simcheck.trial.spec import HOLD_MAX_WZ

    card = card_from_dict(pie_reference_card_dict())
    ref = TerrainRef(kind="step", level=1)
    track = build_terrain(ref)
    for yaw, gain, base_wz, expected in ((0.3, 1.0, 0.0, -0.3), (-0.2, 2.0, 0.1, 0.5), (2.5, 1.0, 0.0, -HOLD_MAX_WZ),
                                         (0.3, 0.0, 0.0, 0.0)):  # fmt: skip
        phases = [Phase("track", (0.5, 0.0, base_wz), 5.0, goal="finish", heading_gain=gain)]
        robot = SimRobot(load_profile(), track.terrain, spawn=Spawn("standing", yaw=yaw))
        observer = TrialObserver(_spec(terrain=ref, phases=phases), card, robot, track)
        observer.started, observer.prev_truth = True, robot.ground_truth()
        vx, vy, wz = observer.command
        assert (vx, vy) == (0.5, 0.0) and wz == pytest.approx(expected, abs=1e-6)


def test_the_long_column_suites_hold_heading_and_the_others_do_not():
    holding = {"paper-table3", "paper-table3-full", "proportions"}
    for name in ("smoke", "smoke-randomised", "levels", "levels-realsense", "camera-errors", *holding):
        gains = {p.heading_gain for g in load_suite(name).groups for p in g.phases}
        assert gains == ({1.0} if name in holding else {0.0}), name
    # a held phase travels in the trial id and comes back from it
    spec = expand(with_overrides(load_suite("paper-table3"), robots=1))[0]
    assert spec_from_id(trial_id(spec)).phases[0].heading_gain == 1.0


@pytest.mark.parametrize("gain", [-0.1, 11.0, float("nan")])
def test_a_heading_gain_out_of_range_is_refused(gain):
    from hal.errors import FieldError

    with pytest.raises(FieldError, match="heading_gain"):
        Phase("track", (0.5, 0.0, 0.0), 5.0, heading_gain=gain)


def test_a_fall_by_height_is_judged_above_the_lowest_terrain_under_the_torso():
    """A climber whose centre has just passed a step's face, 0.09 m above the step's top with its rear over the
    ground, has not fallen; the same height with the whole torso over the step, or over the flat, is a fall."""
    from types import SimpleNamespace

    from hal.sim.robot import SimRobot, Spawn
    from pie_deploy.config.profile import load_profile
    from pie_deploy.policy.card import card_from_dict, pie_reference_card_dict

    card = card_from_dict(pie_reference_card_dict())
    ref = TerrainRef(kind="step", level=5)
    track = build_terrain(ref)  # a 0.375 m block from x = 1.5
    robot = SimRobot(load_profile(), track.terrain, spawn=Spawn("standing"))
    observer = TrialObserver(_spec(terrain=ref), card, robot, track)
    limit = observer.spec.termination.min_base_height_m

    def heights(x: float, z: float, yaw: float = 0.0) -> tuple[float, float]:
        return observer.base_heights(SimpleNamespace(base_pos=np.array([x, 0.0, z]), rpy=np.array([0.0, -0.3, yaw])))

    centre, clearance = heights(1.51, 0.465)  # mid-climb: the old rule (centre) called this a fall
    assert centre == pytest.approx(0.09) and clearance == pytest.approx(0.465) and clearance > limit > centre
    assert heights(1.51, 0.465, math.pi) == pytest.approx((0.09, 0.465))  # facing back down: the front is the low end
    assert heights(2.0, 0.455) == pytest.approx((0.08, 0.08))  # the whole torso over the step's top
    assert heights(0.5, 0.08) == pytest.approx((0.08, 0.08))  # on the flat
    assert heights(1.2, 0.3) == pytest.approx((0.3, 0.3))  # the torso short of the step


def test_a_track_trial_knows_its_width_and_flat_ground_has_none():
    from hal.sim.robot import SimRobot, Spawn
    from pie_deploy.config.profile import load_profile
    from pie_deploy.policy.card import card_from_dict, pie_reference_card_dict

    card = card_from_dict(pie_reference_card_dict())
    for ref, half in ((TerrainRef(kind="step", level=3), 1.0), (TerrainRef(kind="flat"), math.inf)):
        track = build_terrain(ref)
        robot = SimRobot(load_profile(), track.terrain, spawn=Spawn("standing"))
        assert TrialObserver(_spec(terrain=ref), card, robot, track).half_width == half
