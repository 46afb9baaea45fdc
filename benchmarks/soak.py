"""Soak of the whole robot path: ``pie-deploy fake-robot`` (MuJoCo, its depth camera served) and ``pie-deploy run
--robot lite3 --camera fake --policy policies/pie_sim.onnx --allow-sim-only --auto`` with recording and the live
view on, for ``--duration`` seconds (default 10 min), both as real processes on loopback.

It reports, and checks:

* no spurious fault: exit 0, no fault, no loss of control (warnings before the stand-up are listed, not faults);
* the worst state gap the run's UDP receiver saw while in control (``run --json`` ``link.max_state_gap_ms``);
* the loop's p99 compute time and period error (``run --json`` ``timing``);
* the resident memory growth of ``run`` and its children (recorder, live view) from the end of the stand-up to
  the end of the run, at most ``--max-growth-mb`` (50 MB);
* the bag complete: per-topic message counts within 1 % of rate x duration (per-period topics at the card's
  50 Hz over the whole run, the depth images at the camera's 10 Hz, the policy's topics at 50 Hz over the
  policy's time).

Runs on the robot's own computer as well (it needs only pie-deploy and its policies; put load beside it with
``--stress N``, which starts ``stress-ng --cpu N`` when it is installed). Exit 0 when every check holds, 1 when
one fails.

    python benchmarks/soak.py [--duration 600] [--stress 1] [--keep DIR] [--short]

``--short`` (CI) soaks for 10 s and checks that its checks ran: the run ended clean and entered POLICY, the bag's
counts as above, and the memory sampler read the run's processes (a 10 s run has no settled window to judge the
growth in); it prints no timing.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
POLICY = REPO / "policies" / "pie_sim.onnx"
#: Topics written once per control period (the card's 50 Hz), once per depth frame (10 Hz), once per policy step.
PER_PERIOD = ("/joint_states", "/imu", "/pie/joint_command", "/pie/loop_timing", "/pie/state_clock")
PER_FRAME = ("/camera/depth/image_raw", "/pie/depth_input")
PER_POLICY_STEP = ("/pie/policy_step",)


def _free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _tree_rss_mb(pid: int) -> float:
    """Resident memory of ``pid`` and its descendants (MB), from /proc (0 where it cannot be read)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(entry.name))
    total, todo = 0.0, [pid]
    while todo:
        p = todo.pop()
        todo.extend(children.get(p, []))
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1]) / 1024.0
        except OSError:
            pass
    return total


def _bag_counts(bag: Path) -> dict[str, int]:
    from pie_deploy.recording.bag import open_bag

    return {topic: info.count for topic, info in open_bag(bag).topics.items()}


SHORT_S = 10.0  #: the short mode's run (s)


def soak(duration_s: float, stress: int, keep: Path | None, max_growth_mb: float, short: bool = False) -> int:
    work = Path(tempfile.mkdtemp(prefix="pie-soak-"))
    ports = {"command_port": _free_port(), "state_port": _free_port(), "state_bind_host": "127.0.0.1",
             "state_source_port": _free_port()}  # fmt: skip
    profile = work / "loopback.yaml"
    profile.write_text(json.dumps({"network": ports, "camera": {"stream_port": _free_port(socket.SOCK_STREAM)}}))
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cli = [sys.executable, "-m", "pie_deploy"]
    procs: list[subprocess.Popen] = []
    if stress:
        if shutil.which("stress-ng") is None:
            print("--stress: stress-ng is not installed (apt-get install stress-ng)", file=sys.stderr)
            return 2
        procs.append(subprocess.Popen(["stress-ng", "--cpu", str(stress), "-q"]))
    fake = subprocess.Popen([*cli, "fake-robot", "--profile", str(profile), "--duration", str(duration_s + 900)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)  # fmt: skip
    procs.append(fake)
    bag = work / "bag"
    samples: list[tuple[float, float]] = []
    try:
        assert fake.stdout is not None
        banner = [fake.stdout.readline(), fake.stdout.readline()]
        if not banner[1].startswith("depth camera:"):
            print("fake-robot did not start:", *banner, fake.stdout.read(), file=sys.stderr)
            return 1
        print(banner[0].strip(), banner[1].strip(), sep="\n")
        cmd = [*cli, "run", "--robot", "lite3", "--host", "127.0.0.1", "--camera", "fake", "--policy", str(POLICY),
               "--allow-sim-only", "--auto", "--duration", str(duration_s), "--profile", str(profile), "--quiet",
               "--record", str(bag), "--foxglove", "0", "--json"]  # fmt: skip
        t0 = time.monotonic()
        run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        out: dict[str, str] = {}

        def collect() -> None:
            out["stdout"], out["stderr"] = run.communicate()

        reader = threading.Thread(target=collect, daemon=True)
        reader.start()
        while run.poll() is None:
            samples.append((time.monotonic() - t0, _tree_rss_mb(run.pid)))
            time.sleep(1.0)
        reader.join(60)
        wall_s = time.monotonic() - t0
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(30)
                except subprocess.TimeoutExpired:
                    p.kill()
        if fake.stdout is not None:  # its last line: commands, states sent, overruns (> 50 ms behind)
            last = [line for line in fake.stdout.read().splitlines() if line.startswith("stopped:")]
            print("fake robot", *last)
    stdout, stderr = out.get("stdout", ""), out.get("stderr", "")
    try:
        summary = json.loads(stdout)
    except json.JSONDecodeError:
        print(f"run printed no summary (exit {run.returncode}):\n{stderr[-3000:]}", file=sys.stderr)
        return 1
    checks: list[tuple[str, bool, str]] = []
    checks.append(("exit 0, no fault, no loss of control",
                   run.returncode == 0 and summary["fault"] is None and not summary["control_losses"],
                   f"exit {run.returncode}, {summary['end_reason']}"))  # fmt: skip
    link, timing = summary["link"], summary["timing"]
    # memory: from the end of the stand-up (POLICY entered; recorder, live view and policy warm) to the end
    t_policy = next((t["t_s"] for t in summary["transitions"] if t["to"] == "POLICY"), None)
    t_end = summary["transitions"][-1]["t_s"] if summary["transitions"] else duration_s
    # The run's clock starts at CONNECT, seconds after the process (imports, the policy): align the samples on the
    # end instead (the release then takes the profile's release wait, 2 s, and the exit about a second).
    offset = (samples[-1][0] if samples else 0.0) - t_end - 3.0
    settled = [rss for t, rss in samples if t_policy is not None and t_policy + 5.0 <= t - offset <= t_end - 1.0]
    growth = (max(settled[-10:]) - settled[0]) if len(settled) > 10 else float("nan")
    if short:  # what it judges needs minutes; here: that it measured the run's processes at all
        read = [rss for _, rss in samples if rss > 0]
        checks.append(("entered POLICY", t_policy is not None,
                       f"at {t_policy:.1f} s" if t_policy is not None else "never"))  # fmt: skip
        last = read[-1] if read else 0.0
        checks.append(("resident memory sampled (run and its children)", len(read) >= 5,
                       f"{len(read)} of {len(samples)} samples read, {last:.0f} MB at the end"))  # fmt: skip
    else:
        checks.append((f"resident memory growth <= {max_growth_mb:g} MB", growth <= max_growth_mb,
                       f"{growth:+.1f} MB ({settled[0]:.0f} -> {settled[-1]:.0f} MB, run and its children)"
                       if settled else "no samples"))  # fmt: skip
    counts = _bag_counts(bag)
    policy_s = t_end - t_policy if t_policy is not None else 0.0
    expected = {**dict.fromkeys(PER_PERIOD, 50.0 * duration_s), **dict.fromkeys(PER_FRAME, 10.0 * duration_s),
                **dict.fromkeys(PER_POLICY_STEP, 50.0 * policy_s)}  # fmt: skip
    for topic, want in expected.items():
        got, off = counts.get(topic, 0), (counts.get(topic, 0) - want) / max(want, 1.0) * 100
        checks.append((f"bag {topic} within 1 % of rate x duration", abs(got - want) <= 0.01 * want,
                       f"{got} messages, expected {want:.0f} ({off:+.2f} %)"))  # fmt: skip
    if short:
        print(f"soak --short: {duration_s:g} s run, no timing figures")
    else:
        print(f"soak: {duration_s:g} s run ({wall_s:.0f} s wall), stress-ng --cpu {stress}" if stress else
              f"soak: {duration_s:g} s run ({wall_s:.0f} s wall), no added load")  # fmt: skip
        print(f"worst state gap (receiver, in control): {link['max_state_gap_ms']:.1f} ms; "
              f"{link['state_gaps']} gaps and {link['sender_stalls']} sender stalls past the robot's timeout")
        print(f"loop: compute p99 {timing['compute_p99_ms']:.2f} ms (max {timing['compute_max_ms']:.1f}), period "
              f"error p99 {timing['period_error_p99_ms']:.2f} ms (max {timing['period_error_max_ms']:.1f}), "
              f"{timing['overruns']} overruns, {timing['missed']} missed, {timing['rate_hz']:.2f} Hz")
    print(f"link: {link['valid_states']} states used, {link['dropped']} datagrams dropped")
    for w in summary.get("warnings", []):
        print(f"warning before the stand-up (not a fault): {w}")
    for name, ok, detail in checks:
        print(f"{'PASS' if ok else 'FAIL'}  {name}: {detail}")
    failed = [name for name, ok, _ in checks if not ok]
    if short:
        print(f"FAILED: {len(failed)} of {len(checks)} checks: {'; '.join(failed)}" if failed else
              f"short: all {len(checks)} checks ran and held: ok")  # fmt: skip
    if keep is not None:
        shutil.copytree(work, keep, dirs_exist_ok=True)
        print(f"kept: {keep}")
    shutil.rmtree(work, ignore_errors=True)
    return 1 if failed else 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="Seconds of run (default 600).")
    ap.add_argument("--stress", type=int, default=0, help="Start stress-ng --cpu N beside it (0: none).")
    ap.add_argument("--max-growth-mb", type=float, default=50.0)
    ap.add_argument("--keep", type=Path, help="Copy the bag and the profile here.")
    ap.add_argument("--short", action="store_true", help="CI: a 10 s soak, checks that its checks ran (no timing)")
    args = ap.parse_args()
    if not (10.0 <= args.duration <= 86400.0 and 0 <= args.stress <= 64):
        ap.error("--duration must be 10-86400 s and --stress 0-64")
    if args.short:
        sys.exit(soak(SHORT_S, args.stress, args.keep, args.max_growth_mb, short=True))
    sys.exit(soak(args.duration, args.stress, args.keep, args.max_growth_mb))


if __name__ == "__main__":
    main()
