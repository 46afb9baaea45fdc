"""The live view's cost on the control loop, against a baseline in the same run.

The loop of ``bench_recorder.py`` (50 Hz on the wall clock, the blind reference policy through onnxruntime, a
full robot's rate of data fed per period: 20 states, a policy step, commands, loop timing, ground truth, and every
5th period an 848x480 depth frame) runs in alternating blocks without and with a :class:`LiveView` whose
Foxglove WebSocket server has one real client (websockets) subscribed to every topic and reading what it sends.
Prints compute per period (p50/p99) for both and what the live view adds as a share of the 20 ms period budget
(the target: at most 10 %).

Run: ``python benchmarks/bench_live.py [--seconds 6]``.
"""

from __future__ import annotations

import argparse
import json
import threading

import numpy as np
from bench_recorder import NAMES, _workload, loop  # the sibling benchmark: the same loop and feed

from pie_deploy.recording.live import LiveView


class Client:
    """A WebSocket client subscribed to every advertised channel, counting the messages and bytes it reads."""

    def __init__(self, port: int) -> None:
        from websockets.sync.client import connect

        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
        self.messages = self.bytes = 0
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
                    subs = [{"id": c["id"], "channelId": c["id"]} for c in doc["channels"]]
                    self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            else:
                self.messages += 1
                self.bytes += len(msg)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.ws.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=6.0, help="loop seconds per case")
    args = ap.parse_args()
    work = _workload()
    for _ in range(50):
        work()
    p = lambda a, q: float(np.percentile(a, q)) * 1e3  # noqa: E731
    live = LiveView(NAMES, port=0).open()
    client = Client(live.port)
    try:
        r = loop(args.seconds, live, work)
    finally:
        client.close()
        stats = live.close()
    base, on = r["baseline_compute"], r["recording_compute"]
    print(f"live view cost, 50 Hz on the wall clock, interleaved blocks: {len(base)} baseline / {len(on)} live periods")
    print(f"  compute per period  baseline p50 {p(base, 50):.3f} ms  p99 {p(base, 99):.3f} ms")
    print(f"                      live view p50 {p(on, 50):.3f} ms  p99 {p(on, 99):.3f} ms")
    budget = 20.0
    for q in (50, 99):
        added = p(on, q) - p(base, q)
        share = 100 * added / budget
        print(f"  added p{q}: {added:.3f} ms = {share:.1f} % of the {budget:.0f} ms period (target <= 10 %)")
    late_b, late_on = r["baseline_late"], r["recording_late"]
    print(f"  wake-up error p99   baseline {p(late_b, 99):.3f} ms  live view {p(late_on, 99):.3f} ms")
    print(f"  served {stats.written} messages ({stats.bytes / 1e6:.1f} MB), dropped {stats.dropped}; "
          f"the client read {client.messages} messages ({client.bytes / 1e6:.1f} MB)")  # fmt: skip


if __name__ == "__main__":
    main()
