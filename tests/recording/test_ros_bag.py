"""A recorded bag as a ROS 2 user's tools see it, read by an independent MCAP reader (the ``mcap`` package with its
ROS 2 decoder, which knows nothing of rosbags): every message decodes from the schemas stored in the file, and the
robot can be drawn (URDF on /robot_description, mounts on /tf_static, world -> TORSO and the legs on /tf)."""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import pytest

from pie_deploy.simcheck.trial.run import run_trial
from pie_deploy.simcheck.trial.spec import Phase
from tests.support.bags import read_mcap, stamp_ns
from tests.support.paths import PIE_POLICY
from tests.support.trials import shorten, smoke_spec

pytest.importorskip("mcap_ros2.decoder")
read_all = read_mcap


@pytest.fixture(scope="module")
def sim_bag(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("bags")
    spec = replace(shorten(smoke_spec(PIE_POLICY), 1.0), phases=[Phase("stand", (0.0, 0.0, 0.0), 1.0)])
    before = time.time_ns()
    run_trial(spec, record_dir=root)
    (root / "wall.txt").write_text(f"{before} {time.time_ns()}")
    return root / spec.name


def test_every_message_of_a_sim_trial_decodes_with_an_independent_reader(sim_bag) -> None:
    from pie_deploy.ros.topics import TOPICS

    topics = read_all(sim_bag)
    expected = set(TOPICS) - {"/pie/safety_event"}  # nothing tripped the guard while standing
    assert expected <= set(topics)
    assert all(len(messages) > 0 for messages in topics.values())


def test_a_sim_trial_bag_draws_the_robot(sim_bag) -> None:
    yourdfpy = pytest.importorskip("yourdfpy")
    topics = read_all(sim_bag)
    ((_, description),) = topics["/robot_description"]
    path = sim_bag.parent / "robot.urdf"
    path.write_text(description.data)
    urdf = yourdfpy.URDF.load(str(path), load_meshes=False, build_scene_graph=False)
    names = list(topics["/joint_states"][0][1].name)
    assert names == urdf.actuated_joint_names and all(n.endswith("_joint") for n in names)
    ((_, static),) = topics["/tf_static"]
    static_edges = {(t.header.frame_id, t.child_frame_id) for t in static.transforms}
    assert {("TORSO", "imu_link"), ("TORSO", "camera_link"), ("camera_link", "camera_depth_optical_frame")} <= (
        static_edges
    )
    moving = defaultdict(int)
    for _, msg in topics["/tf"]:
        for t in msg.transforms:
            moving[(t.header.frame_id, t.child_frame_id)] += 1
    assert moving[("world", "TORSO")] == len(topics["/pie/ground_truth"]) > 10  # the simulator's truth, each period
    joints = {(j.parent, j.child) for j in urdf.robot.joints if j.type == "revolute"}
    assert joints <= set(moving)
    # every frame a message is stamped in is connected to the robot's tree
    frames = {t.header.frame_id for _, m in topics["/tf"] for t in m.transforms} | {c for _, c in static_edges}
    frames |= {link.name for link in urdf.robot.links}
    for topic in ("/imu", "/camera/depth/image_raw", "/ground_truth/odom", "/joint_states"):
        assert topics[topic][0][1].header.frame_id in frames, topic


def test_a_sim_bag_starts_at_the_runs_wall_clock_time_plus_simulated_time(sim_bag) -> None:
    before, after = (int(v) for v in (sim_bag.parent / "wall.txt").read_text().split())
    topics = read_all(sim_bag)
    clocks = topics["/pie/state_clock"]
    start = clocks[0][0] - round(clocks[0][1].process_time * 1e9)  # the ROS time of simulated time 0
    assert before <= start <= after
    for t, msg in clocks:
        assert t == stamp_ns(msg) == start + round(msg.process_time * 1e9)  # sim time runs faster than the wall
    assert all(t > 1_577_836_800 * 10**9 for messages in topics.values() for t, _ in messages)  # after 2020
