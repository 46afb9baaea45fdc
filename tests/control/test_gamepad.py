"""The gamepad: mapping of a recorded XInput session, dead zone, command ranges, buttons, and losing the pad."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pie_deploy.control.inputs.gamepad import (
    CODES,
    EV_ABS,
    EV_KEY,
    Gamepad,
    GamepadMapping,
    GamepadState,
    StickAxis,
)
from pie_deploy.control.inputs.operator import OperatorEvent
from pie_deploy.errors import ConfigError
from tests.support.gamepad import DATA, RecordedPad, parse_evemu

RANGES = [(0.0, 1.5), (-0.5, 0.5), (-1.2, 1.2)]  # a card's command ranges: no backward vx


def _session_state() -> tuple[GamepadState, list]:
    events, absinfo = parse_evemu((DATA / "xinput_session.evemu").read_text())
    ranges = {code: (info.min, info.max) for code, info in absinfo.items()}
    return GamepadState(GamepadMapping().with_ranges(ranges), RANGES), events


def test_a_recorded_xinput_session_maps_to_commands_and_events() -> None:
    state, events = _session_state()
    seen = []
    commands = []
    for e in events:
        state.feed(e.type, e.code, e.value)
        seen += state.take_events()
        commands.append(state.command())
    commands = np.array(commands)
    # resting noise inside the dead zone: exactly zero
    assert np.all(commands[:6] == 0.0)
    # full forward on the left stick is the card's top speed; a little left is a little +vy; half right turns right
    assert commands[:, 0].max() == pytest.approx(1.5)
    assert 0.0 < commands[:, 1].max() < 0.5
    wz = commands[:, 2].min()
    assert -1.2 < wz < -0.3
    assert np.all(commands[-1] == 0.0)  # sticks back at rest
    assert seen == [
        OperatorEvent.START_POLICY,
        OperatorEvent.STOP,
        OperatorEvent.RESET,
        OperatorEvent.ESTOP,
        OperatorEvent.QUIT,
    ]  # presses only, not releases


@given(raw=st.integers(-32768, 32767), axis=st.sampled_from(["vx", "vy", "wz"]), dz=st.floats(0.0, 0.9))
def test_any_stick_reading_stays_inside_the_command_ranges(raw: int, axis: str, dz: float) -> None:
    state = GamepadState(GamepadMapping(dead_zone=dz), RANGES)
    code = getattr(state.mapping, axis).code
    state.feed(EV_ABS, code, raw)
    cmd = state.command()
    lo, hi = np.array(RANGES).T
    assert np.all(cmd >= lo) and np.all(cmd <= hi)
    if abs(StickAxis(code).normalise(raw)) <= dz:
        assert np.all(cmd == 0.0)


def test_dead_zone_edge_starts_at_zero_and_full_deflection_reaches_the_limit() -> None:
    state = GamepadState(GamepadMapping(dead_zone=0.2), RANGES)
    code = state.mapping.wz.code
    state.feed(EV_ABS, code, round(-0.2 * 32768))  # right stick left, exactly at the dead zone's edge
    assert state.command()[2] == pytest.approx(0.0, abs=1e-4)
    state.feed(EV_ABS, code, -32768)
    assert state.command()[2] == pytest.approx(1.2)
    state.feed(EV_ABS, code, 32767)
    assert state.command()[2] == pytest.approx(-1.2, abs=1e-3)


def test_losing_the_pad_stops_the_policy_and_zeroes_the_command() -> None:
    events, absinfo = parse_evemu((DATA / "xinput_session.evemu").read_text())
    forward = [e for e in events if e.type == EV_ABS][:6]  # up to full forward
    pad = Gamepad(RecordedPad(forward, absinfo, then="unplug"), GamepadMapping(), RANGES).open()
    assert pad.device.played.wait(2.0)
    pad._thread.join(2.0)
    assert pad.lost
    assert pad.poll(0.0) == [OperatorEvent.STOP]
    assert np.all(pad.command(0.0) == 0.0)
    pad.state.feed(EV_KEY, CODES["BTN_SOUTH"], 1)  # a lost pad says nothing more
    assert pad.poll(0.0) == []
    pad.close()


def test_closing_the_pad_is_not_a_loss() -> None:
    pad = Gamepad(RecordedPad.load("xinput_session.evemu"), GamepadMapping(), RANGES).open()
    assert pad.device.played.wait(2.0)
    assert OperatorEvent.QUIT in pad.poll(0.0)
    pad.close()
    assert not pad.lost and pad.poll(0.0) == []


def test_a_mapping_file_for_another_pad(tmp_path) -> None:
    f = tmp_path / "pad.yaml"
    f.write_text(
        "axes:\n  vx: {code: ABS_RY, invert: true, min: 0, max: 255}\n"
        "dead_zone: 0.05\nbuttons: {start: BTN_START, estop: 316}\n"
    )
    m = GamepadMapping.load(f)
    assert m.vx == StickAxis(CODES["ABS_RY"], True, 0, 255) and m.dead_zone == 0.05
    assert m.buttons["start"] == CODES["BTN_START"] and m.buttons["estop"] == 316
    assert m.buttons["stop"] == CODES["BTN_EAST"]  # the rest keeps the XInput defaults
    state = GamepadState(m, RANGES)
    state.feed(EV_ABS, CODES["ABS_RY"], 0)  # raw minimum, inverted: full forward
    assert state.command()[0] == pytest.approx(1.5)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("dead_zone: 1.0\n", "dead_zone: 1.0: must be within"),
        ("buttons: {jump: BTN_SOUTH}\n", "buttons.jump: not one of"),
        ("buttons: {start: BTN_NOPE}\n", "'BTN_NOPE' is not an evdev code"),
        ("sticks: {}\n", "unknown keys sticks"),
    ],
)
def test_a_bad_mapping_file_is_one_line(tmp_path, text: str, message: str) -> None:
    f = tmp_path / "pad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=message) as exc:
        GamepadMapping.load(f)
    assert "\n" not in str(exc.value)


@pytest.mark.skipif(not os.access("/dev/uinput", os.W_OK), reason="no /dev/uinput on this machine")
def test_a_virtual_pad_through_the_kernel() -> None:
    """Where /dev/uinput exists: a virtual XInput pad, found and read through evdev like a real one."""
    import time

    evdev = pytest.importorskip("evdev")
    from pie_deploy.control.inputs.gamepad import find_gamepad

    axis = evdev.AbsInfo(value=0, min=-32768, max=32767, fuzz=16, flat=128, resolution=0)
    caps = {
        EV_KEY: [CODES[b] for b in ("BTN_SOUTH", "BTN_EAST", "BTN_X", "BTN_TR", "BTN_SELECT")],
        EV_ABS: [(CODES["ABS_X"], axis), (CODES["ABS_Y"], axis), (CODES["ABS_RX"], axis)],
    }
    with evdev.UInput(caps, name="pie-deploy virtual pad") as ui:
        time.sleep(0.2)
        pad = Gamepad(find_gamepad(ui.device.path), GamepadMapping(), RANGES).open()
        try:
            ui.write(EV_ABS, CODES["ABS_Y"], -32768)
            ui.write(EV_KEY, CODES["BTN_SOUTH"], 1)
            ui.syn()
            deadline = time.monotonic() + 2.0
            while pad.command(0.0)[0] < 1.4 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert pad.command(0.0)[0] == pytest.approx(1.5) and pad.poll(0.0) == [OperatorEvent.START_POLICY]
        finally:
            pad.close()
