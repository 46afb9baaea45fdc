"""A Foxglove WebSocket client for tests: the real protocol over a real socket (websockets), decoding CDR payloads
from the advertised ros2msg schemas with the mcap package's own ROS 2 decoder (independent of rosbags)."""

from __future__ import annotations

import json
import os
import struct
import time
from pathlib import Path
from typing import Any


class FoxgloveClient:
    """Connects to ``ws://host:port`` (retrying for ``timeout_s`` while the server starts), reads the
    advertisement, subscribes to ``topics`` and collects decoded messages per topic."""

    def __init__(self, port: int, topics: list[str], host: str = "127.0.0.1", timeout_s: float = 20.0) -> None:
        from websockets.sync.client import connect

        deadline = time.monotonic() + timeout_s
        while True:
            try:
                url = f"ws://{host}:{port}"
                self.ws = connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=2, legacy=True)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        self.topics = topics
        self.channels: dict[str, dict[str, Any]] = {}
        self.server_info: dict[str, Any] = {}
        self.messages: dict[str, list[tuple[int, Any]]] = {t: [] for t in topics}
        self._decoders: dict[int, tuple[str, Any]] = {}

    def read(self, until: Any, timeout_s: float = 20.0) -> None:
        """Read until ``until(self)`` is true or ``timeout_s`` passes (then AssertionError)."""
        from mcap_ros2._dynamic import generate_dynamic

        deadline = time.monotonic() + timeout_s
        while not until(self):
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"live view: timed out; got {({t: len(m) for t, m in self.messages.items()})}")
            try:
                msg = self.ws.recv(timeout=min(left, 0.5))
            except TimeoutError:
                continue
            if isinstance(msg, str):
                doc = json.loads(msg)
                if doc["op"] == "serverInfo":
                    self.server_info = doc
                elif doc["op"] == "advertise":
                    self.channels.update({c["topic"]: c for c in doc["channels"]})
                    subs = []
                    for topic in self.topics:
                        c = self.channels.get(topic)
                        if c is not None and c["id"] not in self._decoders:
                            decode = generate_dynamic(c["schemaName"], c["schema"])[c["schemaName"]]
                            self._decoders[c["id"]] = (topic, decode)
                            subs.append({"id": c["id"], "channelId": c["id"]})
                    if subs:
                        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif msg[0] == 1:  # message data: opcode, subscription id (we use the channel id), log time, payload
                sub, log_time = struct.unpack_from("<IQ", msg, 1)
                topic, decode = self._decoders[sub]
                self.messages[topic].append((log_time, decode(bytes(msg[13:]))))

    def close(self) -> None:
        self.ws.close()


def listener_pid(port: int) -> int | None:
    """The pid of the process listening on TCP ``port`` (IPv4 or IPv6), from /proc (Linux); None when none is."""
    inodes = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as fh:
            for line in fh.readlines()[1:]:
                fields = line.split()
                if fields[3] == "0A" and int(fields[1].rsplit(":", 1)[1], 16) == port:  # 0A: LISTEN
                    inodes.add(f"socket:[{fields[9]}]")
    if not inodes:
        return None
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            if any(os.readlink(fd) in inodes for fd in (proc / "fd").iterdir()):
                return int(proc.name)
        except OSError:  # gone meanwhile, or not ours to read
            continue
    return None
