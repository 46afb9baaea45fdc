"""sim-check: the contract stage on real ONNX files through onnxruntime, the summary, the report and the CLI."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import yaml

from pie_deploy.errors import UserError
from pie_deploy.policy.card import vendor_blind_card_dict
from pie_deploy.simcheck.check import contract_stage
from tests.support.policies import make_constant_policy

REPO = Path(__file__).resolve().parents[2]
BLIND = REPO / "policies" / "blind_reference.onnx"
PIE = REPO / "policies" / "pie_reference.onnx"


@pytest.fixture(scope="module")
def zero_policy(tmp_path_factory) -> tuple[Path, Path]:
    return make_constant_policy(tmp_path_factory.mktemp("zero"))


# ---- contract stage --------------------------------------------------------------------------------------------


def _check(report, name):
    (c,) = [c for c in report.checks if c.name == name]
    return c


def test_contract_passes_the_blind_reference_and_flags_it_untrained():
    report = contract_stage(BLIND, probe_steps=20, latency_steps=50)
    assert report.passed
    assert report.kind == "mlp"
    assert _check(report, "trained").warn
    assert report.graph["inputs"][0]["name"] == "obs" and report.graph["inputs"][0]["shape"] == [1, 45]
    assert report.graph["parameters"] > 1000
    assert report.probes["random"]["steps"] == 20
    lat = report.latency
    assert 0 < lat["p50_ms"] <= lat["p99_ms"] < lat["period_ms"] == pytest.approx(20.0)


def test_contract_catches_nan_outputs(tmp_path):
    path, card = make_constant_policy(tmp_path, value=None, name="nan")
    report = contract_stage(path, card, probe_steps=5, latency_steps=10)
    assert not report.passed
    assert not _check(report, "finite outputs (realistic)").passed
    assert report.probes["random"]["nonfinite_action_steps"] == 5


def test_contract_flags_targets_outside_the_joint_range(tmp_path):
    path, card = make_constant_policy(tmp_path, value=40.0, name="big")  # 40 x 0.25 rad off the stand pose
    report = contract_stage(path, card, probe_steps=5, latency_steps=10)
    check = _check(report, "targets in joint range (realistic)")
    assert not check.passed and not check.warn
    assert report.probes["realistic"]["targets_outside_joint_range"] == 1.0


def test_contract_budget_for_a_slower_target(zero_policy):
    path, card = zero_policy
    # a target a million times faster than this machine: within budget however loaded the machine is
    fast = contract_stage(path, card, probe_steps=5, latency_steps=20, budget_ms=15.0, target_slowdown=1e-6)
    assert _check(fast, "latency vs target budget").passed
    assert fast.latency["target_p99_ms"] == pytest.approx(fast.latency["p99_ms"] * 1e-6)
    slow = contract_stage(path, card, probe_steps=5, latency_steps=20, budget_ms=15.0, target_slowdown=1e9)
    assert not _check(slow, "latency vs target budget").passed and not slow.passed
    assert slow.latency["target_p99_ms"] == pytest.approx(slow.latency["p99_ms"] * 1e9)


def test_contract_refuses_a_card_that_does_not_fit(tmp_path, zero_policy):
    path, _ = zero_policy
    card = vendor_blind_card_dict()
    card["io"]["proprio"] = "observations"  # not a graph input
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(card))
    with pytest.raises(UserError, match="observations"):
        contract_stage(path, bad)


@pytest.mark.skipif(not PIE.exists(), reason="reference PIE policy not built")
def test_contract_runs_the_pie_reference_with_depth():
    report = contract_stage(PIE, probe_steps=10, latency_steps=30)
    assert report.kind == "pie"
    assert all(_check(report, f"finite outputs ({s})").passed for s in ("random", "extreme", "realistic"))
    assert "max_abs_v_hat" in report.probes["realistic"]
    json.dumps(report.to_dict())  # serialisable for --json


# ---- summary, report and the verb ------------------------------------------------------------------------------


def _fake_result(spec, success, reason, level=None, estimates=None):
    from pie_deploy.simcheck.trial import PhaseResult, TrialResult, trial_id

    phases = [PhaseResult(p.name, success, "completed" if success else reason, 1.0, 0.5) for p in spec.phases]
    return TrialResult(
        trial_id=trial_id(spec),
        spec=spec,
        outcome="success" if success else "fail",
        reason="completed" if success else reason,
        phase=spec.phases[-1].name,
        sim_time_s=1.0,
        phases=phases,
        terminated_level=level,
        metrics={"distance_m": 0.5},
        estimates=estimates or {},
    )


def test_summary_groups_and_thresholds():
    from pie_deploy.simcheck.suites import expand, load_suite, with_overrides
    from pie_deploy.simcheck.summary import summarise
    from pie_deploy.simcheck.trial import ErrorStats

    cam = with_overrides(load_suite("camera-errors"), robots=1)
    specs = expand(cam)
    # success only when the error value is zero
    results = [
        _fake_result(
            s, s.labels["camera_error_value"] == 0.0, "fall_attitude", estimates={"v_hat": ErrorStats(2, 2.0, 4.0)}
        )
        for s in specs
    ]
    summary = summarise(cam, results)
    assert set(summary.camera_error_curves) == {
        "displacement_x", "position_noise", "pitch_noise_deg", "depth_noise_std", "salt_pepper_prob"
    }  # fmt: skip
    for curve in summary.camera_error_curves.values():
        assert curve[0.0] == 1.0 and all(v == 0.0 for k, v in curve.items() if k > 0)
    assert summary.success_rate == pytest.approx(1 / 5)
    assert summary.reasons == {"completed": 15, "fall_attitude": 60}
    assert summary.estimates["terrain=gap"]["v_hat"]["bias"] == pytest.approx(1.0)
    assert "camera_error=depth_noise_std:0.1" in summary.estimates
    (check,) = summary.checks
    assert check.name == "success rate" and not check.passed and not summary.passed

    table3 = with_overrides(load_suite("paper-table3"), robots=2, variants=1)
    specs = expand(table3)
    results = [_fake_result(s, False, "body_collision", level=10 if s.terrain.kind == "gap" else 4) for s in specs]
    summary = summarise(table3, results)
    assert summary.mean_terminated_level == {"gap": 10.0, "stairs": 4.0, "step": 4.0}
    (check,) = summary.checks
    assert check.value == pytest.approx(6.0) and check.limit == 8.0 and not check.passed


def test_report_markdown_and_html(tmp_path):
    from pie_deploy.simcheck.report import write_report
    from pie_deploy.simcheck.suites import expand, load_suite, with_overrides
    from pie_deploy.simcheck.summary import summarise
    from pie_deploy.simcheck.trial import ErrorStats

    levels = with_overrides(load_suite("levels"), robots=1)
    specs = expand(levels)
    results = [
        _fake_result(s, s.terrain.level <= 5, "stuck", estimates={"v_hat": ErrorStats(3, 0.3, 0.5)}) for s in specs
    ]
    summary = summarise(levels, results)
    assert summary.success_by_level["step"] == {lv: float(lv <= 5) for lv in range(1, 11)}
    contract = contract_stage(BLIND, probe_steps=5, latency_steps=10).to_dict()
    written = write_report(tmp_path / "r.md", contract, summary, results)
    trials, figures = written[0].read_text().split("### Tracking, guard and torque figures per trial")
    assert trials.count("| levels-") == len(specs)  # one row each, and the figures in tables of their own
    assert figures.count("| levels-") % len(specs) == 0 and figures.count("| levels-") >= len(specs)
    for name in ("success_by_level", "estimates"):
        png = tmp_path / f"r_{name}.png"
        assert png in written and png.read_bytes()[:4] == b"\x89PNG"
    (html_path,) = write_report(tmp_path / "r.html", contract, summary, results)
    text = html_path.read_text()
    assert text.startswith("<!doctype html>") and text.count("data:image/png;base64,") == 2 and "<table>" in text
    # at a glance: the verdict first in colour, levels in numeric order, replay ids behind copy buttons
    assert "<div class='verdict fail'>FAILED: threshold " in text and text.index("verdict") < text.index("<table>")
    header = re.search(r"<th>terrain</th>((?:<th>L\d+</th>)+)", text).group(1)
    assert re.findall(r"L(\d+)", header) == [str(lv) for lv in range(1, 11)]
    assert text.count(">copy replay id</button>") == len(results)
    assert all(text.count(r.trial_id) == 2 for r in results)  # in the button's title and data only
    with pytest.raises(UserError):
        write_report(tmp_path / "r.pdf", contract, summary, results)


def _cli(*args):
    from typer.testing import CliRunner

    from pie_deploy.cli import app

    return CliRunner().invoke(app, ["sim-check", *map(str, args)])


def test_cli_zero_policy_smoke_fails_the_walk_with_exit_1_and_json(zero_policy, tmp_path):
    path, card = zero_policy
    results = tmp_path / "results"
    result = _cli("--policy", path, "--card", card, "--json", "--workers", "1", "--report", tmp_path / "r.md",
                  "--out", results)  # fmt: skip
    assert result.exit_code == 1, result.output
    doc = json.loads(result.stdout[result.stdout.index("{") :])
    lines = (results / "trials.jsonl").read_text().splitlines()  # --out: one JSON line per finished trial
    assert [json.loads(line)["trial_id"] for line in lines] == [t["trial_id"] for t in doc["trials"]]
    assert doc["contract"]["passed"] is True
    summary = doc["summary"]
    assert summary["phase_success"] == {"stand": 1.0, "walk": 0.0}
    assert summary["reasons"] == {"stuck": 1}
    (trial,) = doc["trials"]
    assert trial["phases"][0]["success"] is True and trial["phases"][1]["reason"] == "stuck"
    # The id replays the same trial.
    replay = _cli("--policy", path, "--card", card, "--replay", trial["trial_id"], "--skip-contract", "--json")
    assert replay.exit_code == 1
    (again,) = json.loads(replay.stdout[replay.stdout.index("{") :])["trials"]
    assert again["trajectory"] == trial["trajectory"] and again["reason"] == "stuck"


def test_cli_bad_input_is_one_line_exit_2(zero_policy, tmp_path):
    path, card = zero_policy
    cases = [
        (["--suite", "nope"], "unknown suite"),
        (["--replay", "garbage"], "trial id"),
        (["--report", tmp_path / "r.txt"], ".md"),
    ]
    for extra, message in cases:
        result = _cli("--policy", path, "--card", card, *extra)
        assert isinstance(result.exception, UserError) and message in str(result.exception)
    bad_card = tmp_path / "bad.yaml"
    broken = vendor_blind_card_dict()
    broken["control"]["rate_hz"] = -1.0
    bad_card.write_text(yaml.safe_dump(broken))
    result = _cli("--policy", path, "--card", bad_card, "--skip-contract", "--suite", "paper-table3", "--workers", "2")
    assert isinstance(result.exception, UserError) and "control.rate_hz" in str(result.exception)
    other, other_card = make_constant_policy(tmp_path, value=0.1, name="other")
    listing = _cli("--policy", path, "--card", card, "--json", "--skip-contract").stdout
    token = json.loads(listing)["trials"][0]["trial_id"]
    result = _cli("--policy", other, "--card", other_card, "--replay", token)
    assert isinstance(result.exception, UserError) and "not the policy" in str(result.exception)


# ---- long: every suite, the untrained reference through every stage --------------------------------------------

FALLS = {"body_collision", "fall_attitude", "fall_height"}


@pytest.mark.long
@pytest.mark.parametrize("suite_name", ["smoke", "paper-table3", "levels", "camera-errors"])
def test_untrained_pie_reference_fails_every_suite_for_the_right_reasons(suite_name):
    from pie_deploy.simcheck.execution.runner import run_trials
    from pie_deploy.simcheck.suites import expand, load_suite, with_overrides
    from pie_deploy.simcheck.summary import summarise

    suite = with_overrides(load_suite(suite_name), robots=1, variants=1)
    specs = [s.with_policy(PIE) for s in expand(suite)]
    results = run_trials(specs, workers=2)
    assert len(results) == len(specs)
    # It falls, or sinks onto its legs (shank and thigh contacts are counted, not terminations) and goes nowhere.
    assert all(not r.success and r.reason in FALLS | {"stuck"} for r in results)
    summary = summarise(suite, results)
    assert not summary.passed and summary.success_rate == 0.0
    if suite_name == "paper-table3":
        assert all(v == 1.0 for v in summary.mean_terminated_level.values())
    if suite_name == "camera-errors":
        assert len(summary.camera_error_curves) == 5
    assert {"terrain=flat", "terrain=gap", "terrain=step", "terrain=stairs"} & set(summary.estimates)
    again = run_trials(specs[:4], workers=1)
    assert [r.comparable() for r in again] == [r.comparable() for r in results[:4]]


@pytest.mark.long
def test_cli_pie_reference_every_stage_with_record_and_report(tmp_path):
    from pie_deploy.recording.bag import open_bag

    result = _cli("--policy", PIE, "--suite", "paper-table3", "--robots", "1", "--columns", "1", "--workers", "2",
                  "--json", "--report", tmp_path / "r.html", "--record", tmp_path / "bags")  # fmt: skip
    assert result.exit_code == 1
    doc = json.loads(result.stdout[result.stdout.index("{") :])
    assert doc["contract"]["passed"] is True
    assert doc["summary"]["mean_terminated_level"] == {"gap": 1.0, "stairs": 1.0, "step": 1.0}
    bags = sorted(p.name for p in (tmp_path / "bags").iterdir())
    assert len(bags) == 3
    for name in bags:
        info = json.loads(open_bag(tmp_path / "bags" / name).custom_data["pie_deploy.trial_info"])
        assert info["outcome"] == "fail" and info["reason"] in FALLS and info["terminated_level"] == 1.0
    assert (tmp_path / "r.html").read_text().count("<img") == 2  # terminated level, estimator errors
