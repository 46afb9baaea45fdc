"""Trial specs and their ids: round trip, policy hash, damaged ids."""

from __future__ import annotations

from dataclasses import replace

import pytest

from hal.sim.camera import CameraErrors
from hal.sim.randomisation import draw
from pie_deploy.errors import UserError
from pie_deploy.simcheck.trial.spec import spec_from_id, trial_id
from tests.support.trials import make_spec as _spec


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
