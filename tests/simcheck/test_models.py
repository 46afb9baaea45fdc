"""``sim-check --model``: our own MJCF given as a model reproduces the default run exactly; a variant made the way
other sources write the Lite3 runs side by side with its differences listed; tracking, intervention and
torque-saturation figures are in the JSON and the report; suite thresholds on them; bad input is one line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from hal.sim.model import LITE3_XML
from pie_deploy.cli import app
from pie_deploy.errors import UserError
from pie_deploy.simcheck.suites import Suite, Thresholds, load_suite
from pie_deploy.simcheck.summary import summarise
from pie_deploy.simcheck.trial.tracking import FIGURES
from tests.support.models import make_variant_mjcf
from tests.support.paths import BLIND_POLICY

BASE = ["sim-check", str(BLIND_POLICY), "--skip-contract", "--workers", "1", "--suite", "smoke"]


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> tuple[dict, Path]:
    """The smoke suite on ours, on lite3.xml given as a model, and on a variant; JSON and a markdown report."""
    tmp = tmp_path_factory.mktemp("models")
    variant = make_variant_mjcf(tmp, armature=0.02, damping=0.05, frictionloss=0.1)
    report = tmp / "report.md"
    args = [*BASE, "--model", str(LITE3_XML), "--model", str(variant), "--json", "--report", str(report)]
    result = CliRunner().invoke(app, args)
    assert isinstance(result.exception, Exception) and "thresholds" in str(result.exception)  # untrained: fails
    return json.loads(result.stdout), report


def test_our_own_file_as_a_model_reproduces_the_default_run_exactly(run):
    document, _ = run
    ours, again, _ = document["models"]
    assert ours["model"] == "lite3.xml (ours)" and again["path"] == str(LITE3_XML)
    assert again["differences"] == []
    assert again["trials"][0]["spec"]["model"]["path"] == str(LITE3_XML)

    def same(trial: dict) -> dict:  # everything but where the model came from and the wall time
        out = {k: v for k, v in trial.items() if k not in ("trial_id", "wall_s")}
        out["spec"] = {k: v for k, v in trial["spec"].items() if k != "model"}
        return out

    assert [same(t) for t in again["trials"]] == [same(t) for t in document["trials"]]
    assert ours["summary"] == again["summary"] == document["summary"]


def test_a_variant_runs_side_by_side_with_its_differences_listed(run):
    document, report = run
    variant = document["models"][2]
    a = variant["adaptation"]
    assert a["joints"]["HR_Knee"] == "HR_Knee_joint" and a["base"] == "trunk" and len(a["replaced_actuators"]) == 12
    differing = {d["quantity"]: d for d in variant["differences"]}
    assert set(differing) >= {"armature", "damping", "frictionloss", "foot_shape", "foot_size_m", "torque_limit"}
    assert differing["armature"]["model"] == "HipX 0.02, HipY 0.02, Knee 0.02"
    trial = variant["trials"][0]
    assert trial["outcome"] in ("success", "fail") and set(FIGURES) <= set(trial["metrics"])
    assert trial["metrics"] != document["trials"][0]["metrics"]  # another plant, another trial
    text = report.read_text()
    assert "## Other models of the Lite3" in text and "| armature | HipX 0.01, HipY 0.01, Knee 0.01 |" in text


def test_tracking_figures_are_in_the_json_and_the_report(run):
    document, report = run
    metrics = document["trials"][0]["metrics"]
    for name in FIGURES:
        assert metrics[name] is None or metrics[name] >= 0 or name == "yaw_drift_rad_s", name
    assert 0.2 < metrics["mean_base_height_m"] < 0.4 and metrics["vx_err_mean"] > 0
    assert set(document["summary"]["tracking"]) == set(FIGURES)
    text = report.read_text()
    assert "### Tracking and interventions (mean over trials)" in text and "| guard_step_share |" in text


def test_thresholds_on_tracking_figures(run):
    document, _ = run
    metrics = document["trials"][0]["metrics"]
    suite = load_suite("smoke")
    strict = Suite(suite.name, suite.groups, thresholds=Thresholds(
        max_tracking={"foot_slip_m": metrics["foot_slip_m"] / 2, "guard_any_share": 1.0},
        min_tracking={"mean_base_height_m": 0.1},
    ))  # fmt: skip
    results = _results_of(document)
    checks = {c.name: c.passed for c in summarise(strict, results).checks}
    assert checks == {"foot_slip_m": False, "guard_any_share": True, "mean_base_height_m": True}
    with pytest.raises(Exception, match="unknown figure 'slip'"):
        Thresholds(max_tracking={"slip": 1.0})


def _results_of(document: dict) -> list:
    from pie_deploy.simcheck.trial.results import TrialResult
    from pie_deploy.simcheck.trial.spec import spec_from_dict

    out = []
    for t in document["trials"]:
        metrics = {k: float("nan") if v is None else v for k, v in t["metrics"].items()}
        spec = spec_from_dict(t["spec"])
        out.append(TrialResult(t["trial_id"], spec, t["outcome"], t["reason"], t["phase"], t["sim_time_s"], [],
                               metrics=metrics))  # fmt: skip
    return out


def test_bad_models_are_one_line_before_any_trial(tmp_path: Path):
    broken = tmp_path / "broken.xml"
    broken.write_text(make_variant_mjcf(tmp_path).read_text().replace('name="FL_Knee_joint"', 'name="FL_calf"'))
    runner = CliRunner()
    for extra, message in (
        (["--model", str(tmp_path / "none.xml")], "none.xml: model file not found"),
        (["--model", str(broken)], "broken.xml: no joint named 'FL_Knee' or 'FL_Knee_joint'"),
        (["--model", str(LITE3_XML), "--foot", "FL"], "--foot 'FL': expected LEG=NAME"),
        (["--model", str(LITE3_XML), "--foot", "FL=FL_foot"], "--foot: name all four feet"),
    ):
        result = runner.invoke(app, [*BASE, *extra])
        assert isinstance(result.exception, UserError) and message in str(result.exception), result.output
        assert "trials" not in result.output
