"""The process-pool executor: the same results for any number of workers, a worker killed mid-trial retried once
without a duplicate, one thread per worker."""

from __future__ import annotations

import os

import pytest

from pie_deploy.simcheck.execution.pool import PoolExecutor
from pie_deploy.simcheck.execution.runner import InlineExecutor, run_trials
from pie_deploy.simcheck.execution.tasks import KILL_ONCE_ENV, THREAD_ENV, environment
from tests.support.policies import make_constant_policy
from tests.support.suites import stand_specs


@pytest.fixture(scope="module")
def zero_policy(tmp_path_factory):
    return make_constant_policy(tmp_path_factory.mktemp("zero"))


@pytest.fixture(scope="module")
def specs(tmp_path_factory, zero_policy):
    return stand_specs(tmp_path_factory.mktemp("suite"), *zero_policy, robots=3, seconds=1.5)


@pytest.fixture(scope="module")
def inline_results(specs):
    return run_trials(specs, executor=InlineExecutor())


def test_pool_at_one_and_two_workers_gives_the_inline_results(specs, inline_results):
    seen = []
    one = run_trials(specs, executor=PoolExecutor(1))
    two = run_trials(specs, executor=PoolExecutor(2), progress=lambda i, r: seen.append(i))
    expected = [r.comparable() for r in inline_results]
    assert [r.comparable() for r in one] == expected == [r.comparable() for r in two]
    assert sorted(seen) == [0, 1, 2] and [r.spec for r in two] == specs  # the caller's specs, not the workers'


def test_a_worker_killed_mid_trial_is_retried_once_without_a_duplicate(specs, inline_results, tmp_path, monkeypatch):
    marker = tmp_path / "killed"
    monkeypatch.setenv(KILL_ONCE_ENV, f"{marker}:0.3")
    seen = []
    results = run_trials(specs, executor=PoolExecutor(2), progress=lambda i, r: seen.append(i))
    killed_pid = int(marker.read_text())  # a worker really was killed...
    with pytest.raises(ProcessLookupError):
        os.kill(killed_pid, 0)
    assert sorted(seen) == [0, 1, 2]  # ...and every trial reported exactly once
    assert [r.comparable() for r in results] == [r.comparable() for r in inline_results]


def test_pool_workers_run_single_threaded_on_this_machines_versions():
    (env,) = PoolExecutor(1).environments()
    assert env["threads"] == THREAD_ENV
    assert {k: v for k, v in env.items() if k != "threads"} == environment()
