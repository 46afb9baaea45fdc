"""The recorder writes what it is given, topic by topic, as a bag that rosbags (and so Foxglove) reads back."""

from __future__ import annotations

import errno
import math
import re
from collections import namedtuple
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from hal.geometry import rpy_to_quat
from hal.types import CameraIntrinsics, DepthFrame, JointCommand, RobotState
from pie_deploy.errors import UserError
from pie_deploy.recording import writer as writer_mod
from pie_deploy.recording.recorder import GroundTruthSample, Recorder, RecorderConfig, TrialInfo, preflight

NAMES = [f"{leg}_{j}" for leg in ("FL", "FR", "HL", "HR") for j in ("HipX", "HipY", "Knee")]
INTR = CameraIntrinsics(64, 48, 50.0, 51.0, 32.0, 24.0)


def _state(i: int) -> RobotState:
    s = RobotState(stamp=0.001 * i)
    s.q[:] = np.arange(12) * 0.01 + i
    s.dq[:] = -i
    s.tau[:] = 0.5 * i
    s.imu.rpy[:] = (0.01 * i, -0.02, 0.3)
    s.imu.gyro[:] = (1.0, 2.0, 3.0)
    s.imu.acc[:] = (0.0, 0.0, 9.81)
    s.tick = 70_000 + i
    return s


def _produce(rec: Recorder, periods: int = 50) -> dict[str, list]:
    """A synthetic run: 1 kHz state, 50 Hz policy/command/ground truth, 10 Hz depth. Returns what was produced."""
    produced: dict[str, list] = {k: [] for k in ("state", "cmd", "step", "depth", "depth_in", "truth", "mode")}
    rec.write_trial_info(0.0, TrialInfo(scenario="gap-L3", terrain="gap", level=3, seed=7, policy="p.onnx"))
    for p in range(periods):
        for k in range(20):
            s = _state(p * 20 + k)
            rec.write_state(s)
            produced["state"].append(s)
        t = p * 0.02
        rec.write_mode(t, "stand" if p < 5 else "policy", "start" if p < 5 else "operator")
        rec.write_mode(t, "stand" if p < 5 else "policy")  # unchanged: not written again
        rec.write_cmd_vel(t, 0.5 + p * 0.01, 0.0, -0.1)
        action = np.linspace(-1, 1, 12) * p
        est = {"v_hat": np.array([0.5, 0.01 * p, 0.0]), "foot_clearance": np.full(4, 0.05), "height_map": np.ones(6)}
        rec.write_policy_step(t, p, action, est, latency_s=0.003, depth_age_s=0.1, depth_changed=p % 5 == 0)
        produced["step"].append((p, action, est))
        cmd = JointCommand.hold(np.full(12, 0.1 * p), 30.0, 1.0, stamp=t)
        rec.write_command(cmd)
        produced["cmd"].append(cmd)
        gt = GroundTruthSample(
            np.array([0.01 * p, 0.0, 0.3]),
            np.array([1.0, 0.0, 0.0, 0.0]),
            np.array([0.5, 0, 0]),
            np.array([0.49, 0, 0]),
            np.zeros(3),
            np.full(4, 0.04),
            np.zeros(6),
            terrain_height=0.1,
            body_collision=p == 49,
        )
        rec.write_ground_truth(t, gt)
        produced["truth"].append(gt)
        if p % 5 == 0:
            depth = (np.arange(48 * 64, dtype=np.uint16).reshape(48, 64) + p).astype(np.uint16)
            rec.write_depth(DepthFrame(t, depth, INTR, index=p // 5))
            produced["depth"].append(depth)
            inp = np.full((2, 10, 12), -0.25, dtype=np.float32)
            inp[-1] = p
            rec.write_depth_input(t, inp)
            produced["depth_in"].append(inp[-1].copy())
    rec.write_safety(0.5, "soft_limit", "FL_Knee clipped")
    rec.write_trial_info(1.0, TrialInfo(scenario="gap-L3", terrain="gap", level=3, seed=7, outcome="success"))
    return produced


def _read(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([path]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


@pytest.mark.parametrize(("storage", "writer"), [("mcap", "thread"), ("sqlite3", "thread"), ("mcap", "process")])
def test_round_trip_topic_by_topic(tmp_path: Path, storage: str, writer: str) -> None:
    bag = tmp_path / "run"
    with Recorder(bag, NAMES, RecorderConfig(storage=storage, writer=writer)) as rec:
        produced = _produce(rec)
    assert rec.stats.dropped == 0 and rec.error is None
    got = _read(bag)
    counts = {k: len(v) for k, v in got.items()}
    assert counts == {
        "/pie/trial_info": 2,
        "/joint_states": 1000,
        "/imu": 1000,
        "/pie/state_clock": 1000,
        "/pie/controller_mode": 2,
        "/cmd_vel": 50,
        "/pie/policy_step": 50,
        "/pie/joint_command": 50,
        "/ground_truth/odom": 50,
        "/pie/ground_truth": 50,
        "/camera/depth/image_raw": 10,
        "/camera/depth/camera_info": 1,
        "/pie/depth_input": 10,
        "/pie/safety_event": 1,
    }
    for (t, msg), s in zip(got["/joint_states"], produced["state"]):
        assert t == round(s.stamp * 1e9)
        assert list(msg.name) == NAMES
        np.testing.assert_array_equal(msg.position, s.q)
        np.testing.assert_array_equal(msg.velocity, s.dq)
        np.testing.assert_array_equal(msg.effort, s.tau)
    for (t, msg), s in zip(got["/pie/state_clock"], produced["state"]):
        assert (t, msg.process_time, msg.robot_tick) == (round(s.stamp * 1e9), s.stamp, s.tick)
    imu = got["/imu"][7][1]
    w, x, y, z = rpy_to_quat(produced["state"][7].imu.rpy)
    assert (imu.orientation.w, imu.orientation.x, imu.orientation.y, imu.orientation.z) == pytest.approx((w, x, y, z))
    assert imu.angular_velocity.z == 3.0 and imu.linear_acceleration.z == pytest.approx(9.81)
    for (_, msg), (p, action, est) in zip(got["/pie/policy_step"], produced["step"]):
        assert msg.step == p
        np.testing.assert_allclose(msg.action, action.astype(np.float32))
        np.testing.assert_allclose(msg.v_hat, est["v_hat"].astype(np.float32))
        assert len(msg.foot_clearance) == 4 and len(msg.height_map) == 6
        assert msg.latency == 0.003 and msg.depth_age == 0.1 and msg.depth_changed == (p % 5 == 0)
    for (_, msg), cmd in zip(got["/pie/joint_command"], produced["cmd"]):
        np.testing.assert_array_equal(msg.position, cmd.q)
        np.testing.assert_array_equal(msg.kp, cmd.kp)
        np.testing.assert_array_equal(msg.kd, cmd.kd)
    assert got["/cmd_vel"][3][1].linear.x == pytest.approx(0.53) and got["/cmd_vel"][3][1].angular.z == -0.1
    for (_, msg), depth in zip(got["/camera/depth/image_raw"], produced["depth"]):
        assert (msg.encoding, msg.height, msg.width, msg.step) == ("16UC1", 48, 64, 128)
        np.testing.assert_array_equal(np.frombuffer(bytes(msg.data), np.uint16).reshape(48, 64), depth)
    for (_, msg), img in zip(got["/pie/depth_input"], produced["depth_in"]):
        assert msg.encoding == "32FC1"
        np.testing.assert_array_equal(np.frombuffer(bytes(msg.data), np.float32).reshape(10, 12), img)
    info = got["/camera/depth/camera_info"][0][1]
    assert (info.width, info.height, info.k[0], info.k[4], info.k[2]) == (64, 48, 50.0, 51.0, 32.0)
    truth = [m for _, m in got["/pie/ground_truth"]]
    assert truth[10].pose.position.x == pytest.approx(0.1) and truth[10].terrain_height == 0.1
    assert [m.body_collision for m in truth].count(True) == 1
    odom = got["/ground_truth/odom"][10][1]
    assert odom.twist.twist.linear.x == pytest.approx(0.49) and odom.child_frame_id == "TORSO"
    modes = [(m.mode, m.previous, m.reason) for _, m in got["/pie/controller_mode"]]
    assert modes == [("stand", "", "start"), ("policy", "stand", "operator")]
    assert got["/pie/safety_event"][0][1].kind == "soft_limit"
    infos = [m for _, m in got["/pie/trial_info"]]
    assert [i.outcome for i in infos] == ["", "success"] and infos[1].level == 3 and infos[1].seed == 7
    assert math.isnan(infos[1].terminated_level)


def test_definitions_are_stored_in_the_bag(tmp_path: Path) -> None:
    """The pie_msgs types decode from the bag alone (a reader without this package's typestore)."""
    bag = tmp_path / "defs"
    with Recorder(bag, NAMES) as rec:
        rec.write_policy_step(0.0, 0, np.ones(12), {"v_hat": np.ones(3)})
    with AnyReader([bag]) as reader:
        conn = next(c for c in reader.connections if c.topic == "/pie/policy_step")
        assert "float32[] v_hat" in conn.msgdef.data
        qos = next(c for c in reader.connections if c.topic == "/pie/trial_info").ext.offered_qos_profiles
        assert qos[0].durability.name == "TRANSIENT_LOCAL"
        ((_, _, raw),) = list(reader.messages([conn]))
        assert list(reader.deserialize(raw, conn.msgtype).v_hat) == [1.0, 1.0, 1.0]
    meta = (bag / "metadata.yaml").read_text()
    assert "pie_deploy.recorder_stats" in meta


def test_full_queue_drops_and_counts_instead_of_waiting(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "q", NAMES, RecorderConfig(queue_size=5))  # not opened: nothing drains the queue
    for i in range(12):
        rec.write_state(_state(i))
    assert (rec.stats.queued, rec.stats.dropped, rec.stats.max_queue) == (5, 7, 5)


def test_write_copies_the_callers_buffers(tmp_path: Path) -> None:
    bag = tmp_path / "copy"
    state = _state(1)
    with Recorder(bag, NAMES) as rec:
        rec.write_state(state)
        state.q[:] = 99.0  # the loop reuses its buffer at once
    ((_, msg),) = _read(bag)["/joint_states"]
    assert msg.position[0] == 1.0


def test_disk_error_while_recording_stops_writing_but_not_the_loop(tmp_path: Path, monkeypatch) -> None:
    bag = tmp_path / "full"
    rec = Recorder(bag, NAMES).open()
    real_write = rec._writer.write
    calls = {"n": 0}

    def failing(conn, t, data):
        calls["n"] += 1
        if calls["n"] > 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_write(conn, t, data)

    monkeypatch.setattr(rec._writer, "write", failing)
    for i in range(100):
        rec.write_state(_state(i))
    while rec._queue:
        pass
    for i in range(10):
        rec.write_state(_state(i))
    rec.close()
    assert rec.error is not None and "No space left on device" in rec.error
    assert rec.stats.dropped >= 10


def test_preflight_reports_problems_in_one_line(tmp_path: Path, monkeypatch) -> None:
    (tmp_path / "exists").mkdir()
    with pytest.raises(UserError, match="already exists"):
        preflight(tmp_path / "exists")
    (tmp_path / "afile").write_text("x")
    with pytest.raises(UserError, match="not a directory") as exc:
        preflight(tmp_path / "afile" / "bag")
    assert "\n" not in str(exc.value)
    Usage = namedtuple("Usage", "total used free")
    monkeypatch.setattr(writer_mod.shutil, "disk_usage", lambda _p: Usage(10**9, 10**9 - 2**20, 2**20))
    with pytest.raises(UserError, match="not enough free disk space") as exc:
        Recorder(tmp_path / "new" / "bag", NAMES, expected_bytes=10**6).open()
    assert "\n" not in str(exc.value)
    assert not (tmp_path / "new" / "bag").exists()


def test_with_the_run_clock_stamps_are_ros_time_and_the_run_clock_is_kept(tmp_path: Path) -> None:
    """One mapping per run: ROS time = run clock + (wall clock - run clock at open); the robot's tick is kept."""
    import time

    class RunClock:  # a robot computer that booted 1000 s ago
        def now(self) -> float:
            return 1000.0

    bag = tmp_path / "ros_time"
    before = time.time_ns()
    with Recorder(bag, NAMES, clock=RunClock()) as rec:
        for i in range(3):
            rec.write_state(_state(1_000_000 + i))  # stamps 1000.000, 1000.001, 1000.002 s
        rec.write_trial_info(1000.0, TrialInfo())
    after = time.time_ns()
    got = _read(bag)
    for (t, msg), i in zip(got["/pie/state_clock"], range(3)):
        assert before + i * 1_000_000 <= t <= after + i * 1_000_000
        assert t > 1_577_836_800 * 10**9  # after 2020
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == t
        assert msg.process_time == pytest.approx(1000.0 + 0.001 * i) and msg.robot_tick == 70_000 + 1_000_000 + i
    (t_js, _), (t_clock, _) = got["/joint_states"][1], got["/pie/state_clock"][1]
    assert t_js == t_clock and got["/pie/state_clock"][1][0] - got["/pie/state_clock"][0][0] == 1_000_000
    assert rec.last_stamp == pytest.approx(1000.002)


def test_observe_maps_a_step_record_onto_the_topics(tmp_path: Path) -> None:
    Step = namedtuple(
        "Step", "stamp state mode velocity_command action estimates latency_s depth_age_s depth_changed command"
    )
    bag = tmp_path / "obs"
    with Recorder(bag, NAMES) as rec:
        for i in range(5):
            rec.observe(
                Step(0.02 * i, _state(i), "policy", (0.4, 0.0, 0.0), np.zeros(12), {"v_hat": np.ones(3)}, 0.002,
                     None, False, JointCommand.hold(np.zeros(12), 30.0, 1.0, 0.02 * i))
            )  # fmt: skip
    got = _read(bag)
    assert {k: len(v) for k, v in got.items()} == {
        "/joint_states": 5,
        "/imu": 5,
        "/pie/state_clock": 5,
        "/pie/controller_mode": 1,
        "/cmd_vel": 5,
        "/pie/policy_step": 5,
        "/pie/joint_command": 5,
    }
    assert math.isnan(got["/pie/policy_step"][0][1].depth_age)


def test_recorded_simulated_run_matches_what_the_loop_produced(tmp_path: Path) -> None:
    """The real controller on the simulated Lite3 with a depth camera and the PIE reference policy: every record
    the loop handed out is in the bag, topic by topic, with the same contents."""
    from hal.sim.camera import SimDepthCamera
    from hal.sim.robot import SimRobot
    from pie_deploy.config.profile import load_profile
    from pie_deploy.control.controller import Controller
    from pie_deploy.control.inputs.velocity import ConstantCommand
    from pie_deploy.policy.runner import PolicyRunner

    root = Path(__file__).resolve().parents[2]
    profile = load_profile()
    policy = PolicyRunner.load(root / "policies" / "pie_reference.onnx", profile=profile)
    robot = SimRobot(profile, control_dt=0.02, spawn="standing")
    camera = SimDepthCamera(robot)
    records = []
    bag = tmp_path / "sim"
    rec = Recorder(bag, profile.joints.names, terrain_heights=robot.terrain_heights, height_map=policy.card.height_map)
    with rec:
        ctrl = Controller(
            robot, camera, policy, profile, robot.clock, ConstantCommand(0.4), skip_stand_up=True,
            record_ground_truth=True, observers=[records.append, rec.observe],
        )  # fmt: skip
        ctrl.run(duration_s=0.6)
    assert rec.stats.dropped == 0 and rec.error is None
    got = _read(bag)
    pol = [r for r in records if r.action is not None]
    frames = [r for r in records if r.depth_frame is not None]
    inputs = [r for r in pol if r.depth_input is not None and r.depth_changed]
    assert len(pol) >= 25 and len(frames) >= 5 and len(inputs) >= 5
    counts = {k: len(v) for k, v in got.items()}
    assert counts["/joint_states"] == counts["/imu"] == counts["/pie/joint_command"] == len(records)
    truth = [r for r in records if r.ground_truth is not None]
    assert len(truth) >= len(records) - 1
    assert counts["/pie/loop_timing"] == len(records)
    assert counts["/pie/ground_truth"] == counts["/ground_truth/odom"] == len(truth)
    assert counts["/pie/policy_step"] == len(pol) and counts["/cmd_vel"] == sum(
        r.velocity_command is not None for r in records
    )
    assert counts["/camera/depth/image_raw"] == len(frames) and counts["/pie/depth_input"] == len(inputs)
    assert counts.get("/pie/safety_event", 0) == sum(len(r.safety_events) for r in records)
    modes = [m.mode for _, m in got["/pie/controller_mode"]]
    assert modes == [m for i, m in enumerate(r.mode.value for r in records) if i == 0 or records[i - 1].mode != m]
    for (t, msg), r in zip(got["/joint_states"], records):
        assert t == round(r.state.stamp * 1e9)
        np.testing.assert_array_equal(msg.position, r.state.q)
    for (_, msg), r in zip(got["/pie/joint_command"], records):
        np.testing.assert_array_equal(msg.position, r.command.q)
        np.testing.assert_array_equal(msg.kp, r.command.kp)
    for (_, msg), r in zip(got["/pie/policy_step"], pol):
        assert msg.step == r.step and msg.latency == r.latency_s
        np.testing.assert_array_equal(msg.action, r.action.astype(np.float32))
        np.testing.assert_array_equal(msg.v_hat, r.estimates["v_hat"].astype(np.float32).ravel())
        assert len(msg.height_map) == policy.card.height_map.size
    for (_, msg), r in zip(got["/camera/depth/image_raw"], frames):
        np.testing.assert_array_equal(np.frombuffer(bytes(msg.data), np.uint16), r.depth_frame.depth.ravel())
    for (_, msg), r in zip(got["/pie/depth_input"], inputs):
        np.testing.assert_array_equal(np.frombuffer(bytes(msg.data), np.float32), r.depth_input[0, -1].ravel())
    for (_, msg), r in zip(got["/pie/ground_truth"], truth):
        assert msg.pose.position.x == r.ground_truth.base_pos[0]
        np.testing.assert_allclose(msg.foot_clearance, r.ground_truth.foot_clearance, rtol=1e-6, atol=1e-7)
        assert msg.terrain_height == 0.0 and len(msg.height_map) == policy.card.height_map.size
    for (_, msg), r in zip(got["/pie/loop_timing"], records):
        assert msg.compute == r.timings.compute_s and msg.period_error == r.timings.period_error_s


def _cli(monkeypatch: pytest.MonkeyPatch, *args: str) -> int:
    import sys

    from pie_deploy.cli import run

    monkeypatch.setattr(sys, "argv", ["pie-deploy", *args])
    try:
        run()
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


def test_record_trial_in_simulation_stores_the_judged_outcome(tmp_path: Path, monkeypatch, capsys) -> None:
    from pie_deploy.recording.bag import load_trial

    root = Path(__file__).resolve().parents[2]
    policy = root / "policies" / "blind_reference.onnx"
    args = ["record", "trial", "--policy", str(policy), "--terrain", "step", "--level", "2", "--out", str(tmp_path)]
    assert _cli(monkeypatch, *args, "--duration", "3", "--seed", "4") == 0
    out = capsys.readouterr().out
    bag = tmp_path / "step-L2-s4"
    assert f"bag: {bag}" in out
    d = load_trial(bag)
    assert d.info["outcome"] in ("success", "fail") and d.info["reason"] and d.info["seed"] == 4
    assert d.info["scenario"] == "record/step-L2-s4" and d.info["profile_json"] and d.info["duration"] > 0
    assert (d.terrain, d.level, d.info["robot"]) == ("step", 2, "sim")
    assert d.info["policy_sha256"] and '"kind": "mlp"' in d.info["card_json"] and d.info["extra"]["trial_id"]
    assert f"step-L2-s4: {d.info['outcome']} ({d.info['reason']})" in out
    assert len(d.true_pos) > 5 and len(d.terrain_height) == len(d.true_pos)
    # the same trial again: the bag exists, so nothing runs and one line says why
    assert _cli(monkeypatch, *args, "--duration", "3", "--seed", "4") == 2
    assert "already exists" in capsys.readouterr().err


def test_record_trial_ctrl_c_closes_the_bag_as_aborted(tmp_path: Path, monkeypatch, capsys) -> None:
    from pie_deploy.control.controller import Controller
    from pie_deploy.control.modes import Mode, PeriodTimings, StepRecord
    from pie_deploy.recording.bag import is_unclosed, load_trial

    def interrupted(self, duration_s=None, stop=None):
        for i in range(3):
            rec = StepRecord(0.02 * i, i, Mode.POLICY, "auto", RobotState(stamp=0.02 * i), JointCommand(), None, [],
                             PeriodTimings())  # fmt: skip
            for obs in self.observers:
                obs(rec)
        raise KeyboardInterrupt

    monkeypatch.setattr(Controller, "run", interrupted)
    root = Path(__file__).resolve().parents[2]
    code = _cli(monkeypatch, "record", "trial", "--policy", str(root / "policies" / "blind_reference.onnx"),
                "--terrain", "flat", "--out", str(tmp_path))  # fmt: skip
    assert code == 130
    bag = tmp_path / "flat-s0"
    assert not is_unclosed(bag)
    d = load_trial(bag)
    assert d.info["outcome"] == "aborted" and "Ctrl-C" in d.info["reason"]
    assert d.info["scenario"] == "record/flat-s0" and d.info["profile_json"] and d.info["extra"]["trial_id"]
    assert d.topics["/joint_states"].count == 3


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--terrain", "lava"], "unknown"),
        (["--terrain", "gap", "--level", "11"], "within 1..10"),
        (["--terrain", "gap", "--robot", "spot"], "'spot' is not one of 'sim', 'lite3'"),
        (["--terrain", "gap", "--storage", "rosbag1"], "'rosbag1' is not one of 'mcap', 'sqlite3'"),
        (["--terrain", "gap", "--cmd", "fast"], "--cmd 'fast': expected three numbers"),
    ],
)
def test_record_trial_refuses_bad_input_in_one_line(tmp_path: Path, monkeypatch, capsys, args, message) -> None:
    root = Path(__file__).resolve().parents[2]
    policy = str(root / "policies" / "blind_reference.onnx")
    assert _cli(monkeypatch, "record", "trial", "--policy", policy, "--out", str(tmp_path), *args) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not any(tmp_path.iterdir())


def test_operator_outcome_goes_into_the_closed_bag(tmp_path: Path) -> None:
    from pie_deploy.recording.bag import load_trial
    from pie_deploy.recording.trial import store_outcome

    bag = tmp_path / "real"
    with Recorder(bag, NAMES) as rec:
        rec.write_trial_info(0.0, TrialInfo(robot="lite3", scenario="run/flat", policy="p.onnx", outcome="success"))
        rec.write_state(_state(0))
    store_outcome(bag, "fail", "slipped on step 2", scenario="record/stairs-L4", terrain="stairs", level=4)
    d = load_trial(bag)
    assert (d.info["robot"], d.terrain, d.level, d.outcome) == ("lite3", "stairs", 4, "fail")
    assert (d.info["scenario"], d.info["policy"], d.info["reason"]) == (
        "record/stairs-L4",
        "p.onnx",
        "slipped on step 2",
    )
    with pytest.raises(ValueError, match="not one of"):
        store_outcome(bag, "failure", "old word")


def test_real_robot_trial_calls_run_with_every_option() -> None:
    """``record trial --robot lite3`` drives ``run``'s command function: the call must match its signature."""
    import inspect

    from pie_deploy.commands import record, run

    source = inspect.getsource(record._lite3_trial)
    call = source[source.index("run_command(") :]
    passed = set(re.findall(r"(\w+)=", call[: call.index(")  # fmt: skip")]))
    assert passed == set(inspect.signature(run.run_command).parameters)


def test_record_trial_on_an_unwritable_path_fails_before_the_trial(tmp_path: Path, monkeypatch, capsys) -> None:
    from pie_deploy.simcheck.trial import run as trials

    ran = []
    monkeypatch.setattr(trials, "run_trial", lambda *a, **k: ran.append(1))
    (tmp_path / "file").write_text("not a directory")
    root = Path(__file__).resolve().parents[2]
    code = _cli(monkeypatch, "record", "trial", "--policy", str(root / "policies" / "blind_reference.onnx"),
                "--terrain", "gap", "--out", str(tmp_path / "file" / "bags"))  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "is not a directory" in err and err.count("\n") == 1
    assert ran == []
