"""PIE in torch and its ONNX export: parity with onnxruntime over 200-step sequences with the state carried,
the reference file reproduced byte for byte, checkpoints loaded by name, and the export verb's refusals."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from pie_deploy.errors import CheckFailed, UserError  # noqa: E402
from pie_deploy.policy import export as ex  # noqa: E402
from pie_deploy.policy.net_config import PieConfig  # noqa: E402
from pie_deploy.policy.pie_net import GRU, STATE_DICT_LAYOUT, PieModel  # noqa: E402
from pie_deploy.policy.runner import PolicyRunner  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """Per-step tensors are small: on a shared machine extra torch threads only contend."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def reference():
    """(model, card, proto) of the untrained reference PIE, seed 0."""
    return ex.export_reference("pie", seed=0)


def test_export_parity_200_steps_state_carried(reference):
    model, card, proto = reference
    worst = ex.parity_check(model, proto, card, steps=200, sequences=2, seed=7)
    assert worst <= ex.PARITY_TOLERANCE
    print(f"largest action difference torch vs onnxruntime over 2 x 200 steps: {worst:.3g}")


def test_reference_file_is_reproduced_by_the_exporter(reference):
    _, card, proto = reference
    assert ex.model_bytes(proto) == (ROOT / "policies" / "pie_reference.onnx").read_bytes()
    assert card.trained is False and (ROOT / "policies" / "pie_reference.onnx").stat().st_size < 5_000_000


def test_graph_contract_of_the_export(reference):
    model, card, proto = reference
    inputs = {i.name: [d.dim_value for d in i.type.tensor_type.shape.dim] for i in proto.graph.input}
    assert inputs == {"proprio_history": [1, 10, 45], "depth": [1, 2, 58, 87], "h_in": [1, 1, 256]}
    outputs = [o.name for o in proto.graph.output]
    assert outputs == ["action", "h_out", "v_hat", "foot_clearance", "height_map", "next_obs", "z"]
    assert proto.opset_import[0].version >= 17
    assert card.model == PieConfig().to_dict() and card.io.depth_features == ex.VISUAL_TOKENS
    assert any(ex.VISUAL_TOKENS in node.output for node in proto.graph.node)
    n_torch = sum(p.numel() for p in model.parameters())
    assert 0.9e6 < n_torch < 1.1e6


def test_runner_matches_torch_step_by_step(reference):
    """The runner (carved graph, features reused between frames) against torch running the whole network."""
    model, card, _ = reference
    runner = PolicyRunner.load(ROOT / "policies" / "pie_reference.onnx")
    rng = np.random.default_rng(5)
    h = torch.zeros(model.cfg.recurrent_shape)
    with torch.no_grad():
        for t in range(40):
            proprio = rng.standard_normal(card.proprio_input_shape).astype(np.float32)
            if t % 5 == 0:
                depth = rng.uniform(-0.5, 0.5, card.depth.input_shape).astype(np.float32)
            out = runner.step(proprio, depth if t % 5 == 0 else None, depth_changed=t % 5 == 0)
            ref = model(torch.from_numpy(proprio), torch.from_numpy(depth), h)
            h = ref[1]
            np.testing.assert_allclose(out.action, ref[0].numpy()[0], atol=1e-5)
            np.testing.assert_allclose(out.estimates["height_map"], ref[4].numpy()[0], atol=1e-5)


def test_gru_follows_nn_gru_layout_and_maths():
    torch.manual_seed(0)
    ours, theirs = GRU(20, 8), torch.nn.GRU(20, 8)
    theirs.load_state_dict(ours.state_dict())  # same names, same shapes
    x = torch.randn(6, 1, 20)
    h = torch.randn(1, 1, 8)
    seq, h_theirs = theirs(x, h)
    for t in range(6):
        out, h = ours(x[t], h)
        torch.testing.assert_close(out, seq[t])
    torch.testing.assert_close(h, h_theirs)


def test_the_cnns_inference_form_is_its_forward():
    """`DepthEncoder.forward_inference` (the training rollout's, ELU in place) gives `forward`'s tokens to float
    rounding, channels-last input included, and leaves its input as it was."""
    torch.manual_seed(2)
    model = PieModel(PieConfig()).eval()
    depth = torch.rand(9, 2, 58, 87) * 2.0 - 1.0
    with torch.inference_mode():
        want = model.visual_tokens(depth)
        for x in (depth.clone(), depth.contiguous(memory_format=torch.channels_last)):
            torch.testing.assert_close(model.depth.forward_inference(x), want, rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(x, depth)


def test_deployment_uses_the_vae_mean_and_o_t_is_the_newest_row():
    torch.manual_seed(1)
    model = PieModel(PieConfig()).eval()
    proprio, depth, h = torch.randn(1, 10, 45), torch.randn(1, 2, 58, 87), torch.zeros(1, 1, 256)
    with torch.no_grad():
        est = model.estimate(proprio, model.visual_tokens(depth), h)
        outs = model(proprio, depth, h)
        torch.testing.assert_close(outs[PieModel.OUTPUTS.index("z")], est["z"])
        g, _ = model.gru(
            model.encoder(torch.cat([model.proprio(proprio), model.visual_tokens(depth)], 1)).flatten(1), h
        )
        torch.testing.assert_close(est["z"], model.heads.z_mean(g))
        assert est["z_logvar"].shape == (1, 16)
        changed = proprio.clone()
        changed[:, -1, 0] += 1.0  # o_t feeds the actor directly, so the action moves even with estimates held
        a1 = model.actor(torch.cat([changed[:, -1], est["v_hat"], est["foot_clearance"], est["z_m"], est["z"]], 1))
        a0 = model.actor(torch.cat([proprio[:, -1], est["v_hat"], est["foot_clearance"], est["z_m"], est["z"]], 1))
        torch.testing.assert_close(a0, outs[0])
        assert not torch.allclose(a0, a1)


def test_state_dict_layout_is_documented():
    model = PieModel(PieConfig())
    prefixes = {key.split(".")[0] for key in model.state_dict()}
    assert prefixes == set(STATE_DICT_LAYOUT)
    assert {"gru.weight_ih_l0", "gru.weight_hh_l0", "gru.bias_ih_l0", "gru.bias_hh_l0"} <= set(model.state_dict())


def test_adapt_state_dict_renames_longest_prefix_first():
    state = {"estimator.gru.w": 1, "estimator.cnn.c": 2, "actor.x": 3}
    out = ex.adapt_state_dict(state, {"estimator.": "", "estimator.cnn.": "depth."})
    assert out == {"gru.w": 1, "depth.c": 2, "actor.x": 3}


def test_checkpoint_export_with_key_map(tmp_path: Path):
    """A 'foreign' checkpoint (keys under other prefixes, rsl_rl-style wrapper) exports with --key-map."""
    card = ex.resolve_export_card("pie", None, trained=True)
    model = ex.build_model(card, seed=3)
    foreign = {f"estimator.{k}": v for k, v in model.state_dict().items()}
    torch.save({"model_state_dict": foreign, "iter": 100}, tmp_path / "run.pt")
    (tmp_path / "map.yaml").write_text("'estimator.': ''\n")
    out = tmp_path / "trained.onnx"
    report = ex.run_export(out, tmp_path / "run.pt", key_map=tmp_path / "map.yaml", steps=20, sequences=1)
    assert report.card.trained is True and report.parity_max_abs <= ex.PARITY_TOLERANCE
    runner = PolicyRunner.load(out)
    rng = np.random.default_rng(0)
    proprio = rng.standard_normal((1, 10, 45)).astype(np.float32)
    depth = rng.uniform(-0.5, 0.5, (1, 2, 58, 87)).astype(np.float32)
    with torch.no_grad():
        expected = model(torch.from_numpy(proprio), torch.from_numpy(depth), torch.zeros(1, 1, 256))[0][0].numpy()
    np.testing.assert_allclose(runner.step(proprio, depth).action, expected, atol=1e-5)
    # without the key map every key is unexpected: refused by name, nothing written
    with pytest.raises(UserError, match=r"missing key 'actor\.0\.bias' \(75 missing"):
        ex.run_export(tmp_path / "x.onnx", tmp_path / "run.pt")
    assert not (tmp_path / "x.onnx").exists()


def test_checkpoint_with_wrong_shape_is_refused_by_key(tmp_path: Path):
    card = ex.resolve_export_card("mlp", None, trained=True)
    state = ex.build_model(card).state_dict()
    state["actor.0.weight"] = torch.zeros(7, 45)
    torch.save(state, tmp_path / "bad.pt")
    with pytest.raises(UserError, match=r"actor\.0\.weight: shape \[7, 45\]"):
        ex.run_export(tmp_path / "bad.onnx", tmp_path / "bad.pt", kind="mlp")
    (tmp_path / "junk.pt").write_bytes(b"junk")
    with pytest.raises(UserError, match="not a readable torch checkpoint"):
        ex.run_export(tmp_path / "bad.onnx", tmp_path / "junk.pt", kind="mlp")


def test_parity_failure_fails_the_check_and_writes_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setattr(ex, "parity_errors", lambda *a, **k: (1e-3, 0.5))
    with pytest.raises(CheckFailed, match=r"largest action difference 0\.001"):
        ex.run_export(tmp_path / "p.onnx", kind="mlp")
    assert not (tmp_path / "p.onnx").exists()


def test_card_sizes_drive_the_network(tmp_path: Path):
    """A card with other sizes (history 5, 48x64 depth, GRU 64, z 8) exports a graph of those sizes."""
    (tmp_path / "small.yaml").write_text(
        "name: small\nobservation: {history_length: 5}\ndepth: {height: 48, width: 64}\n"
        "model: {gru_hidden: 64, z_dim: 8, cnn_channels: [8, 16], cnn_kernels: [3, 3]}\n"
    )
    out = tmp_path / "small.onnx"
    report = ex.run_export(out, card_yaml=tmp_path / "small.yaml", steps=20, sequences=1)
    assert report.card.io.recurrent_shape == [1, 1, 64]
    runner = PolicyRunner.load(out)
    shapes = {name: shape for name, shape, _ in runner.graph_inputs()}
    assert shapes == {"proprio_history": [1, 5, 45], "depth": [1, 2, 48, 64], "h_in": [1, 1, 64]}
    out_step = runner.step(np.zeros((1, 5, 45), np.float32), np.zeros((1, 2, 48, 64), np.float32))
    assert out_step.estimates["z"].shape == (8,)


def test_export_verb_without_torch_is_one_line(monkeypatch: pytest.MonkeyPatch, tmp_path: Path):
    from pie_deploy.commands.export import export_command

    monkeypatch.setitem(sys.modules, "torch", None)
    for name in [m for m in sys.modules if m in ("pie_deploy.policy.export", "pie_deploy.policy.pie_net")]:
        monkeypatch.delitem(sys.modules, name)
    with pytest.raises(UserError, match=r"export needs torch \(torch is missing\)"):
        export_command(None, tmp_path / "p.onnx", None, "pie", 0, None, 200)


def test_export_verb_end_to_end(tmp_path: Path):
    from typer.testing import CliRunner

    from pie_deploy.cli import app

    out = tmp_path / "blind.onnx"
    result = CliRunner().invoke(app, ["export", "--kind", "mlp", "--steps", "50", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "UNTRAINED" in result.output and "largest action difference" in result.output
    assert out.read_bytes() == (ROOT / "policies" / "blind_reference.onnx").read_bytes()
