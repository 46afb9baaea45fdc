"""The conformance reference (``scripts/reference_runner.py``: numpy, onnxruntime, OpenCV and the card only) against
the tool, open loop on a recorded run's raw inputs: the action and the guarded joint target at every step."""

from __future__ import annotations

import copy
import dataclasses
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from hal.sim.camera import SimDepthCamera
from hal.sim.robot import SimRobot
from pie_deploy.config.profile import load_profile
from pie_deploy.control.depth import DepthStack
from pie_deploy.control.policy_step import PolicyStep
from pie_deploy.control.safety import GuardLimits, guard
from pie_deploy.policy.card import card_from_dict
from pie_deploy.policy.runner import PolicyRunner, read_onnx

ROOT = Path(__file__).resolve().parents[2]
PROFILE = load_profile()
STEPS = 60


def _reference_module():
    spec = importlib.util.spec_from_file_location("reference_runner", ROOT / "scripts" / "reference_runner.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["reference_runner"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


REF = _reference_module()


def record(path: Path, card_dict: dict, profile=PROFILE):
    """Run the tool (PolicyStep, DepthStack, guard) on the simulated robot; returns the raw inputs of each period
    with the tool's action and guarded target, up to the first period the guard faults in (a fault's damping is the
    deployment's state machine, which a runner from the card alone does not reproduce: a mutated card can make a
    policy thrash its joints past their speed limit)."""
    card = card_from_dict(card_dict)
    runner = PolicyRunner(read_onnx(path), card, str(path), profile=profile)
    period = card.control.period_s
    travel = card.guard is not None and card.guard.travel_check
    limits = GuardLimits.from_profile(profile, period, card.control.max_target_step, travel)
    step = PolicyStep(runner, card, profile, limits)
    step.reset()
    robot = SimRobot(profile, control_dt=period)
    camera = stack = None
    if card.depth is not None:
        d = card.depth
        camera = SimDepthCamera(robot, width=d.source_width, height=d.source_height, rate_hz=d.rate_hz)
        camera.connect()
        stack = DepthStack(d)
    prev, rows = None, []
    command = np.array([0.5, 0.0, 0.1])
    for _ in range(STEPS):
        state = robot.read_state().copy()
        frame = camera.latest() if camera is not None else None
        din = stack.update(frame, state.stamp) if stack is not None else None
        out = step(state, command, din.array if din else None, din.changed if din else True)
        res = guard(limits, state, state.stamp, out.q_sdk, step.kp_sdk, step.kd_sdk, prev, over_travel=True)
        if res.fault is not None:
            break
        raw = REF.Raw(state.q.copy(), state.dq.copy(), state.imu.rpy.copy(), state.imu.gyro.copy(),
                      state.imu.acc.copy(), command.copy(), None if prev is None else prev.copy(), state.stamp,
                      None if frame is None else frame.depth.copy(), -1.0 if frame is None else frame.stamp,
                      -1 if frame is None else frame.index)  # fmt: skip
        rows.append((raw, out.action.copy(), res.command.q.copy()))
        robot.send(res.command)
        prev = res.command.q.copy()
    return rows


def embedded(name: str) -> dict:
    import onnx

    meta = {p.key: p.value for p in onnx.load(ROOT / "policies" / name).metadata_props}
    return json.loads(meta["pie_deploy.card"])


def agree(path: Path, card_dict: dict, profile=PROFILE) -> tuple[float, float]:
    rows = record(path, card_dict, profile)
    assert len(rows) >= STEPS // 2, f"the guard faulted after {len(rows)} periods: too few to compare"
    ref = REF.ReferenceRunner(str(path), card=card_dict)
    worst_a = worst_t = 0.0
    for raw, action, target in rows:
        a, t = ref.step(raw)
        worst_a = max(worst_a, float(np.max(np.abs(a - action))))
        worst_t = max(worst_t, float(np.max(np.abs(t - target))))
    return worst_a, worst_t


@pytest.mark.parametrize("name", ["lite3_blind_sim.onnx", "pie_sim.onnx", "blind_reference.onnx", "pie_reference.onnx"])
def test_reference_agrees_with_the_tool_at_every_step(name: str):
    worst_a, worst_t = agree(ROOT / "policies" / name, embedded(name))
    print(f"{name}: largest action difference {worst_a:.2g}, guarded target {worst_t:.2g}")
    assert worst_a <= 1e-5 and worst_t <= 1e-5


MUTATIONS = [
    ("pie_sim.onnx", "depth.far", 1.5),
    ("pie_sim.onnx", "depth.camera.no_return", 2.0),
    ("pie_sim.onnx", "depth.camera.max_range", 1.2),
    ("pie_sim.onnx", "depth.delay_frames", 0),
    ("pie_sim.onnx", "observation.history_order", "newest_first"),
    ("lite3_blind_sim.onnx", "observation.terms.4.scale", 0.1),
    ("lite3_blind_sim.onnx", "guard.torque_limit", [8.0] * 12),
]


def mutate(card: dict, path: str, value) -> dict:
    """A copy of ``card`` with the field at the dotted ``path`` (list indices as numbers) set to ``value``."""
    out = copy.deepcopy(card)
    node = out
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[int(k)] if k.isdigit() else node[k]
    node[keys[-1]] = value
    return out


@pytest.mark.parametrize(("name", "path", "value"), MUTATIONS, ids=[m[1] for m in MUTATIONS])
def test_a_mutated_card_changes_tool_and_reference_alike(name: str, path: str, value):
    """Each field changed in turn: the tool's outputs move, and the reference (reading only the card) follows."""
    base = embedded(name)
    mutated = mutate(base, path, value)
    keys = path.split(".")
    profile = PROFILE
    if keys[-1] == "torque_limit":  # the deployment's limit is the robot's: a robot with weaker motors, and a card
        profile = dataclasses.replace(PROFILE, joints=dataclasses.replace(PROFILE.joints, torque_limit=value))
    worst_a, worst_t = agree(ROOT / "policies" / name, mutated, profile)
    assert worst_a <= 1e-5 and worst_t <= 1e-5
    before = record(ROOT / "policies" / name, base)
    after = record(ROOT / "policies" / name, mutated, profile)
    moved = max(float(np.max(np.abs(b[1] - a[1]))) for b, a in zip(before, after))
    assert moved > 1e-4, f"mutating {path} did not change the tool's actions"


@pytest.mark.parametrize("name", ["lite3-rl-sar-history", "lite3-isaac-lab", "lite3-dreamwaq"])
def test_reference_agrees_on_the_worked_cards(name: str, tmp_path: Path):
    """The worked cards' layouts (index list, term-major with per-term lengths, a repeated frame) in the reference
    too; the rl_sar card names no guard, so only its actions are compared (the guard's numbers are not in it)."""
    from tests.policy.test_worked_cards import card_for, wrap

    path, _ = wrap(name, tmp_path)
    card = card_for(name, path)
    rows = record(path, card)
    ref = REF.ReferenceRunner(str(path), card=card)
    for raw, action, target in rows:
        a, t = ref.step(raw)
        assert np.max(np.abs(a - action)) <= 1e-5
        if card["guard"] is None:
            assert t is None
        else:
            assert np.max(np.abs(t - target)) <= 1e-5


@pytest.mark.filterwarnings("ignore:`torch.jit.(script|load)` is deprecated:DeprecationWarning")
def test_reference_agrees_on_the_lstm_worked_card(tmp_path: Path):
    """h and c carried by both; the card names no guard, so the actions are compared."""
    import yaml

    from pie_deploy.policy import export as ex
    from tests.policy.test_worked_cards import lstm_torchscript, readme_cards

    card_path = tmp_path / "lstm.yaml"
    card_path.write_text(yaml.safe_dump(readme_cards()["lite3-lstm"]))
    out = tmp_path / "lstm.onnx"
    ex.run_export(out, lstm_torchscript(tmp_path), card_path, steps=20, sequences=1)
    card = embedded_card(out)
    ref = REF.ReferenceRunner(str(out), card=card)
    for raw, action, _ in record(out, card):
        a, t = ref.step(raw)
        assert np.max(np.abs(a - action)) <= 1e-5 and t is None


def test_reference_agrees_on_the_two_stage_worked_card(tmp_path: Path):
    """The encoder on frames (its own input, its state), the latent's delay and the actor, in both, at every step
    (depth rendered by the simulated camera); the latent reaches the actions (the walker's gravity rides on it)."""
    from tests.policy.test_worked_cards import two_stage, two_stage_card

    path = two_stage(tmp_path)
    card = two_stage_card()
    ref = REF.ReferenceRunner(str(path), card=card)
    rows = record(path, card)
    for raw, action, target in rows:
        a, t = ref.step(raw)
        assert np.max(np.abs(a - action)) <= 1e-5 and np.max(np.abs(t - target)) <= 1e-5


TWO_STAGE_WRONG = [
    ("encoder.latent_delay", 0),
    ("encoder.latent_delay", 5),
    ("observation.extra_inputs.0.terms", ["base_ang_vel", "projected_gravity"]),
]


@pytest.mark.parametrize(("path", "value"), TWO_STAGE_WRONG, ids=[f"{m[0]}={m[1]}" for m in TWO_STAGE_WRONG])
def test_a_wrong_two_stage_card_moves_the_actions_in_tool_and_reference_alike(path: str, value, tmp_path: Path):
    """A wrong latent delay or a wrong mapping of the encoder's input: the actions on the same inputs are more than
    1e-2 away from the right card's, and the tool and the reference still agree under the wrong card."""
    from tests.policy.test_worked_cards import two_stage, two_stage_card

    model = two_stage(tmp_path)
    right = two_stage_card()
    wrong = mutate(right, path, value)
    worst_a, worst_t = agree(model, wrong)
    assert worst_a <= 1e-5 and worst_t <= 1e-5
    ref = REF.ReferenceRunner(str(model), card=wrong)
    moved = max(float(np.max(np.abs(ref.step(raw)[0] - action))) for raw, action, _ in record(model, right))
    assert moved > 1e-2, f"{path}={value} moved the actions by {moved:.2g} only"


def embedded_card(path: Path) -> dict:
    import onnx

    return json.loads({p.key: p.value for p in onnx.load(path).metadata_props}["pie_deploy.card"])


def _walk(step_fn, period: float, seconds_stand: float = 5.0, seconds_walk: float = 8.0,
          depth=None) -> tuple[float, float]:  # fmt: skip
    """Drive the simulated robot with ``step_fn(raw-ish state, command, prev[, frame]) -> target`` (PD at the card's
    gains): stand, then walk at 0.5 m/s; returns (distance walked, lowest base height). With ``depth`` (a card's
    depth spec) the simulated camera's latest z16 frame goes to ``step_fn`` too: the camera is the robot's sensor,
    as the joint states are, for the tool and the reference alike."""
    robot = SimRobot(PROFILE, control_dt=period)
    camera = None
    if depth is not None:
        camera = SimDepthCamera(robot, width=depth.source_width, height=depth.source_height, rate_hz=depth.rate_hz)
        camera.connect()
    prev, low, start = None, np.inf, None
    for k in range(int((seconds_stand + seconds_walk) / period)):
        walking = k * period >= seconds_stand
        state = robot.read_state().copy()
        command = np.array([0.5, 0.0, 0.0]) if walking else np.zeros(3)
        cmd = step_fn(state, command, prev) if camera is None else step_fn(state, command, prev, camera.latest())
        robot.send(cmd)
        prev = cmd.q.copy()
        pos = robot.ground_truth().base_pos
        if walking and start is None:
            start = pos.copy()
        low = min(low, float(pos[2]))
    return float(robot.ground_truth().base_pos[0] - start[0]), low


def test_closed_loop_outcome_of_the_reference_matches_the_tool():
    """The blind walker run by the reference (its own observation, history and guard from the card) and by the
    tool, each closing the loop on the simulator: both stand and walk, to within 10 % of the same distance."""
    from hal.types import JointCommand

    name = "lite3_blind_sim.onnx"
    card_dict = embedded(name)
    card = card_from_dict(card_dict)
    period = card.control.period_s
    runner = PolicyRunner(read_onnx(ROOT / "policies" / name), card, name, profile=PROFILE)
    limits = GuardLimits.from_profile(PROFILE, period, card.control.max_target_step, card.guard.travel_check)
    tool = PolicyStep(runner, card, PROFILE, limits)
    tool.reset()

    def tool_step(state, command, prev):
        out = tool(state, command)
        return guard(limits, state, state.stamp, out.q_sdk, tool.kp_sdk, tool.kd_sdk, prev, over_travel=True).command

    ref = REF.ReferenceRunner(str(ROOT / "policies" / name))
    kp, kd = np.broadcast_to(card_dict["control"]["kp"], 12), np.broadcast_to(card_dict["control"]["kd"], 12)

    def ref_step(state, command, prev):
        raw = REF.Raw(state.q, state.dq, state.imu.rpy, state.imu.gyro, state.imu.acc, command, prev, state.stamp)
        _, target = ref.step(raw)
        return JointCommand(stamp=state.stamp, q=target, kp=np.array(kp, dtype=float), kd=np.array(kd, dtype=float))

    tool_distance, tool_low = _walk(tool_step, period)
    ref_distance, ref_low = _walk(ref_step, period)
    print(f"tool {tool_distance:.3f} m (lowest {tool_low:.3f} m), reference {ref_distance:.3f} m ({ref_low:.3f} m)")
    assert tool_distance > 3.0 and ref_distance > 3.0 and min(tool_low, ref_low) > 0.2
    assert abs(tool_distance - ref_distance) <= 0.1 * tool_distance


def test_closed_loop_outcome_of_the_reference_matches_the_tool_with_depth():
    """pie_sim.onnx on flat ground, run by the reference (its own observation, depth preprocessing from the z16
    frames, history, recurrent state and guard, all from the card) and by the tool, each closing the loop on the
    simulator with its depth camera: both stand and walk, to within 10 % of the same distance."""
    from hal.types import JointCommand

    name = "pie_sim.onnx"
    card_dict = embedded(name)
    card = card_from_dict(card_dict)
    period = card.control.period_s
    runner = PolicyRunner(read_onnx(ROOT / "policies" / name), card, name, profile=PROFILE)
    travel = card.guard is not None and card.guard.travel_check
    limits = GuardLimits.from_profile(PROFILE, period, card.control.max_target_step, travel)
    tool = PolicyStep(runner, card, PROFILE, limits)
    tool.reset()
    stack = DepthStack(card.depth)

    def tool_step(state, command, prev, frame):
        din = stack.update(frame, state.stamp)
        out = tool(state, command, din.array, din.changed)
        return guard(limits, state, state.stamp, out.q_sdk, tool.kp_sdk, tool.kd_sdk, prev, over_travel=True).command

    ref = REF.ReferenceRunner(str(ROOT / "policies" / name))
    kp, kd = np.broadcast_to(card_dict["control"]["kp"], 12), np.broadcast_to(card_dict["control"]["kd"], 12)

    def ref_step(state, command, prev, frame):
        raw = REF.Raw(state.q, state.dq, state.imu.rpy, state.imu.gyro, state.imu.acc, command, prev, state.stamp,
                      None if frame is None else frame.depth.copy(), -1.0 if frame is None else frame.stamp,
                      -1 if frame is None else frame.index)  # fmt: skip
        _, target = ref.step(raw)
        return JointCommand(stamp=state.stamp, q=target, kp=np.array(kp, dtype=float), kd=np.array(kd, dtype=float))

    tool_distance, tool_low = _walk(tool_step, period, depth=card.depth)
    ref_distance, ref_low = _walk(ref_step, period, depth=card.depth)
    print(f"tool {tool_distance:.3f} m (lowest {tool_low:.3f} m), reference {ref_distance:.3f} m ({ref_low:.3f} m)")
    assert tool_distance > 3.0 and ref_distance > 3.0 and min(tool_low, ref_low) > 0.2
    assert abs(tool_distance - ref_distance) <= 0.1 * tool_distance
