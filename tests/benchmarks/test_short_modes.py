"""Every benchmark's ``--short`` mode runs in CI: it checks that the benchmark ran what it names (trials completed,
the expected number of periods, the replay matched the trial...), never a timing. A benchmark that breaks (a
policy that falls, a bus the supervisor rejects) fails here instead of printing a wrong figure."""

from __future__ import annotations

import subprocess
import sys
from collections import Counter
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
#: Every script in benchmarks/ has a short mode: these, checked for a clean exit and no FAILED line; the ones in
#: `SHORT_PRINTS` (with what each must print) and bench_udp.py (its own test below).
SHORT = [
    "bench_trials.py",
    "bench_controller.py",
    "bench_depth.py",
    "bench_policy.py",
    "bench_sim.py",
    "bench_executors.py",
]
#: (script, the modules it needs beyond the default install, lines its short mode must print): what ran, with the
#: counts its checks compared (a failed check prints FAILED and exits 1).
SHORT_PRINTS = [
    ("bench_recorder.py", (), [
        "loop, thread writer: 30 baseline / 50 recording periods", "loop, process writer: 30 baseline / 50 recording",
        "10 depth frames", "throughput: state (thread writer), policy (thread writer), depth (thread writer), "
        "all (thread writer), all (process writer) 0.5 s each, all in the bag: ok"]),
    ("bench_live.py", ("foxglove", "websockets"), [
        "short: 30 baseline / 50 live periods, 10 depth frames; the client read all ",
        "messages the process sender served, none dropped: ok"]),
    ("bench_train.py", ("rsl_rl",), [
        f"short: {stage}: 4 robots, bare physics {steps} periods, rollout {steps} steps of every robot, update "
        f"changed the {learner}'s weights: ok"
        for stage, steps, learner in (("teacher", 24, "MLPModel"), ("pie", 50, "PieModel"), ("blind", 24, "MLPModel"))
    ]),
    ("bench_train_pie.py", ("rsl_rl",), ["short: pie: 4 robots, bare physics 50 periods, rollout 50 steps"]),
    ("bench_ray_caster.py", ("numba",), ["short: the grid caster's distances and hits are mj_multiRay's on patches "
                                         "6 frames, tracks 36 frames: ok"]),
    ("study_foot_contact.py", (), ["short: baseline and radius_0.026 walked 2 s at 0.5 m/s, trials completed, "
                                   "figures finite", "the variant in force for its trial only: ok"]),
    ("study_teacher_stairs.py", ("rsl_rl",), [
        "short: 4 robots x 50 steps at level 3, figures finite, shares in [0, 1]: blind on stairs survived ",
        "; teacher on stairs survived ", "; teacher on step survived ", "; teacher on track (stairs) crossed ",
        "; student on stairs survived ", ": ok"]),
    ("soak.py", ("foxglove",), [
        "PASS  exit 0, no fault, no loss of control", "PASS  entered POLICY", "PASS  resident memory sampled",
        "PASS  bag /joint_states within 1 % of rate x duration", "PASS  bag /camera/depth/image_raw within 1 %",
        "PASS  bag /pie/policy_step within 1 %", "short: all 11 checks ran and held: ok"]),
]  # fmt: skip
#: What a timing prints (a short mode prints none) ...
TIMINGS = (" ms", "Hz", "steps/s", "MB/s", "_per_s", "_vs_bare", "x real time", "p50", "p99")
#: ... but for the lines the soak passes on from the processes it starts (their banners, the run's warnings).
PASSED_ON = ("fake Lite3 listening", "depth camera:", "fake robot stopped:", "warning before the stand-up")


def _run(args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("script", SHORT)
def test_short_mode_ran_what_it_names(script):
    done = _run([str(REPO / "benchmarks" / script), "--short"])
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.strip() and "FAILED" not in done.stdout


@pytest.mark.parametrize(("script", "needs", "lines"), SHORT_PRINTS, ids=[s for s, _, _ in SHORT_PRINTS])
def test_short_mode_printed_what_it_ran(script, needs, lines):
    for module in needs:
        pytest.importorskip(module)
    done = _run([str(REPO / "benchmarks" / script), "--short"])
    assert done.returncode == 0, done.stdout + done.stderr
    assert "FAILED" not in done.stdout
    for line in lines:
        assert line in done.stdout, done.stdout
    own = [line for line in done.stdout.splitlines() if not line.startswith(PASSED_ON)]
    assert not [line for line in own if any(t in line for t in TIMINGS)], done.stdout  # what ran, never a timing


def test_the_recorder_short_mode_checks_can_fail():
    """What the recorder's and the live view's short modes compare: a message missing, a total that is not the
    writer's count, a drop, a period short each make a problem (and only those)."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    try:
        import bench_recorder as b
    finally:
        sys.path.remove(str(REPO / "benchmarks"))
    calls = Counter({name: 5 for name in b.ONE_MESSAGE} | {"end_period": 50})
    arrived = {topic: 5 for topic in b.ONE_MESSAGE.values()} | {"/imu": 5}
    stats = SimpleNamespace(written=sum(arrived.values()), dropped=0)
    assert b.delivery_problems("x", calls, arrived, stats) == []
    short = arrived | {"/pie/policy_step": 4}
    assert b.delivery_problems("x", calls, short, SimpleNamespace(written=stats.written - 1, dropped=0)) == [
        "x: /pie/policy_step 4 messages, 5 written"]
    assert b.delivery_problems("x", calls, arrived, SimpleNamespace(written=stats.written + 1, dropped=0)) == [
        f"x: {stats.written} messages arrived, the writer counted {stats.written + 1}"]
    assert b.delivery_problems("x", calls, arrived, SimpleNamespace(written=stats.written, dropped=2)) == [
        "x: 2 items dropped"]
    ran = {"recording_compute": np.zeros(50), "baseline_compute": np.zeros(30)}
    assert b.loop_problems("x", ran, calls) == []
    assert b.loop_problems("x", ran | {"baseline_compute": np.zeros(29)}, calls) == [
        "x: 29 baseline periods kept, expected 30"]
    assert b.loop_problems("x", ran, calls | {"end_period": 49}) == [
        "x: 50 recording periods (49 ended), expected 50"]


def test_a_study_without_its_policy_is_refused_in_one_line():
    done = _run([str(REPO / "benchmarks" / "study_foot_contact.py")])
    assert done.returncode == 2 and "the policy is required (or --short)" in done.stderr


def test_the_control_step_benchmark_runs_as_a_module_of_the_package():
    done = _run(["-m", "pie_deploy.control.bench", "--short"])
    assert done.returncode == 0, done.stdout + done.stderr
    assert "50 policy periods timed, no fault" in done.stdout


def test_the_control_step_benchmark_refuses_bad_input_in_one_line():
    done = _run(["-m", "pie_deploy.control.bench", "--periods", "5"])
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and "--periods" in done.stderr
    missing = _run(["-m", "pie_deploy.control.bench", "--policy", "/nonexistent.onnx"])
    assert missing.returncode == 2 and "no such policy file" in missing.stderr


def test_the_udp_benchmark_short_mode_checks_that_states_and_commands_flowed():
    done = _run([str(REPO / "benchmarks" / "bench_udp.py"), "--short"])
    assert done.returncode == 0, done.stdout + done.stderr
    assert "received the fake's states" in done.stdout and "joint commands: ok" in done.stdout
    assert " Hz" not in done.stdout  # what ran, never a timing
