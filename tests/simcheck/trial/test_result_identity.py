"""Trial results do not change with speed work: fixed-seed trials of ``smoke-randomised`` (both trained policies)
and one point of ``levels`` (PIE, stairs level 3, ten robots) give, for every trial id, the outcome, end reason and
every figure recorded from commit 3f931ab (before the trial path was optimised), bit for bit.

A figure may only differ when it is listed in `CHANGED` with the reason, and then by a relative 1e-9 at most.

Three things changed since the recording on purpose, none of them speed work, and the test undoes each:

- the PIE weights of the recording, then ``pie_sim.onnx``, are now ``pie_walker.onnx`` (``pie_sim.onnx`` became the
  parkour student): the test runs that file;
- the shipped files carry card version 3 (the same weights, a longer card), so their sha256, which a trial id
  carries, moved: trials are matched on their id with the hash replaced by the file's name (`match_key`);
- ``lite3_blind_sim``'s card says training applied no travel check, so the guard now holds its torque at the sampled
  state instead of lowering kp. At the recording the guard applied the travel check to every policy; the blind
  trials here run with a card override that names it (``guard.travel_check: true``), the guard of the recording.

A spec field added after the recording is left out of the comparison while it holds the value that means off
(`ADDED_OFF`: the RealSense camera error model, off in these suites); any other value of it is a difference.
The recording is this file run as a script on the old code (``git archive 3f931ab | tar -x -C DIR``; at the
recording the blind trials ran without the card override)::

    PYTHONPATH=DIR python tests/simcheck/trial/test_result_identity.py --record tests/simcheck/trial/data/...json

onnxruntime picks its float kernels by the processor (its matrix products round differently on different kinds), so
the PIE policy's floats, and every PIE figure after them, belong to the kind of processor they were computed on (the
blind trials' figures are the same on both kinds seen here). A recording is made per kind, named by the
fingerprint of its processor's numerics (`numerics_fingerprint`: the PIE graph's outputs for a fixed input): the
test compares against the recording of this machine's kind, and against the first recording (made on the kind of
machine of the earlier sessions) where there is none of this kind.
"""

from __future__ import annotations

import json
import math
import struct
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[3]
DATA_DIR = Path(__file__).resolve().parent / "data"
BLIND_POLICY, PIE_POLICY = REPO / "policies" / "lite3_blind_sim.onnx", REPO / "policies" / "pie_walker.onnx"
#: The first recording: for a machine whose numerics have no recording of their own (`recording_path`).
DEFAULT_DATA = DATA_DIR / "result_identity_3f931ab.json"


def numerics_fingerprint() -> str:
    """16 hex digits of the sha256 of ``pie_walker.onnx``'s outputs for a fixed seeded input (onnxruntime, one thread,
    every graph optimisation, as a trial runs it): the same on machines whose kernels give the same floats."""
    import hashlib

    import numpy as np
    import onnxruntime as ort

    from pie_deploy.policy.runner import session_options

    session = ort.InferenceSession(str(PIE_POLICY), session_options(1), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    feeds = {i.name: rng.uniform(-1.0, 1.0, [d if isinstance(d, int) else 1 for d in i.shape]).astype(np.float32)
             for i in session.get_inputs()}  # fmt: skip
    digest = hashlib.sha256()
    for value in session.run(None, feeds):
        digest.update(np.ascontiguousarray(value).tobytes())
    return digest.hexdigest()[:16]


def recording_path() -> Path:
    """The recording for this machine's numerics where there is one, else the first recording."""
    own = DATA_DIR / f"result_identity_3f931ab_{numerics_fingerprint()}.json"
    return own if own.exists() else DEFAULT_DATA


DATA = recording_path()
#: Figure path ("<trial id>/metrics/vx_rmse" without the trial id, e.g. "metrics/vx_rmse") -> why it may differ.
CHANGED: dict[str, str] = {}
LEVELS_POINT = ("stairs", 3)
#: Spec fields added after the recording -> the value that leaves a trial as it was (compared only otherwise).
#: A group that is a list (the phases) has the fields of each of its items.
ADDED_OFF: dict[str, dict[str, Any]] = {"camera_errors": {"realsense": 0.0}, "phases": {"heading_gain": 0.0}}


#: The blind walker's card override: the guard as it was at the recording (the travel check for every policy).
BLIND_GUARD = Path(__file__).resolve().parent / "data" / "guard_travel_check.yaml"


def identity_specs() -> list[Any]:
    """The trials: smoke-randomised with the blind and the PIE policy, then levels' stairs level 3 with PIE."""
    from pie_deploy.simcheck.suites import expand, load_suite

    blind, pie = BLIND_POLICY, PIE_POLICY
    smoke = expand(load_suite("smoke-randomised"))
    kind, level = LEVELS_POINT
    point = [s for s in expand(load_suite("levels")) if s.terrain.kind == kind and s.terrain.level == level]
    return [s.with_policy(blind, BLIND_GUARD) for s in smoke] + [s.with_policy(pie) for s in smoke + point]


#: The shipped files' sha256 (the id's ``policy_sha256``) at the recording, card version 2, and the file each is now.
RECORDED_FILES = {"f2dc708e1025af3e": "lite3_blind_sim.onnx", "1ae0b40d4c604c44": "pie_walker.onnx"}


def match_key(trial_id: str) -> str:
    """``trial_id`` with the policy's sha256 replaced by the shipped file's name (the same trial of the same
    weights: the recording's hash is of the file with its card of version 2)."""
    from pie_deploy.simcheck.trial.spec import file_sha256, spec_from_id
    from pie_deploy.simcheck.trial.spec import trial_id as make_id

    now = {file_sha256(REPO / "policies" / name): name for name in RECORDED_FILES.values()}
    spec = spec_from_id(trial_id)
    name = RECORDED_FILES.get(spec.policy_sha256) or now.get(spec.policy_sha256) or spec.policy_sha256
    return make_id(replace(spec, policy_sha256=name))


def figures(result: Any) -> dict[str, Any]:
    """Everything deterministic about a result, without the policy's path (the id carries its hash)."""
    out = result.comparable()
    out["spec"].pop("policy", None)
    out["spec"].pop("card", None)
    return out


def without_policy_hash(figures: dict[str, Any]) -> dict[str, Any]:
    """``figures`` with the policy file's sha256 left out of the spec and the trial id (see the module's note)."""
    out = {**figures, "trial_id": match_key(figures["trial_id"]), "spec": dict(figures["spec"])}
    out["spec"].pop("policy_sha256", None)
    for group, fields in ADDED_OFF.items():
        value = out["spec"].get(group)
        items = [value] if isinstance(value, dict) else value if isinstance(value, list) else []
        kept = []
        for item in items:
            sub = dict(item)
            for name, off in fields.items():
                if name in sub and sub[name] == off:
                    del sub[name]
            kept.append(sub)
        if kept:
            out["spec"][group] = kept[0] if isinstance(value, dict) else kept
    return out


def _differences(got: Any, want: Any, path: str = "") -> list[str]:
    if isinstance(want, dict) and isinstance(got, dict):
        if set(got) != set(want):
            return [f"{path or '/'}: keys {sorted(set(got) ^ set(want))} differ"]
        return [d for k in want for d in _differences(got[k], want[k], f"{path}/{k}" if path else k)]
    if isinstance(want, list) and isinstance(got, list):
        if len(got) != len(want):
            return [f"{path}: {len(got)} entries, recorded {len(want)}"]
        # a list's entries share their path (trajectory/x): a listed change covers them all
        return [d for g, w in zip(got, want) for d in _differences(g, w, path)][:3]
    if isinstance(want, float) and isinstance(got, float):
        if struct.pack("<d", got) == struct.pack("<d", want):
            return []
        if path in CHANGED and math.isclose(got, want, rel_tol=1e-9, abs_tol=0.0):
            return []
        return [f"{path}: {got!r}, recorded {want!r}"]
    if type(got) is not type(want) or got != want:
        return [f"{path}: {got!r}, recorded {want!r}"]
    return []


def _recorded() -> dict[str, Any]:
    return json.loads(DATA.read_text())


@pytest.fixture(scope="module")
def recorded() -> dict[str, Any]:
    return _recorded()


def test_the_recording_covers_every_trial(recorded):
    from pie_deploy.simcheck.trial.spec import trial_id

    ids = [match_key(trial_id(s)) for s in identity_specs()]
    assert [match_key(k) for k in recorded] == ids
    reasons = {r["reason"] for r in recorded.values()}
    assert "completed" in reasons and len(reasons) > 1  # the levels point ends trials more than one way


def test_the_recordings_of_each_kind_of_processor_differ_in_the_pie_trials_only():
    """The blind trials' figures are the same on every kind recorded (MuJoCo and numpy give the same floats);
    only onnxruntime's PIE floats belong to the processor."""
    first = json.loads(DEFAULT_DATA.read_text())
    others = [json.loads(p.read_text()) for p in sorted(DATA_DIR.glob("result_identity_3f931ab_*.json"))]
    assert others, "no recording for a second kind of processor"
    from pie_deploy.simcheck.trial.spec import spec_from_id

    blind = [k for k in first if RECORDED_FILES.get(spec_from_id(k).policy_sha256) == BLIND_POLICY.name]
    assert len(blind) == 5
    for other in others:
        assert list(other) == list(first)
        assert all(other[k] == first[k] for k in blind)
        assert any(other[k] != first[k] for k in first if k not in blind)


@pytest.mark.parametrize("index", range(len(json.loads(DATA.read_text())) if DATA.exists() else 0))
def test_trial_result_is_the_recorded_one(index, recorded):
    from pie_deploy.simcheck.trial.run import run_trial

    spec = identity_specs()[index]
    result = run_trial(spec)
    want = {match_key(k): v for k, v in recorded.items()}[match_key(result.trial_id)]
    assert (result.outcome, result.reason) == (want["outcome"], want["reason"])
    assert _differences(without_policy_hash(figures(result)), without_policy_hash(want)) == []


def _record(path: Path) -> None:
    from pie_deploy.simcheck.trial.run import run_trial

    out = {}
    for spec in identity_specs():
        result = run_trial(spec)
        out[result.trial_id] = figures(result)
        print(result.trial_id[:60], result.outcome, result.reason, flush=True)
    path.write_text(json.dumps(out, indent=None, sort_keys=False) + "\n")


if __name__ == "__main__":
    if len(sys.argv) == 2 and sys.argv[1] == "--fingerprint":
        print(numerics_fingerprint())
        sys.exit(0)
    if len(sys.argv) != 3 or sys.argv[1] != "--record":
        sys.exit("usage: test_result_identity.py --record OUT.json | --fingerprint")
    _record(Path(sys.argv[2]))
