"""The output folder: results appended per trial, a torn last line dropped, no duplicates; ``--resume`` after a
kill or Ctrl-C reproduces the uninterrupted run exactly; folders from another policy or other versions refused."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from pie_deploy.errors import UserError
from pie_deploy.simcheck.execution.store import RESULTS, ResultStore
from pie_deploy.simcheck.execution.tasks import environment, environment_mismatch
from tests.support.paths import REPO
from tests.support.policies import make_constant_policy
from tests.support.suites import write_stand_suite


@pytest.fixture(scope="module")
def zero_policy(tmp_path_factory):
    return make_constant_policy(tmp_path_factory.mktemp("zero"))


def _cli(*args, **kw):
    """``pie-deploy sim-check`` as a user runs it: its own process (signals reach it as they would)."""
    cmd = [sys.executable, "-m", "pie_deploy", "sim-check", "--policy", *map(str, args)]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _lines(folder) -> int:
    path = folder / RESULTS
    return path.read_text().count("\n") if path.exists() else 0


def _wait_for_results(folder, count: int, process, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while _lines(folder) < count:
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.05)


@pytest.fixture(scope="module")
def suite_and_full_run(tmp_path_factory, zero_policy):
    """A six-trial suite and its uninterrupted run (``--out``)."""
    folder = tmp_path_factory.mktemp("full")
    suite = write_stand_suite(folder, robots=6, seconds=2.0)
    policy, card = zero_policy
    full = _cli(policy, "--card", card, "--suite", suite, "--skip-contract", "--workers", "2", "--out", folder / "out")
    _, err = full.communicate(timeout=300)
    assert full.returncode == 0, err
    return suite, ResultStore.open(folder / "out")


def _resume(folder, zero_policy) -> subprocess.CompletedProcess:
    policy, card = zero_policy
    resumed = _cli(policy, "--card", card, "--skip-contract", "--workers", "2", "--resume", folder)
    out, err = resumed.communicate(timeout=300)
    return subprocess.CompletedProcess(resumed.args, resumed.returncode, out, err)


@pytest.mark.parametrize("how", ["kill", "ctrl-c"])
def test_an_interrupted_run_resumes_to_exactly_the_uninterrupted_result(tmp_path, zero_policy, suite_and_full_run, how):
    suite, full = suite_and_full_run
    policy, card = zero_policy
    out = tmp_path / "out"
    run = _cli(policy, "--card", card, "--suite", suite, "--skip-contract", "--workers", "2", "--out", out,
               start_new_session=True)  # fmt: skip
    _wait_for_results(out, 2, run)
    if how == "kill":  # the whole run, workers and all, at once
        os.killpg(run.pid, signal.SIGKILL)
        run.wait()
    else:
        run.send_signal(signal.SIGINT)
        stdout, _ = run.communicate(timeout=60)
        assert run.returncode == 130 and f"--resume {out}" in stdout
    partial = ResultStore.open(out)  # every line readable: a consistent partial result
    assert 2 <= len(partial.results) < 6 and partial.missing()
    assert all(r.comparable() == full.results[t].comparable() for t, r in partial.results.items())
    resumed = _resume(out, zero_policy)
    assert resumed.returncode == 0, resumed.stderr
    done = ResultStore.open(out)
    assert _lines(out) == 6  # no trial twice
    assert [r.comparable() for r in done.ordered()] == [r.comparable() for r in full.ordered()]


def test_a_torn_last_line_is_dropped_and_duplicates_are_not_written(tmp_path, suite_and_full_run):
    _, full = suite_and_full_run
    folder = tmp_path / "out"
    store = ResultStore.create(folder, {**full.manifest})
    first, second = full.ordered()[:2]
    store.append(first)
    store.append(first)
    with open(folder / RESULTS, "a") as fh:
        fh.write(json.dumps({"trial_id": second.trial_id})[:25])  # killed mid-write
    again = ResultStore.open(folder)
    assert list(again.results) == [first.trial_id] and again.missing() == list(range(1, 6))
    again.append(second)
    assert [r.trial_id for r in ResultStore.open(folder).ordered()] == [first.trial_id, second.trial_id]
    with pytest.raises(UserError, match="--resume"):
        ResultStore.create(folder, full.manifest)


def test_resume_refuses_another_policy_and_other_versions(tmp_path, suite_and_full_run, zero_policy):
    from pie_deploy.simcheck.execution.stage import resume

    _, full = suite_and_full_run
    other = make_constant_policy(tmp_path, 0.1, name="other")
    with pytest.raises(UserError, match="not the policy"):
        resume(full.path, *other)
    folder = tmp_path / "old"
    ResultStore.create(folder, {**full.manifest, "versions": {**full.manifest["versions"], "mujoco": "3.1.0"}})
    with pytest.raises(UserError, match=r"other versions \(mujoco 3.1.0 -> "):
        resume(folder, *zero_policy)


def test_a_node_with_other_versions_is_named():
    here = environment()
    assert environment_mismatch(here, {"127.0.0.2": dict(here), "127.0.0.3": dict(here)}) is None
    other = {**here, "onnxruntime": "1.17.0"}
    line = environment_mismatch(here, {"127.0.0.2": dict(here), "127.0.0.3": other})
    assert line == f"node 127.0.0.3 has onnxruntime 1.17.0, this machine {here['onnxruntime']}"
    assert "missing" in environment_mismatch(here, {"n": {k: v for k, v in here.items() if k != "mujoco"}})


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--address", "127.0.0.2:6379"], "--address joins a Ray cluster"),
        (["--out", "a", "--resume", "b"], "give one of them"),
        (["--resume", "nowhere"], "not a sim-check output folder"),
        (["--executor", "spark"], "'spark' is not one of 'pool', 'ray'"),
    ],
)
def test_bad_executor_and_folder_options_are_one_line_and_exit_2(tmp_path, args, message):
    run = _cli(REPO / "policies" / "blind_reference.onnx", "--skip-contract", *args, cwd=tmp_path)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 2 and message in err, err
    assert not any(tmp_path.iterdir())  # nothing written
