"""State rate the Lite3 UDP bus sees against the 1 kHz the (fake) robot sends, on loopback.

The fake Lite3 runs in its own process (as the robot is another machine). Two measurements in the same run:

* baseline: a bare UDP socket counting every datagram the fake sends (what the OS delivers);
* the bus: :class:`hal.lite3.udp.Lite3UdpBus` after connect(), counting valid states, while it streams commands
  at its 500 Hz and the application sends at 50 Hz.

Prints the rates and their ratios. Target on an idle machine: the bus sees >= 900 Hz of the 1 kHz sent.

    python benchmarks/bench_udp.py [--seconds 5] [--physics joints|mujoco]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import socket
import time

from hal.lite3.udp import Lite3UdpBus
from hal.types import JointCommand
from pie_deploy.config.profile import load_profile


def _serve(state_port: int, physics: str, seconds: float, port_q, result_q) -> None:
    from hal.sim.fake_lite3 import FakeLite3

    fake = FakeLite3(load_profile(), physics, state_port=state_port, state_rate_hz=1000.0)
    port_q.put(fake.bind())
    fake.start()
    t0 = time.monotonic()
    time.sleep(seconds)
    fake.stop()
    c = fake.counters
    sent_hz = c.states_sent / (time.monotonic() - t0)
    result_q.put({"sent_hz": sent_hz, "joint_commands": c.joint_commands, "overruns": c.overruns})


def _start_fake(state_port: int, physics: str, seconds: float):
    ctx = mp.get_context("spawn")
    port_q, result_q = ctx.Queue(), ctx.Queue()
    proc = ctx.Process(target=_serve, args=(state_port, physics, seconds, port_q, result_q), daemon=True)
    proc.start()
    return proc, port_q.get(timeout=60), result_q


def measure_baseline(seconds: float, physics: str) -> dict:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    sock.settimeout(0.2)
    proc, _, result_q = _start_fake(sock.getsockname()[1], physics, seconds + 1.0)
    while True:  # wait for the stream, then count for `seconds`
        try:
            sock.recv(65536)
            break
        except TimeoutError:
            continue
    n, t0 = 0, time.monotonic()
    while time.monotonic() - t0 < seconds:
        try:
            sock.recv(65536)
            n += 1
        except TimeoutError:
            pass
    elapsed = time.monotonic() - t0
    sock.close()
    proc.join()
    return {"rate_hz": n / elapsed, **result_q.get(timeout=5)}


def measure_bus(seconds: float, physics: str) -> dict:
    profile = load_profile()
    bus = Lite3UdpBus(profile, host="127.0.0.1", state_port=0, state_bind_host="127.0.0.1", release_wait_s=0.1,
                      connect_timeout_s=30.0)  # fmt: skip
    bus.open_receiver()
    proc, port, result_q = _start_fake(bus.state_port, physics, seconds + 1.5)
    bus.command_port = port
    bus.connect()
    q = bus.read_state().q
    n0, c0, t0 = bus.stats.valid_states, bus.stats.commands_sent, time.monotonic()
    next_t = t0
    while time.monotonic() - t0 < seconds:
        bus.send(JointCommand.hold(q, 20.0, 1.0))
        next_t += 0.02
        time.sleep(max(0.0, next_t - time.monotonic()))
    elapsed = time.monotonic() - t0
    states, commands = bus.stats.valid_states - n0, bus.stats.commands_sent - c0
    bus.disconnect()
    proc.join()
    return {"rate_hz": states / elapsed, "command_rate_hz": commands / elapsed, **result_q.get(timeout=5)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--physics", default="joints", choices=["joints", "mujoco"])
    args = ap.parse_args()
    base = measure_baseline(args.seconds, args.physics)
    bus = measure_bus(args.seconds, args.physics)
    print(f"fake robot sends state at 1000 Hz ({args.physics} physics, {args.seconds:g} s per measurement)")
    print(f"baseline bare socket : {base['rate_hz']:7.1f} Hz  ({base['rate_hz'] / 1000:.3f} of 1 kHz)")
    print(f"Lite3UdpBus states   : {bus['rate_hz']:7.1f} Hz  ({bus['rate_hz'] / 1000:.3f} of 1 kHz, "
          f"{bus['rate_hz'] / base['rate_hz']:.3f} x baseline)")  # fmt: skip
    print(f"Lite3UdpBus commands : {bus['command_rate_hz']:7.1f} Hz  (configured 500 Hz)")
    print(f"fake actually sent   : baseline run {base['sent_hz']:.1f} Hz, bus run {bus['sent_hz']:.1f} Hz "
          f"(overruns > 50 ms: {base['overruns']}, {bus['overruns']}; below 1 kHz means a busy CPU)")  # fmt: skip
    verdict = "PASS" if bus["rate_hz"] >= 900 else "BELOW TARGET (is the machine idle?)"
    print(f"target >= 900 Hz: {verdict}")


if __name__ == "__main__":
    main()
