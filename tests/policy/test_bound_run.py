"""`BoundRun`: a session's outputs through an IOBinding are session.run's, bit for bit, call after call."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

from pie_deploy.policy.bound_run import BoundRun
from pie_deploy.policy.runner import session_options

POLICIES = Path(__file__).resolve().parents[2] / "policies"


def _session(name: str) -> ort.InferenceSession:
    return ort.InferenceSession(str(POLICIES / name), session_options(1), providers=["CPUExecutionProvider"])


def _feeds(session: ort.InferenceSession, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {
        i.name: rng.normal(size=[d if isinstance(d, int) else 1 for d in i.shape]).astype(np.float32)
        for i in session.get_inputs()
    }


@pytest.mark.parametrize("policy", ["lite3_blind_sim.onnx", "pie_sim.onnx"])
def test_outputs_are_session_runs_for_new_refilled_and_strided_inputs(policy: str):
    session = _session(policy)
    names = [o.name for o in session.get_outputs()]
    bound = BoundRun(session, names)
    rng = np.random.default_rng(7)
    feeds = _feeds(session, rng)
    kept = []
    for step in range(12):
        if step % 3 == 0:  # new arrays: bound anew
            feeds = _feeds(session, rng)
        elif step % 3 == 1:  # the same arrays refilled in place: read in place, no new binding
            for value in feeds.values():
                value[...] = rng.normal(size=value.shape)
        else:  # a strided view: copied when bound, so bound again next time
            name = next(iter(feeds))
            wide = np.zeros((*feeds[name].shape[:-1], 2 * feeds[name].shape[-1]), dtype=np.float32)
            wide[..., ::2] = rng.normal(size=feeds[name].shape)
            feeds = dict(feeds, **{name: wide[..., ::2]})
        expected = session.run(names, feeds)
        got = bound(feeds)
        assert len(got) == len(expected)
        for g, e in zip(got, expected):
            assert g.dtype == e.dtype and g.shape == e.shape
            assert np.array_equal(g, e), f"step {step}: an output differs from session.run's"
        kept.append(got)
        assert bound._outputs is not None, "after the first call the outputs come through the binding"
    # every call hands back arrays of its own: the next run does not overwrite what an earlier one returned
    assert not any(np.shares_memory(a, b) for a, b in zip(kept[-1], kept[-2]))
    assert not np.array_equal(kept[-1][0], kept[-2][0])
