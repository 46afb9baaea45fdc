"""The bad-input corpus: one table of cases across every verb, each of which must end with exit code 2, exactly
one line on stderr (``error: ...``), no traceback, and nothing sent to a robot, before any work or motion.

The table is data: later work adds rows (``CASES``). Most cases run in-process through the real console entry
point (`pie_deploy.cli.run`, the code a shell reaches); a sample runs as real subprocesses. Placeholders in
the arguments are files made once per module: ``{BIN}`` random bytes, ``{NONUTF8}`` YAML in Latin-1, ``{DIR}`` a
directory, ``{EMPTY}`` an empty file, ``{UNDER_FILE}`` a path below a regular file (cannot be created), ``{OUT}`` a
fresh output path, ``{BLIND}`` the blind reference policy, ``{BAGDIR}`` an empty directory, ``{PLAIN}`` a regular
text file, ``{NOT_A_BAG}`` an ``.mcap`` holding the MCAP magic and then random bytes (no header record),
``{OTHER_FORMAT}`` a PNG named ``.mcap``, ``{BAD_BAG_DIR}`` a folder whose only bag is such a file.
"""

from __future__ import annotations

import io
import subprocess
import sys
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pytest

from tests.support.paths import BLIND_POLICY

BAD_FLOATS = ("nan", "inf", "-inf", "-1", "1e309")
BAD_INTS = ("-1", "abc", "1.5", "99999999999999999999")


def _row(verb: str, base: list[str], option: str, values, ids: str | None = None) -> list[tuple[str, list[str]]]:
    return [(f"{verb} {option} {v}", [*verb.split(), *base, option, v]) for v in values]


RUN = ["--policy", "{BLIND}", "--duration", "0.5", "--quiet"]
RUN_LITE3 = ["--robot", "lite3", "--host", "127.0.0.1", "--policy", "{BLIND}", "--dry-run", "--auto", "--duration",
             "0.5", "--quiet"]  # fmt: skip
TRIAL = ["--terrain", "flat", "--policy", "{BLIND}", "--duration", "0.5", "--out", "{OUT}"]
FAKE = ["--physics", "joints", "--state-source-port", "0", "--duration", "0.2", "--command-port", "0"]
CHECK = ["--policy", "{BLIND}", "--skip-trials"]
EXPORT = ["--kind", "mlp", "--steps", "2", "--out", "{OUT}.onnx"]
CAM = ["--no-write", "--yes", "--frames", "1"]
IMU = ["--no-write", "--yes", "--rest-s", "0.2", "--rotation-s", "2"]
JOINTS = ["--no-write", "--yes", "--no-move"]
INSPECT = ["--policy", "{BLIND}", "--runs", "5"]
TRAIN = ["--steps", "1", "--envs", "1", "--out", "{OUT}"]

CASES: list[tuple[str, list[str]]] = [
    # ---- unknown verbs, options, choices ----
    ("no such verb", ["fly"]),
    *[(f"{v} unknown option", [*v.split(), "--no-such-option"]) for v in (
        "run", "record trial", "record recover", "report", "parity", "calibrate camera", "calibrate imu",
        "calibrate joints", "export", "inspect", "sim-check", "fake-robot", "train", "sysid")],
    ("run --robot moon", ["run", "--robot", "moon"]),
    ("run --spawn flying", ["run", *RUN, "--spawn", "flying"]),
    ("record trial --robot moon", ["record", "trial", "--robot", "moon"]),
    ("record trial --storage tape", ["record", "trial", *TRIAL, "--storage", "tape"]),
    ("export --kind rnn", ["export", "--kind", "rnn"]),
    ("fake-robot --physics bullet", ["fake-robot", "--physics", "bullet"]),
    ("fake-robot --spawn flying", ["fake-robot", "--spawn", "flying"]),
    ("fake-robot --faults sideways", ["fake-robot", "--faults", "sideways"]),
    ("calibrate camera --robot moon", ["calibrate", "camera", "--robot", "moon"]),
    # ---- numbers: run ----
    *_row("run", ["--policy", "{BLIND}", "--quiet"], "--duration", (*BAD_FLOATS, "0")),
    *_row("run", RUN, "--level", ("0", "11", "-3", "abc")),
    ("run --level without --terrain", ["run", *RUN, "--level", "3"]),
    *_row("run", RUN, "--terrain", ("lava", "{BIN}", "{DIR}", "{NONUTF8}")),
    *_row("run", RUN, "--cmd", ("nan,0,0", "1,2", "a,b,c", "inf,0,0", "1e309,0,0", "0,0,0,0")),
    *_row("run", RUN, "--cpu", ("-1", "4096", "abc")),
    *_row("run", RUN, "--rt-priority", ("-1", "100", "abc")),  # 0 is normal scheduling
    *_row("run", RUN, "--policy", ("{BIN}", "{DIR}", "{EMPTY}", "{NONUTF8}", "missing.onnx")),
    *_row("run", RUN, "--card", ("{BIN}", "{DIR}", "{NONUTF8}", "missing.yaml")),
    *_row("run", RUN, "--profile", ("{BIN}", "{DIR}", "{NONUTF8}", "missing.yaml", "{EMPTY_LIST}")),
    *_row("run", RUN, "--cmd-profile", ("{BIN}", "{DIR}", "{NONUTF8}", "{EMPTY}", "missing.csv")),
    *_row("run", RUN, "--record", ("{UNDER_FILE}", "{BLIND}")),
    *_row("run", RUN, "--video", ("{UNDER_FILE}.mp4", "{OUT}.gif")),
    *_row("run", RUN_LITE3, "--host", ("", "no such host", "999.1.1.1")),
    *[(f"run profile {name}", ["run", *RUN, "--profile", "{YAML:" + yaml + "}"]) for name, yaml in (
        ("watchdog_periods 0", "network: {watchdog_periods: 0}"),
        ("command_port 0", "network: {command_port: 0}"),
        ("state_port 70000", "network: {state_port: 70000}"),
        ("max_roll_deg 1000", "safety: {max_roll_deg: 1000}"),
        ("max_target_step 100", "safety: {max_target_step: 100}"),
        ("crouch_duration_s -1", "stand: {crouch_duration_s: -1}"),
        ("rise_duration_s nan", "stand: {rise_duration_s: .nan}"),
        ("stale periods 0", "safety: {state_stale_periods: 0}"),
        ("kd inf", "damping: {kd: .inf}"),
        ("torque 2 values", "joints: {torque_limit: [1, 2]}"),
        ("unknown key", "safety: {max_speed: 3}"),
        ("top-level list", "[1, 2, 3]"),
        ("camera fps 0", "camera: {fps: 0}"),
        ("temperature order", "safety: {motor_temp_warn_c: 100, motor_temp_max_c: 90}"),
        ("robot timeout 0", "network: {robot_command_timeout_s: 0}"),
    )],
    # ---- numbers: record ----
    *_row("record trial", TRIAL[:-2], "--duration", ("nan", "inf", "-1", "0")),
    *_row("record trial", TRIAL, "--level", ("0", "11", "abc")),
    *_row("record trial", TRIAL, "--seed", ("-1", "abc", "1.5")),
    *_row("record trial", TRIAL, "--cmd", ("nan,0,0", "1,2", "a,b,c")),
    *_row("record trial", TRIAL, "--terrain", ("lava", "step-L99")),
    *_row("record trial", TRIAL[:-2], "--out", ("{UNDER_FILE}", "{BLIND}")),
    *_row("record trial", TRIAL, "--policy", ("{BIN}", "{DIR}", "missing.onnx")),
    *_row("record trial", TRIAL, "--profile", ("{BIN}", "{NONUTF8}", "{DIR}")),
    ("record recover not a bag", ["record", "recover", "{BIN}"]),
    ("record recover directory without a bag", ["record", "recover", "{BAGDIR}"]),
    ("record recover missing", ["record", "recover", "missing-bag"]),
    ("record recover non-utf8", ["record", "recover", "{NONUTF8}"]),
    ("record recover random bytes after the magic", ["record", "recover", "{NOT_A_BAG}"]),
    ("record recover another format", ["record", "recover", "{OTHER_FORMAT}"]),
    ("record recover a plain file", ["record", "recover", "{PLAIN}"]),
    ("report random bytes after the magic", ["report", "{NOT_A_BAG}", "--no-html"]),
    ("report an unreadable bag alone in a folder", ["report", "{BAD_BAG_DIR}", "--no-html"]),
    # ---- report, parity ----
    *_row("report", ["{BAGDIR}"], "--detailed", ("-1", "abc")),
    ("report missing", ["report", "missing-dir"]),
    ("report on a file", ["report", "{BIN}", "--no-html"]),
    ("report unwritable html", ["report", "{BAGDIR}", "--report", "{UNDER_FILE}.html"]),
    ("report html under /proc", ["report", "{BAGDIR}", "--report", "/proc/x.html"]),
    *[(f"parity {o} {v}", ["parity", "{BIN}", o, v]) for o in ("--tol", "--depth-tol", "--action-tol")
      for v in ("nan", "inf", "-1")],
    ("parity missing log", ["parity", "missing.npz"]),
    ("parity directory", ["parity", "{DIR}"]),
    ("parity binary log", ["parity", "{BIN}"]),
    # ---- calibrate ----
    *_row("calibrate camera", CAM, "--frames", ("0", "-1", "abc")),
    *_row("calibrate camera", CAM, "--box-distance", ("nan", "inf", "-1", "0")),
    *_row("calibrate camera", CAM, "--sim-pitch-error", ("nan", "inf", "1e309", "100")),
    *_row("calibrate camera", CAM, "--sim-roll-error", ("nan", "inf")),
    *_row("calibrate camera", CAM, "--sim-height-error", ("nan", "inf", "5")),
    *_row("calibrate camera", CAM, "--sim-depth-scale", ("nan", "inf", "0", "-1")),
    *_row("calibrate camera", CAM, "--sim-size", ("0x0", "axb", "100", "-5x10", "100000x100000")),
    *_row("calibrate camera", CAM, "--policy", ("{BIN}", "{DIR}")),
    *_row("calibrate camera", CAM, "--profile", ("{BIN}", "{NONUTF8}")),
    *_row("calibrate camera", ["--yes", "--frames", "1"], "--out", ("{UNDER_FILE}", "{DIR}", "/proc/x.yaml")),
    *_row("calibrate imu", IMU[:-4], "--rest-s", ("nan", "inf", "0", "-1")),
    *_row("calibrate imu", IMU[:-2], "--rotation-s", ("nan", "inf", "0", "1")),
    *_row("calibrate joints", JOINTS, "--tolerance", ("nan", "inf", "-1", "0")),
    *_row("calibrate joints", JOINTS, "--amplitude", ("nan", "inf", "-0.1", "1")),
    *_row("calibrate joints", JOINTS, "--kp", ("nan", "inf", "-1", "1000")),
    *_row("calibrate joints", JOINTS, "--pose", ("sitting", "1,2,3", "nan,0,0,0,0,0,0,0,0,0,0,0",
                                                 "0,0,inf,0,0,0,0,0,0,0,0,0",
                                                 "0,-0.8,1.6,0,-0.8,1.6,0,-0.8,1.6,0,-0.8,9")),
    *_row("calibrate joints", JOINTS, "--sim-offset", ("FL_Knee=nan", "nojoint=0.1", "FL_Knee", "FL_Knee=inf")),
    *_row("calibrate joints", JOINTS, "--sim-swap", ("FL_HipY", "FL_HipY,nojoint", "FL_HipY,FL_HipY")),
    *_row("calibrate joints", JOINTS, "--sim-sign", ("nojoint",)),
    # ---- export, inspect ----
    *_row("export", EXPORT, "--steps", ("0", "-1", "abc")),
    *_row("export", EXPORT, "--seed", ("-1", "abc")),
    *_row("export", EXPORT, "--card", ("{BIN}", "{NONUTF8}", "{DIR}", "missing.yaml")),
    *_row("export", EXPORT, "--key-map", ("{BIN}", "{NONUTF8}", "{DIR}")),
    *_row("export", EXPORT[:-2], "--out", ("{UNDER_FILE}.onnx", "{DIR}", "/proc/x.onnx")),
    ("export checkpoint binary", ["export", "{BIN}", *EXPORT]),
    ("export checkpoint directory", ["export", "{DIR}", *EXPORT]),
    *_row("inspect", INSPECT, "--runs", ("0", "-1", "abc")),
    *_row("inspect", INSPECT, "--threads", ("0", "-1", "4096")),
    *_row("inspect", ["--runs", "5"], "--policy", ("{BIN}", "{DIR}", "{EMPTY}", "missing.onnx")),
    *_row("inspect", INSPECT, "--card", ("{BIN}", "{NONUTF8}")),
    # ---- sim-check ----
    *_row("sim-check", CHECK, "--workers", ("0", "-1", "4096")),
    *_row("sim-check", CHECK, "--robots", ("0", "-1")),
    *_row("sim-check", CHECK, "--columns", ("0", "-1")),
    *_row("sim-check", CHECK, "--seed", ("-1", "abc")),
    *_row("sim-check", CHECK, "--budget-ms", ("nan", "inf", "0", "-1")),
    *_row("sim-check", CHECK, "--target-slowdown", ("nan", "inf", "0", "-1")),
    *_row("sim-check", CHECK, "--suite", ("no-such-suite", "{BIN}", "{NONUTF8}", "{DIR}")),
    *_row("sim-check", CHECK, "--level", ("0", "11", "3-1", "a")),
    *_row("sim-check", CHECK, "--terrain", ("lava",)),
    *_row("sim-check", CHECK, "--replay", ("not-a-trial-id",)),
    *_row("sim-check", CHECK, "--report", ("{UNDER_FILE}.html", "{OUT}.pdf")),
    *_row("sim-check", CHECK, "--out", ("{UNDER_FILE}",)),
    *_row("sim-check", CHECK, "--record", ("{UNDER_FILE}",)),
    *_row("sim-check", ["--skip-trials"], "--policy", ("{BIN}", "{DIR}", "missing.onnx")),
    ("sim-check skip both", ["sim-check", *CHECK, "--skip-contract"]),
    # ---- fake-robot ----
    *_row("fake-robot", FAKE[:-4], "--duration", ("nan", "inf", "-1", "1e309")),
    *_row("fake-robot", FAKE, "--rate-hz", ("nan", "inf", "0", "-5", "1e9")),
    *_row("fake-robot", FAKE, "--timeout-ms", ("nan", "inf", "0", "-5")),
    *_row("fake-robot", FAKE, "--loss", ("nan", "-0.1", "1.5")),
    *_row("fake-robot", FAKE, "--duplicate", ("nan", "2")),
    *_row("fake-robot", FAKE, "--reorder", ("nan", "-1")),
    *_row("fake-robot", FAKE, "--delay-ms", ("nan", "inf", "-1")),
    *_row("fake-robot", FAKE, "--jitter-ms", ("nan", "inf", "-1")),
    *_row("fake-robot", FAKE[:-2], "--command-port", ("-1", "70000", "abc")),
    *_row("fake-robot", FAKE, "--state-port", ("0", "-1", "70000")),
    *_row("fake-robot", FAKE, "--blackout", ("sideways:1@2", "to-robot:nan@1", "to-robot:1@-1", "to-robot:0@1",
                                             "to-robot", "to-robot:1@inf")),
    *_row("fake-robot", FAKE, "--temperature", ("nan", "inf", "-300", "1000")),
    *_row("fake-robot", FAKE, "--seed", ("-1", "abc")),
    *_row("fake-robot", FAKE, "--rt-priority", ("-1", "100", "abc")),
    *_row("fake-robot", FAKE, "--state-source-port", ("-1", "70000", "abc")),
    *_row("fake-robot", FAKE, "--profile", ("{BIN}", "{NONUTF8}", "{DIR}")),
    # ---- train, sysid ----
    *_row("train blind", TRAIN, "--steps", ("0", "-1", "abc")),
    *_row("train blind", TRAIN, "--envs", ("0", "-1", "abc")),
    *_row("train blind", TRAIN, "--seed", ("-1", "abc")),
    *_row("train blind", TRAIN, "--resume", ("{BIN}", "missing.pt")),
    *_row("train blind", TRAIN[:-2], "--out", ("{UNDER_FILE}",)),
    *_row("train pie", TRAIN, "--teacher", ("missing.pt", "{BIN}", "{DIR}")),
    *_row("train blind", TRAIN, "--teacher", ("missing.pt",)),
    *_row("train pie", TRAIN, "--step-share", ("nan", "inf", "-0.1", "1.5", "abc")),
    *_row("train blind", TRAIN, "--step-share", ("0.5",)),
    *_row("train pie", TRAIN, "--max-level", ("-1", "41", "nan", "2.5", "abc")),
    *_row("train pie", TRAIN, "--end-past", ("nan", "inf", "-1", "2", "abc")),
    *_row("train blind", TRAIN, "--end-past", ("3",)),
    *_row("train pie", TRAIN, "--step-spread", ("-1", "3", "nan", "1.5", "abc")),
    *_row("train blind", TRAIN, "--step-spread", ("1",)),
    *_row("train pie", TRAIN, "--teacher-for", ("gap", "=x.pt", "gap=", "gap=missing.pt", "gap={BIN}", "ramp={BLIND}")),
    *_row("train teacher", TRAIN, "--teacher-for", ("gap=policies/checkpoints/parkour_gap_1.pt",)),
    *_row("train teacher", TRAIN, "--entropy-coef", ("nan", "inf", "-0.01", "0.2", "abc")),
    *_row("train pie", TRAIN, "--entropy-coef", ("0.005",)),
    *_row("train teacher", TRAIN, "--revisit", ("nan", "inf", "-0.1", "1.5", "abc")),
    *_row("train blind", TRAIN, "--revisit", ("0.2",)),
    *_row("train pie", TRAIN, "--realsense", ("nan", "inf", "-1", "11", "abc")),
    *_row("train teacher", TRAIN, "--realsense", ("1",)),
    *_row("train pie", TRAIN, "--realsense-share", ("nan", "inf", "-0.1", "1.5", "abc")),
    *_row("train pie", TRAIN, "--realsense-share", ("0.5",)),  # without the RealSense camera
    *_row("train pie", TRAIN, "--seq-len", ("1", "51", "-5", "2.5", "abc")),
    *_row("train teacher", TRAIN, "--seq-len", ("10",)),
    *_row("train pie", TRAIN, "--batch-seqs", ("0", "1025", "-1", "abc")),
    *_row("train blind", TRAIN, "--batch-seqs", ("8",)),
    *_row("train pie", TRAIN, "--updates-per-iter", ("0", "65", "-1", "2.5", "abc")),
    *_row("train blind", TRAIN, "--updates-per-iter", ("8",)),
    *_row("train pie", TRAIN, "--height-map-weight", ("-1", "nan", "inf", "101", "abc")),
    *_row("train teacher", TRAIN, "--height-map-weight", ("1",)),
    *_row("train pie", TRAIN, "--focus", ("-0.1", "nan", "inf", "1.5", "abc")),
    *_row("train teacher", TRAIN, "--focus", ("0.5",)),
    *_row("train pie", TRAIN, "--learning-rate", ("0", "-1e-4", "nan", "inf", "0.1", "abc")),
    *_row("train teacher", TRAIN, "--learning-rate", ("1e-4",)),
    *_row("train teacher", TRAIN, "--size-jitter", ("nan", "inf", "-0.1", "1.5", "abc")),
    *_row("train blind", TRAIN, "--size-jitter", ("0.5",)),
    *_row("train teacher", TRAIN, "--track-chain", ("nan", "0", "-1", "5", "1.5", "abc")),
    *_row("train blind", TRAIN, "--track-chain", ("2",)),
    *_row("train teacher", TRAIN, "--track-torso", ("maybe", "", "END", "nan")),
    *_row("train blind", TRAIN, "--track-torso", ("penalty",)),
    *_row("sysid", ["{BAGDIR}", "--no-write"], "--max-s", ("nan", "inf", "0", "-1")),
    *_row("sysid", ["{BAGDIR}", "--no-write"], "--iterations", ("0", "-1", "abc")),
    ("sysid missing runs", ["sysid", "missing-dir", "--no-write"]),
    ("sysid binary run", ["sysid", "{BIN}", "--no-write"]),
    # ---- a directory where a file is expected: said so, not "not found" ----
    ("sim-check positional POLICY directory", ["sim-check", "{DIR}", "--skip-trials"]),
    *_row("sim-check", CHECK, "--card", ("{DIR}", "missing.yaml")),
    *_row("sim-check", CHECK, "--model", ("{DIR}",)),
]

#: What the error line must say, for the cases where the words matter (case name -> text in the line).
MESSAGES: dict[str, str] = {
    **{name: "is a directory, expected a policy file" for name in (
        "run --policy {DIR}", "record trial --policy {DIR}", "inspect --policy {DIR}", "sim-check --policy {DIR}",
        "sim-check positional POLICY directory", "calibrate camera --policy {DIR}")},
    **{name: "is a directory, expected a YAML file" for name in (
        "run --card {DIR}", "run --profile {DIR}", "record trial --profile {DIR}", "export --card {DIR}",
        "fake-robot --profile {DIR}")},
    "sim-check --card {DIR}": "is a directory, expected a card file",
    "sim-check --model {DIR}": "is a directory, expected a model file",
    "parity directory": "is a directory, expected a log file",
    "export checkpoint directory": "is a directory, expected a checkpoint",
    "export --out {DIR}": "is a directory, expected a file name",
    "run --policy missing.onnx": "missing.onnx: policy file not found",
    # the issue-28 cases: refused for the right reason, before any work
    **{f"parity {o} {v}": f"{o} {v}: must be a number" for o in ("--tol", "--depth-tol", "--action-tol")
       for v in ("nan", "inf", "-1")},
    "report --detailed -1": "--detailed -1: must be a number",
    "calibrate camera --out /proc/x.yaml": "cannot be created",
    "export --out /proc/x.onnx": "cannot be created",
    "report html under /proc": "cannot be created",
    "calibrate joints --pose nan,0,0,0,0,0,0,0,0,0,0,0": "FL_HipX = nan rad is not inside its range",
    "calibrate joints --pose 0,0,inf,0,0,0,0,0,0,0,0,0": "= inf rad is not inside its range",
    "calibrate joints --pose 0,-0.8,1.6,0,-0.8,1.6,0,-0.8,1.6,0,-0.8,9": "= 9 rad is not inside its range",
    "record recover random bytes after the magic": "no complete header record after the magic",
    "record recover another format": "not an MCAP file (bad magic)",
    "record recover a plain file": "not an MCAP recording",
    "record recover directory without a bag": "not an MCAP recording",
    "report random bytes after the magic": "no complete header record after the magic",
    "report an unreadable bag alone in a folder": "no readable bags under",
    "sim-check --card missing.yaml": "missing.yaml: card file not found",
}

#: A sample of the table run as real subprocesses too (the shell's view: stderr, exit status).
SUBPROCESS_SAMPLE = [name for i, (name, _) in enumerate(CASES) if i % 25 == 0]


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, str]:
    root = tmp_path_factory.mktemp("bad-input")
    (root / "bin").write_bytes(bytes(range(256)) * 8)
    (root / "latin1.yaml").write_bytes("name: caf\xe9\nsafety: {max_roll_deg: 30}\n".encode("latin-1"))
    (root / "dir").mkdir()
    (root / "bags").mkdir()
    (root / "empty").write_bytes(b"")
    (root / "empty_list.yaml").write_text("[]\n")
    (root / "plain").write_text("a regular file\n")
    rng = np.random.default_rng(0)
    (root / "not_a_bag.mcap").write_bytes(b"\x89MCAP0\r\n" + rng.bytes(4096))
    (root / "png.mcap").write_bytes(b"\x89PNG\r\n\x1a\n" + rng.bytes(512))
    (root / "bad_bag_dir").mkdir()
    (root / "bad_bag_dir" / "only.mcap").write_bytes(b"\x89MCAP0\r\n" + rng.bytes(4096))
    return {
        "PLAIN": str(root / "plain"),
        "NOT_A_BAG": str(root / "not_a_bag.mcap"),
        "OTHER_FORMAT": str(root / "png.mcap"),
        "BAD_BAG_DIR": str(root / "bad_bag_dir"),
        "BIN": str(root / "bin"),
        "NONUTF8": str(root / "latin1.yaml"),
        "DIR": str(root / "dir"),
        "BAGDIR": str(root / "bags"),
        "EMPTY": str(root / "empty"),
        "EMPTY_LIST": str(root / "empty_list.yaml"),
        "UNDER_FILE": str(root / "plain" / "out"),
        "OUT": str(root / "out"),
        "BLIND": str(BLIND_POLICY),
        "ROOT": str(root),
    }


def _args(raw: list[str], files: dict[str, str], name: str) -> list[str]:
    out = []
    for a in raw:
        if a.startswith("{YAML:"):
            path = Path(files["ROOT"]) / f"profile-{abs(hash(name))}.yaml"
            path.write_text(a[len("{YAML:"):-1] + "\n")
            a = str(path)
        for key, value in files.items():
            a = a.replace("{" + key + "}", value)
        out.append(a)
    return out


@pytest.fixture
def no_robot(monkeypatch):
    """Record any attempt to reach a robot: every case must leave this empty."""
    reached: list[str] = []
    from hal.j60.can import J60Bus
    from hal.lite3.udp import Lite3UdpBus
    from hal.sim.fake_lite3 import FakeLite3

    monkeypatch.setattr(Lite3UdpBus, "connect", lambda self: reached.append("lite3 connect"))
    monkeypatch.setattr(Lite3UdpBus, "send", lambda self, cmd: reached.append("lite3 send"))
    monkeypatch.setattr(J60Bus, "connect", lambda self: reached.append("j60 connect"))
    monkeypatch.setattr(FakeLite3, "start", lambda self: reached.append("fake robot started") or self)
    return reached


def _in_process(args: list[str], monkeypatch) -> tuple[int, str, str]:
    from pie_deploy import cli

    out, err = io.StringIO(), io.StringIO()
    monkeypatch.setattr(sys, "argv", ["pie-deploy", *args])
    code = 0
    with redirect_stdout(out), redirect_stderr(err):
        try:
            cli.run()
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
    return code, out.getvalue(), err.getvalue()


def _assert_refused(name: str, code: int, out: str, err: str) -> None:
    lines = [line for line in err.splitlines() if line.strip()]
    assert "Traceback" not in err + out, f"{name}: traceback\n{err}"
    assert code == 2, f"{name}: exit {code}\nstdout: {out[-800:]}\nstderr: {err[-800:]}"
    assert len(lines) == 1 and lines[0].startswith("error: "), f"{name}: stderr is not one error line: {lines}"
    assert MESSAGES.get(name, "") in lines[0], f"{name}: the line does not say {MESSAGES[name]!r}: {lines[0]}"


@pytest.mark.parametrize(("name", "raw"), CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_exit_2_and_moves_nothing(name, raw, files, no_robot, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # relative "missing" paths and default outputs land in a fresh directory
    code, out, err = _in_process(_args(raw, files, name), monkeypatch)
    _assert_refused(name, code, out, err)
    assert no_robot == [], f"{name}: reached a robot: {no_robot}"


def test_the_corpus_covers_every_verb_and_is_large():
    verbs = {tuple(raw[:2]) if raw[0] in ("record", "calibrate") else (raw[0],) for _, raw in CASES}
    expected = {("run",), ("record", "trial"), ("record", "recover"), ("report",), ("parity",),
                ("calibrate", "camera"), ("calibrate", "imu"), ("calibrate", "joints"), ("export",), ("inspect",),
                ("sim-check",), ("fake-robot",), ("train",), ("sysid",)}  # fmt: skip
    assert expected <= verbs and len(CASES) >= 250 and len({n for n, _ in CASES}) == len(CASES)
    assert set(MESSAGES) <= {n for n, _ in CASES}


@pytest.mark.parametrize("name", SUBPROCESS_SAMPLE)
def test_a_sample_as_real_processes(name, files, tmp_path):
    raw = dict(CASES)[name]
    proc = subprocess.run([sys.executable, "-m", "pie_deploy", *_args(raw, files, name)], capture_output=True,
                          text=True, timeout=300, cwd=tmp_path)  # fmt: skip
    _assert_refused(name, proc.returncode, proc.stdout, proc.stderr)
