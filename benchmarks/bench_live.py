"""The live view's cost on the control loop, against a baseline in the same run.

The loop of ``bench_recorder.py`` (50 Hz on the wall clock, the blind reference policy through onnxruntime, a
full robot's rate of data fed per period: 20 states, a policy step, commands, loop timing, ground truth, and every
5th period an 848x480 depth frame) runs in alternating blocks without and with a `LiveView` whose
Foxglove WebSocket server has one real client (websockets, in a process of its own as Foxglove would be) subscribed
to every topic and reading what it sends.
Prints compute per period (p50/p99) for both and what the live view adds as a share of the 20 ms period budget
(the target: at most 10 %).

The live view serves from a process of its own by default (``--writer process``); ``--writer thread`` measures the
sender as a thread of the loop's process (sharing its GIL) for comparison.

``--rt-priority N`` runs the loop thread at SCHED_FIFO priority N (as ``run --rt-priority`` does; set after the
server's and the client's processes start, so they stay at normal priority) and ``--cpu C`` pins it to CPU C.

Run: ``python benchmarks/bench_live.py [--seconds 6] [--writer process|thread] [--rt-priority 80] [--cpu 1]``.

``--short`` (CI) runs the loop for 1 s with a client in this process and checks that it ran what it names: the
loop's periods (half of them live) and every message served reached the client (per topic, against the ``write_*``
calls, and in all, against what the server counted), none dropped. It prints no timing; exit 1 and a FAILED line
when a check fails.
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import threading
import time
from collections import Counter
from typing import Any

import numpy as np
from bench_recorder import (  # the sibling benchmark: the same loop and feed, and its short mode's checks
    NAMES,
    SHORT_S,
    Timings,
    _workload,
    count_writes,
    delivery_problems,
    loop,
    loop_problems,
)

from pie_deploy.control.loop import SchedulingState, apply_realtime
from pie_deploy.recording.live import LiveView
from pie_deploy.recording.writer import RecorderConfig


class Client:
    """A WebSocket client subscribed to every advertised channel, counting the messages and bytes it reads."""

    def __init__(self, port: int) -> None:
        from websockets.sync.client import connect

        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
        self.messages = self.bytes = 0
        self.channels: dict[int, str] = {}  #: channel id -> topic, as advertised
        self.subscribed = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:
                return
            if isinstance(msg, str):
                doc = json.loads(msg)
                if doc.get("op") == "advertise":
                    self.channels.update({c["id"]: c["topic"] for c in doc["channels"]})
                    subs = [{"id": c["id"], "channelId": c["id"]} for c in doc["channels"]]
                    self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    self.subscribed.set()
            else:
                self._message(msg)

    def _message(self, msg: bytes) -> None:
        self.messages += 1
        self.bytes += len(msg)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.ws.close()


class TopicClient(Client):
    """A `Client` that also counts the messages per topic (``topics``; the short mode's)."""

    def __init__(self, port: int) -> None:
        self.topics: Counter = Counter()
        super().__init__(port)

    def _message(self, msg: bytes) -> None:
        super()._message(msg)
        if msg[:1] == b"\x01":  # message data: opcode, then the subscription id (here the channel's id)
            (sub,) = struct.unpack_from("<I", msg, 1)
            self.topics[self.channels.get(sub, f"channel {sub}")] += 1


def _client_process(port: int, stop: Any, counts: Any) -> None:
    """The client in a process of its own, as Foxglove is: its reading takes no GIL from the loop measured. On a
    robot the viewer runs on another computer; here it shares the cores, so it runs at the lowest priority."""
    import os

    os.nice(19)
    client = Client(port)
    stop.wait()
    client.close()
    counts[0], counts[1] = client.messages, client.bytes


def start_client(port: int) -> tuple[Any, Any, Any]:
    """(process, stop event, [messages, bytes]) of a `Client` subscribed in a spawned process."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    stop, counts = ctx.Event(), ctx.Array("q", 2)
    proc = ctx.Process(target=_client_process, args=(port, stop, counts), daemon=True)
    proc.start()
    return proc, stop, counts


def _wait(done: Any, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while not done() and time.monotonic() < end:
        time.sleep(0.05)
    return bool(done())


def short_check(writer: str) -> int:
    """`SHORT_S` of the loop with a `TopicClient` subscribed; then one last loop timing as an end mark: once the
    client has it, it has everything logged before it (one connection, in order)."""
    work = _workload()
    live = LiveView(NAMES, port=0, config=RecorderConfig(writer=writer)).open()
    client = TopicClient(live.port)
    problems = []
    if not client.subscribed.wait(10.0):
        problems.append("the client saw no channel advertised")
    time.sleep(1.0)  # the server takes the subscription before the loop starts
    calls = count_writes(live)
    r = loop(SHORT_S, live, work)
    live.write_loop_timing(r["recording_compute"].size * 0.02 + 1.0, Timings)  # the end mark
    live.end_period()
    timings = calls["write_loop_timing"]
    if not _wait(lambda: client.topics["/pie/loop_timing"] >= timings, 30.0):
        problems.append(f"the client read {client.topics['/pie/loop_timing']} of {timings} loop timings in 30 s")
    client.close()
    stats = live.close()
    calls["end_period"] -= 1  # the end mark's
    problems += loop_problems(f"live view, {writer} sender", r, calls)
    problems += delivery_problems(f"live view, {writer} sender", calls, client.topics, stats)
    for p in problems:
        print(f"FAILED: {p}")
    if problems:
        return 1
    read = sum(client.topics.values())
    print(f"short: {len(r['baseline_compute'])} baseline / {len(r['recording_compute'])} live periods, "
          f"{calls['write_depth']} depth frames; the client read all {read} messages the {writer} sender served, "
          f"none dropped: ok")  # fmt: skip
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=6.0, help="loop seconds per case")
    ap.add_argument("--writer", choices=["process", "thread"], default="process", help="where the server runs")
    ap.add_argument("--rt-priority", type=int, default=None, help="SCHED_FIFO priority of the loop thread")
    ap.add_argument("--cpu", type=int, action="append", default=[], help="pin the loop thread to this CPU")
    ap.add_argument("--short", action="store_true", help="CI: 1 s, checks what ran and arrived (no timing)")
    args = ap.parse_args()
    if args.short:
        return short_check(args.writer)
    work = _workload()
    for _ in range(50):
        work()
    p = lambda a, q: float(np.percentile(a, q)) * 1e3  # noqa: E731
    live = LiveView(NAMES, port=0, config=RecorderConfig(writer=args.writer)).open()
    client, stop, counts = start_client(live.port)
    time.sleep(2.0)  # the client connects and subscribes before the loop starts
    sched = SchedulingState.capture()
    notes = apply_realtime(args.rt_priority, set(args.cpu)) if args.rt_priority is not None or args.cpu else []
    try:
        r = loop(args.seconds, live, work)
    finally:
        if sched is not None:
            sched.restore()
        stop.set()
        client.join(10)
        stats = live.close()
    base, on = r["baseline_compute"], r["recording_compute"]
    print(f"live view cost ({args.writer} sender), 50 Hz on the wall clock, interleaved blocks: "
          f"{len(base)} baseline / {len(on)} live periods")  # fmt: skip
    print(f"  loop thread: {', '.join(notes) or 'normal priority'}")
    print(f"  compute per period  baseline p50 {p(base, 50):.3f} ms  p99 {p(base, 99):.3f} ms")
    print(f"                      live view p50 {p(on, 50):.3f} ms  p99 {p(on, 99):.3f} ms")
    budget = 20.0
    for q in (50, 99):
        added = p(on, q) - p(base, q)
        share = 100 * added / budget
        print(f"  added p{q}: {added:.3f} ms = {share:.1f} % of the {budget:.0f} ms period (target <= 10 %)")
    late_b, late_on = r["baseline_late"], r["recording_late"]
    print(f"  wake-up error p99   baseline {p(late_b, 99):.3f} ms  live view {p(late_on, 99):.3f} ms")
    for key, what in (("waits", "blocked (GIL, locks)"), ("preempted", "preempted by the OS")):
        b, o = r[f"baseline_{key}"].mean(), r[f"recording_{key}"].mean()
        print(f"  loop thread {what}: {b:.2f} baseline / {o:.2f} live view times per period")
    print(f"  served {stats.written} messages ({stats.bytes / 1e6:.1f} MB), dropped {stats.dropped}; "
          f"the client read {counts[0]} messages ({counts[1] / 1e6:.1f} MB)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
