"""The live view: a real WebSocket client gets the Foxglove advertisement with the bags' schemas and decodes the
messages, as Foxglove would."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest

from hal.types import RobotState
from pie_deploy.config.profile import load_profile
from pie_deploy.errors import UserError
from pie_deploy.recording.live import LiveView
from pie_deploy.recording.writer import RecorderConfig
from pie_deploy.ros.topics import TOPICS, make_typestore
from pie_deploy.ros.urdf import robot_frames

pytest.importorskip("foxglove")
pytest.importorskip("websockets")
pytest.importorskip("mcap_ros2")

from tests.support.foxglove import FoxgloveClient, listener_pid


@pytest.mark.parametrize("writer", ["process", "thread"])
def test_a_client_decodes_joint_states_and_the_robot_description(writer: str) -> None:
    profile = load_profile()
    frames = robot_frames(profile.joints, profile.camera.mount)
    live = LiveView(frames.joint_names, port=0, frames=frames, config=RecorderConfig(writer=writer)).open()
    try:
        client = FoxgloveClient(live.port, ["/joint_states", "/robot_description", "/tf_static"])
        client.read(lambda c: len(c.channels) == len(TOPICS))
        store = make_typestore()
        for topic, msgtype in TOPICS.items():  # the same ros2msg definitions as the bags, CDR-encoded
            channel = client.channels[topic]
            kind = (channel["schemaName"], channel["schemaEncoding"], channel["encoding"])
            assert kind == (msgtype, "ros2msg", "cdr")
            assert channel["schema"] == store.generate_msgdef(msgtype, ros_version=2)[0]
        client.read(lambda c: len(c._decoders) == 3, timeout_s=5)
        state = RobotState()
        for i in range(20):  # the description goes out before the first state; a late subscriber gets it again
            state.stamp = 0.001 * i
            state.q[:] = i
            live.observe(SimpleNamespace(stamp=state.stamp, state=state))  # as the controller hands each period
        # every message asserted on below (the latched /robot_description and /tf_static may come after the states)
        client.read(lambda c: len(c.messages["/joint_states"]) >= 10 and c.messages["/robot_description"]
                    and c.messages["/tf_static"])  # fmt: skip
    finally:
        live.close()
        client.close()
    (_, description), *_ = client.messages["/robot_description"]
    assert description.data.startswith('<?xml') and "FL_HipX_joint" in description.data
    _, js = client.messages["/joint_states"][-1]
    assert list(js.name) == frames.joint_names
    assert np.all(np.array(js.position) == js.header.stamp.nanosec // 1_000_000)  # q = i at stamp i ms
    static = client.messages["/tf_static"][0][1]
    assert {t.child_frame_id for t in static.transforms} >= {"imu_link", "camera_link"}


def test_a_port_in_use_is_one_line() -> None:
    blocker = socket.socket()
    blocker.bind(("127.0.0.1", 0))
    blocker.listen()
    port = blocker.getsockname()[1]
    try:
        with pytest.raises(UserError, match=f"127.0.0.1:{port}: cannot serve the live view") as exc:
            LiveView([f"j{i}" for i in range(12)], port=port).open()
        assert "\n" not in str(exc.value)
    finally:
        blocker.close()


def test_by_default_the_server_runs_in_a_process_of_its_own() -> None:
    """The loop's process holds no server (the GIL stays the loop's); a real client still gets /joint_states."""
    names = [f"j{i}" for i in range(12)]
    live = LiveView(names, port=0).open()
    client = None
    try:
        assert live._bag is None and live._thread is None  # nothing serves in this process
        server_pid = listener_pid(live.port)
        assert server_pid is not None and server_pid != os.getpid()
        assert os.getpriority(os.PRIO_PROCESS, server_pid) > os.getpriority(os.PRIO_PROCESS, 0)  # gives way
        client = FoxgloveClient(live.port, ["/joint_states"])
        client.read(lambda c: bool(c._decoders), timeout_s=10)
        state = RobotState()
        for i in range(30):
            state.stamp = 0.001 * i
            state.q[:] = i
            live.observe(SimpleNamespace(stamp=state.stamp, state=state))
        client.read(lambda c: len(c.messages["/joint_states"]) >= 10)
    finally:
        if client is not None:
            client.close()
        stats = live.close()
    assert list(client.messages["/joint_states"][-1][1].name) == names
    assert stats.written >= 30 and stats.dropped == 0  # the server's counts come back at close
    assert listener_pid(live.port) is None  # close() joined it: the port is free again


def test_the_server_process_is_never_real_time_even_when_started_from_a_real_time_thread() -> None:
    """Opened from a thread at SCHED_FIFO (as a loop at --rt-priority is), the server still runs at normal
    priority, so it cannot compete with the loop at the loop's own priority."""
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    except PermissionError:
        pytest.skip("this user may not ask for SCHED_FIFO")
    try:
        live = LiveView([f"j{i}" for i in range(12)], port=0).open()
    finally:
        os.sched_setscheduler(0, *before)
    try:
        server_pid = listener_pid(live.port)
        assert server_pid is not None and server_pid != os.getpid()
        assert os.sched_getscheduler(server_pid) == os.SCHED_OTHER
    finally:
        live.close()


def test_a_killed_parent_takes_the_server_down() -> None:
    """SIGKILL of the loop's process: the server process notices its parent has gone and stops serving."""
    code = (
        "from pie_deploy.recording.live import LiveView\n"
        "live = LiveView([f'j{i}' for i in range(12)], port=0).open()\n"
        "print(live.port, flush=True)\n"
        "import time; time.sleep(120)\n"
    )
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        port = int(child.stdout.readline())
        server_pid = listener_pid(port)
        assert server_pid is not None and server_pid != child.pid
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(10)
    end = time.monotonic() + 20
    while listener_pid(port) is not None:
        assert time.monotonic() < end, "the live view's server outlived its killed parent"
        time.sleep(0.1)
