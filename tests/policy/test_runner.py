"""PolicyRunner: the reference PIE and blind policies run; depth-feature reuse equals the whole graph; the
runner refuses broken files, missing cards, card/graph disagreements and unknown joints in one line each."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import yaml
from onnx import TensorProto, helper, numpy_helper

from pie_deploy.errors import ConfigError, UserError
from pie_deploy.policy.card import ESTIMATE_NAMES, METADATA_KEY, card_from_dict, vendor_blind_card_dict
from pie_deploy.policy.runner import PolicyRunner, embedded_card_json, read_onnx, session_options
from tests.support.cards import set_path

ROOT = Path(__file__).resolve().parents[2]
PIE_PATH = ROOT / "policies" / "pie_reference.onnx"
BLIND_PATH = ROOT / "policies" / "blind_reference.onnx"


@pytest.fixture(scope="module")
def pie_model() -> onnx.ModelProto:
    return read_onnx(PIE_PATH)


@pytest.fixture(scope="module")
def pie_card_dict(pie_model: onnx.ModelProto) -> dict[str, Any]:
    text = embedded_card_json(pie_model)
    assert text is not None
    return json.loads(text)


@pytest.fixture(scope="module")
def pie_runner() -> PolicyRunner:
    return PolicyRunner.load(PIE_PATH)


def random_inputs(card, steps: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [
        (
            rng.standard_normal(card.proprio_input_shape).astype(np.float32),
            rng.uniform(-0.5, 0.5, card.depth.input_shape).astype(np.float32),
        )
        for _ in range(steps)
    ]


# ---- blind MLPs made here with onnx.helper -----------------------------------------------------------------


def make_mlp(
    in_shape: list[int], *, input_name: str = "obs", output_name: str = "actions", seed: int = 0, **extra_inputs
) -> tuple[onnx.ModelProto, list[np.ndarray]]:
    """A 2-layer tanh MLP over the flattened input -> [1, 12]; returns the model and its weights."""
    rng = np.random.default_rng(seed)
    n_in = int(np.prod(in_shape[1:]))
    weights = [
        rng.standard_normal((n_in, 32)).astype(np.float32) * 0.2,
        rng.standard_normal(32).astype(np.float32) * 0.1,
        rng.standard_normal((32, 12)).astype(np.float32) * 0.2,
        rng.standard_normal(12).astype(np.float32) * 0.1,
    ]
    inits = [numpy_helper.from_array(w, n) for w, n in zip(weights, ("w1", "b1", "w2", "b2"))]
    inits.append(numpy_helper.from_array(np.array([1, n_in], dtype=np.int64), "flat_shape"))
    nodes = [
        helper.make_node("Reshape", [input_name, "flat_shape"], ["x"]),
        helper.make_node("MatMul", ["x", "w1"], ["h1"]),
        helper.make_node("Add", ["h1", "b1"], ["h2"]),
        helper.make_node("Tanh", ["h2"], ["h3"]),
        helper.make_node("MatMul", ["h3", "w2"], ["h4"]),
        helper.make_node("Add", ["h4", "b2"], [output_name]),
    ]
    dtype = extra_inputs.pop("dtype", TensorProto.FLOAT)
    inputs = [helper.make_tensor_value_info(input_name, dtype, in_shape)]
    inputs += [helper.make_tensor_value_info(name, TensorProto.FLOAT, shape) for name, shape in extra_inputs.items()]
    graph = helper.make_graph(
        nodes, "blind", inputs, [helper.make_tensor_value_info(output_name, TensorProto.FLOAT, [1, 12])], inits
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 9
    return model, weights


def mlp_reference(weights: list[np.ndarray], x: np.ndarray) -> np.ndarray:
    w1, b1, w2, b2 = weights
    return np.tanh(x.reshape(1, -1) @ w1 + b1) @ w2 + b2


def write(model: onnx.ModelProto, path: Path) -> Path:
    onnx.save_model(model, str(path))
    return path


def write_card(data: dict[str, Any], path: Path) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


def test_blind_mlp_with_yaml_card_runs_through_the_runner(tmp_path: Path):
    model, weights = make_mlp([1, 45])
    policy = write(model, tmp_path / "vendor_like.onnx")
    card = write_card(vendor_blind_card_dict(), tmp_path / "vendor_like.yaml")
    runner = PolicyRunner.load(policy, card_yaml=card)
    assert runner.card.kind == "mlp" and not runner.uses_depth and runner.recurrent_state is None
    rng = np.random.default_rng(1)
    for _ in range(20):
        obs = rng.standard_normal((1, 45)).astype(np.float32)
        out = runner.step(obs)
        assert out.action.shape == (12,) and out.action.dtype == np.float32
        np.testing.assert_allclose(out.action, mlp_reference(weights, obs)[0], rtol=1e-5, atol=1e-6)
        assert out.estimates == {} and out.latency_s > 0


def test_blind_history_policy_flat_layout(tmp_path: Path):
    model, weights = make_mlp([1, 5 * 45], input_name="proprio_history")
    data = vendor_blind_card_dict()
    data.update(kind="mlp_history", io={"proprio": "proprio_history", "action": "actions", "proprio_layout": "flat"})
    data["observation"]["history_length"] = 5
    runner = PolicyRunner.load(write(model, tmp_path / "h.onnx"), card_yaml=write_card(data, tmp_path / "h.yaml"))
    x = np.random.default_rng(2).standard_normal((1, 225)).astype(np.float32)
    np.testing.assert_allclose(runner.step(x).action, mlp_reference(weights, x)[0], rtol=1e-5, atol=1e-6)


def test_reference_blind_policy_carries_its_card():
    runner = PolicyRunner.load(BLIND_PATH)
    assert runner.card.trained is False and "UNTRAINED" in runner.card.description
    assert runner.card.io.proprio == "obs" and runner.card.io.action == "actions"
    assert runner.step(np.zeros((1, 45), np.float32)).action.shape == (12,)


# ---- the reference PIE ----------------------------------------------------------------------------------------


def test_reference_pie_outputs_and_card(pie_runner: PolicyRunner):
    card = pie_runner.card
    assert card.kind == "pie" and card.trained is False and "UNTRAINED" in card.description
    assert pie_runner.reuses_depth_features
    proprio, depth = random_inputs(card, 1)[0]
    out = pie_runner.step(proprio, depth)
    pie_runner.reset()
    assert out.action.shape == (12,) and out.action.dtype == np.float32
    assert set(out.estimates) == set(ESTIMATE_NAMES)
    sizes = {k: v.shape[0] for k, v in out.estimates.items()}
    assert sizes == {"v_hat": 3, "foot_clearance": 4, "height_map": 187, "next_obs": 45, "z": 16}
    assert pie_runner.sdk_index == list(range(12))  # policy order is SDK order for the Lite3 reference


def test_recurrent_state_is_carried_and_reset(pie_runner: PolicyRunner):
    proprio, depth = random_inputs(pie_runner.card, 1, seed=3)[0]
    pie_runner.reset()
    first = pie_runner.step(proprio, depth).action
    assert np.any(pie_runner.recurrent_state != 0)
    second = pie_runner.step(proprio, depth).action
    assert not np.array_equal(first, second), "same input, different state: the action must differ"
    pie_runner.reset()
    assert not np.any(pie_runner.recurrent_state)
    np.testing.assert_array_equal(pie_runner.step(proprio, depth).action, first)
    pie_runner.reset()


def test_depth_feature_reuse_equals_whole_graph_every_step(pie_runner: PolicyRunner):
    """Depth at 10 Hz, policy at 50 Hz: the carved runner equals a bare session over the whole file each step."""
    card = pie_runner.card
    io = card.io
    bare = ort.InferenceSession(str(PIE_PATH), session_options(1), providers=["CPUExecutionProvider"])
    whole = PolicyRunner.load(PIE_PATH, reuse_depth_features=False)
    assert not whole.reuses_depth_features
    names = [io.action, io.recurrent_out, *io.estimates.values()]
    h = np.zeros(io.recurrent_shape, np.float32)
    pie_runner.reset()
    frame = None
    for t, (proprio, depth) in enumerate(random_inputs(card, 60, seed=4)):
        changed = t % 5 == 0
        if changed:
            frame = depth
        # the carved runner gets a *different* array when the frame did not change: it must not be used
        got = pie_runner.step(proprio, depth if changed else depth * 0 + 9, depth_changed=changed)
        ref_whole = whole.step(proprio, frame)
        outs = bare.run(names, {io.proprio: proprio, io.depth: frame, io.recurrent_in: h})
        h = outs[1]
        np.testing.assert_array_equal(got.action, outs[0].reshape(-1))
        np.testing.assert_array_equal(ref_whole.action, outs[0].reshape(-1))
        for i, name in enumerate(io.estimates):
            np.testing.assert_array_equal(got.estimates[name], outs[2 + i].reshape(-1))
    np.testing.assert_array_equal(pie_runner.recurrent_state, h)
    pie_runner.reset()


def test_prefetched_depth_features_give_the_same_steps(pie_runner: PolicyRunner):
    """Depth features computed ahead (`prefetch_depth`, a period before the frame's step) give every step the
    floats of a runner that computes them in the step; a prefetch of other values is not used."""
    card = pie_runner.card
    inputs = random_inputs(card, 60, seed=6)
    frames = [depth for t, (_, depth) in enumerate(inputs) if t % 5 == 0]
    plain = PolicyRunner.load(PIE_PATH)
    pie_runner.reset()
    calls = []
    run_depth = pie_runner._run_depth
    pie_runner._run_depth = lambda feeds: calls.append(1) or run_depth(feeds)  # counts the depth part's runs
    try:
        for t, (proprio, depth) in enumerate(inputs):
            changed = t % 5 == 0
            k = t // 5
            if t % 5 == 1 and k + 1 < len(frames):
                # the next frame's stack ahead; every third a wrong one (a stack that moved otherwise)
                ahead = frames[k + 1] if k % 3 else frames[k + 1] + np.float32(0.25)
                assert pie_runner.prefetch_depth(ahead)
            got = pie_runner.step(proprio, depth if changed else None, depth_changed=changed)
            ref = plain.step(proprio, depth if changed else None, depth_changed=changed)
            np.testing.assert_array_equal(got.action, ref.action)
            for name in ref.estimates:
                np.testing.assert_array_equal(got.estimates[name], ref.estimates[name])
    finally:
        pie_runner._run_depth = run_depth
    # 12 frames: the first computed in its step; of the 11 prefetches the 4 wrong ones are recomputed there
    assert len(calls) == 1 + 11 + 4
    np.testing.assert_array_equal(pie_runner.recurrent_state, plain.recurrent_state)
    with pytest.raises(ValueError, match="depth must be float32"):
        pie_runner.prefetch_depth(frames[0][:, :1])
    pie_runner.reset()
    assert not PolicyRunner.load(PIE_PATH, reuse_depth_features=False).prefetch_depth(frames[0])


def test_step_refuses_wrong_inputs(pie_runner: PolicyRunner):
    proprio, depth = random_inputs(pie_runner.card, 1)[0]
    pie_runner.reset()
    with pytest.raises(ValueError, match="first step needs depth"):
        pie_runner.step(proprio, None, depth_changed=False)
    with pytest.raises(ValueError, match="no depth was given"):
        pie_runner.step(proprio, None)
    with pytest.raises(ValueError, match="proprio must be float32"):
        pie_runner.step(proprio.astype(np.float64), depth)
    with pytest.raises(ValueError, match="depth must be float32"):
        pie_runner.step(proprio, depth[:, :1])
    pie_runner.reset()


# ---- refusals: files --------------------------------------------------------------------------------------


def _one_line(exc: BaseException) -> str:
    message = str(exc)
    assert message and "\n" not in message
    return message


@pytest.mark.parametrize("fraction", [0.0005, 0.1, 0.5, 0.9, 0.9999])
def test_truncated_file_is_refused(tmp_path: Path, fraction: float):
    data = PIE_PATH.read_bytes()
    path = tmp_path / "cut.onnx"
    path.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(UserError) as info:
        PolicyRunner.load(path)
    assert str(path) in _one_line(info.value)


@pytest.mark.parametrize(
    "content", [b"", b"not a model, just text\n", bytes(range(256)) * 8, b"\x08\x07\x12\x03pie"], ids=str
)
def test_non_onnx_file_is_refused(tmp_path: Path, content: bytes):
    path = tmp_path / "policy.onnx"
    path.write_bytes(content)
    with pytest.raises(UserError) as info:
        PolicyRunner.load(path)
    assert "ONNX" in _one_line(info.value)


def test_missing_file_is_refused(tmp_path: Path):
    with pytest.raises(UserError, match="not found"):
        PolicyRunner.load(tmp_path / "nope.onnx")


def test_file_without_card_needs_a_yaml_card(tmp_path: Path):
    model, _ = make_mlp([1, 45])
    path = write(model, tmp_path / "bare.onnx")
    with pytest.raises(UserError) as info:
        PolicyRunner.load(path)
    assert "--card" in _one_line(info.value) and METADATA_KEY in str(info.value)
    assert PolicyRunner.load(path, card_yaml=write_card(vendor_blind_card_dict(), tmp_path / "c.yaml"))


def test_yaml_card_overrides_the_embedded_one(tmp_path: Path):
    override = write_card({"control": {"kp": 22.0}}, tmp_path / "o.yaml")
    runner = PolicyRunner.load(BLIND_PATH, card_yaml=override)
    assert runner.card.control.kp == 22.0 and runner.card.name == "lite3-blind-reference-untrained"
    assert runner.source == str(override)


# ---- refusals: the card disagrees with the graph or the robot ---------------------------------------------

# (field named in the message, path in the card, value) applied to the reference PIE's embedded card
PIE_MISMATCHES: list[tuple[str, str, Any]] = [
    ("io.proprio", "io.proprio", "obs_history"),
    ("io.depth", "io.depth", "image"),
    ("io.recurrent_in", "io.recurrent_in", "hidden"),
    ("io.recurrent_out", "io.recurrent_out", "hidden_next"),
    ("io.recurrent_shape", "io.recurrent_shape", [1, 1, 128]),
    ("model.gru_hidden", "model.gru_hidden", 128),
    ("io.action", "io.action", "act"),
    ("io.estimates.v_hat", "io.estimates.v_hat", "velocity"),
    ("io.estimates.foot_clearance", "io.estimates.foot_clearance", "v_hat"),
    ("height_map", "height_map.x_range", [-1.0, 1.0]),
    ("observation.terms", "observation.terms", [{"name": "base_ang_vel"}, {"name": "joint_pos"}]),
    ("observation.history_length", "observation.history_length", 5),
    ("depth.stack", "depth.stack", 3),
    ("depth.height", "depth.height", 60),
    ("depth.width", "depth.width", 80),
    ("model.z_dim", "model.z_dim", 8),
    ("io.depth_features", "io.depth_features", "tokens"),
    ("io.proprio_layout", "io.proprio_layout", "flat"),
    ("joint_names[0]", "joint_names[0]", "FL_HipZ_joint"),
    ("joint_names[1]", "joint_names[1]", "FL_HipX"),
]


@pytest.mark.parametrize(("named", "path", "value"), PIE_MISMATCHES, ids=[m[0] for m in PIE_MISMATCHES])
def test_card_graph_disagreement_names_the_field(
    pie_model: onnx.ModelProto, pie_card_dict: dict[str, Any], named: str, path: str, value: Any
):
    data = copy.deepcopy(pie_card_dict)
    set_path(data, path, value)
    card = card_from_dict(data, "card.yaml")
    with pytest.raises(ConfigError) as info:
        PolicyRunner(pie_model, card, "card.yaml")
    assert _one_line(info.value).startswith(f"card.yaml: {named}:"), str(info.value)


def test_pie_mismatch_through_load_names_the_yaml(tmp_path: Path):
    override = write_card({"depth": {"width": 80}}, tmp_path / "wrong.yaml")
    with pytest.raises(ConfigError, match=r"wrong\.yaml: depth\.width: graph input 'depth' has shape"):
        PolicyRunner.load(PIE_PATH, card_yaml=override)


def _blind_card(**changes: Any) -> Any:
    data = vendor_blind_card_dict()
    for path, value in changes.items():
        set_path(data, path.replace("__", "."), value)
    return card_from_dict(data, "card.yaml")


@pytest.mark.parametrize(
    ("named", "model_kwargs", "card_changes"),
    [
        ("io.proprio", {"dtype": TensorProto.DOUBLE}, {}),
        ("kind", {}, {"kind": "mlp_history"}),
        ("observation.terms", {}, {"observation__terms": [{"name": "joint_pos"}]}),
        ("observation.history_length", {}, {"observation__history_length": 3, "io__proprio_layout": "flat"}),
        ("io.depth", {"depth": [1, 2, 58, 87]}, {}),
        ("io", {"mystery": [1, 3]}, {}),
        ("io.estimates.v_hat", {}, {"io__estimates": {"v_hat": "v_hat"}}),
    ],
    ids=lambda v: v if isinstance(v, str) else None,
)
def test_blind_card_graph_disagreement_names_the_field(named: str, model_kwargs: dict, card_changes: dict):
    model, _ = make_mlp([1, 45], **model_kwargs)
    with pytest.raises(ConfigError) as info:
        PolicyRunner(model, _blind_card(**card_changes), "card.yaml")
    assert _one_line(info.value).startswith(f"card.yaml: {named}:"), str(info.value)


# ---- the inspect verb -------------------------------------------------------------------------------------


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pie_deploy", *args], capture_output=True, text=True, timeout=120, cwd=ROOT
    )


def test_inspect_reports_card_io_parameters_latency():
    result = _cli("inspect", "--policy", str(PIE_PATH), "--runs", "30", "--json")
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    assert [i["name"] for i in info["inputs"]] == ["proprio_history", "depth", "h_in"]
    assert {"name": "h_in", "shape": [1, 1, 256], "dtype": "float32"} in info["inputs"]
    assert [o["name"] for o in info["outputs"]][:2] == ["action", "h_out"]
    assert 500_000 < info["parameters"] < 2_000_000
    lat = info["latency"]["depth_every_5_steps"]
    assert 0 < lat["p50_ms"] <= lat["p99_ms"]
    assert info["card"]["trained"] is False


def test_inspect_refuses_a_broken_file_in_one_line(tmp_path: Path):
    bad = tmp_path / "broken.onnx"
    bad.write_bytes(PIE_PATH.read_bytes()[:1000])
    result = _cli("inspect", "--policy", str(bad))
    assert result.returncode == 2
    assert (
        result.stderr.strip().count("\n") == 0 and "broken.onnx" in result.stderr and "Traceback" not in result.stderr
    )


def test_runner_and_inspect_do_not_need_torch():
    """The robot has onnxruntime only: the runner, the card check and the inspect verb must not import torch."""
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "import pie_deploy.policy.runner, pie_deploy.policy.card_check, pie_deploy.commands.inspect\n"
        "import pie_deploy.policy.net_config\n"
        "from pie_deploy.policy.runner import PolicyRunner\n"
        "PolicyRunner.load('policies/pie_reference.onnx')\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert result.returncode == 0, result.stderr


def test_a_flipped_weight_bit_is_refused_in_one_line(tmp_path):
    from pie_deploy.policy.runner import weights_sha256

    src = ROOT / "policies" / "blind_reference.onnx"
    model = read_onnx(src)
    card = PolicyRunner.load(src).card
    assert card.card_version == 3 and card.weights_sha256 == weights_sha256(model)
    init = max(model.graph.initializer, key=lambda t: len(t.raw_data) or numpy_helper.to_array(t).size)
    array = numpy_helper.to_array(init).copy()
    array.view(np.uint32).flat[0] ^= 1 << 3  # one bit of one weight
    init.CopyFrom(numpy_helper.from_array(array, init.name))
    bad = tmp_path / "flipped.onnx"
    onnx.save(model, bad)
    with pytest.raises(UserError, match="weights do not match the card's weights_sha256") as exc:
        PolicyRunner.load(bad)
    assert "\n" not in str(exc.value) and str(bad) in str(exc.value)


def test_weights_sha256_needs_card_version_2_and_hex():
    data = vendor_blind_card_dict()
    with pytest.raises(ConfigError, match="weights_sha256"):
        card_from_dict({**data, "card_version": 1, "weights_sha256": "0" * 64})
    with pytest.raises(ConfigError, match="weights_sha256"):
        card_from_dict({**data, "card_version": 2, "weights_sha256": "xyz"})
    assert card_from_dict({**data, "card_version": 2, "weights_sha256": "a" * 64}).weights_sha256 == "a" * 64
