"""Which ROS 2 distributions read the bags: every schema the bag stores is the message definition of ROS 2 Humble
and of ROS 2 Jazzy (rosbags' typestores for each; no ROS 2 install here), and every message decodes with each."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from hal.types import CameraIntrinsics, DepthFrame, JointCommand, RobotState
from pie_deploy.config.profile import load_profile
from pie_deploy.recording.recorder import GroundTruthSample, Recorder, TrialInfo
from pie_deploy.ros.topics import PIE_MSGS, TOPICS
from pie_deploy.ros.urdf import robot_frames

mcap_reader = pytest.importorskip("mcap.reader")


def _store(distro: Stores):
    store = get_typestore(distro)
    types = {}
    for name, text in PIE_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    """One message on every topic, written by the recorder."""
    profile = load_profile()
    frames = robot_frames(profile.joints, profile.camera.mount)
    path = tmp_path_factory.mktemp("distros") / "bag"
    with Recorder(path, frames.joint_names, frames=frames) as rec:
        rec.write_trial_info(0.0, TrialInfo(scenario="run/flat"))
        state = RobotState(stamp=0.001, tick=5)
        rec.write_state(state)
        rec.write_command(JointCommand.hold(np.zeros(12), 30.0, 1.0, 0.001))
        rec.write_cmd_vel(0.001, 0.5, 0.0, 0.1)
        rec.write_depth(DepthFrame(0.001, np.ones((6, 8), np.uint16), CameraIntrinsics(8, 6, 5.0, 5.0, 4.0, 3.0)))
        rec.write_depth_input(0.001, np.zeros((1, 2, 4, 5), np.float32))
        rec.write_policy_step(0.001, 1, np.zeros(12), {"v_hat": np.zeros(3)})
        rec.write_mode(0.001, "POLICY", "start")
        rec.write_safety(0.001, "clamp", "joint 3")
        rec.write_loop_timing(0.001, object())
        zero = np.zeros(3)
        gt = GroundTruthSample(zero, np.array([1.0, 0, 0, 0]), zero, zero, zero, np.zeros(4))
        rec.write_ground_truth(0.001, gt)
    return path


@pytest.mark.parametrize("distro", [Stores.ROS2_HUMBLE, Stores.ROS2_JAZZY])
def test_the_bag_is_read_by(bag: Path, distro: Stores) -> None:
    store = _store(distro)
    seen = set()
    (mcap,) = bag.glob("*.mcap")
    with open(mcap, "rb") as fh:
        reader = mcap_reader.make_reader(fh)
        for schema, channel, message in reader.iter_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            text, _ = store.generate_msgdef(schema.name, ros_version=2)
            assert schema.data.decode() == text, f"{schema.name}: the bag's definition is not {distro.name}'s"
            store.deserialize_cdr(message.data, schema.name)
            seen.add(channel.topic)
    assert seen == set(TOPICS)
