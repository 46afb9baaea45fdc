"""J60 frames: the driver's packer against the fake motor's independent decoder (and the reverse for replies),
round trips within one quantisation step, clamping without wrapping; the J60 bus against fake motors on
python-can's virtual bus: enable, control, status bits, set-home, silent motors, release."""

from __future__ import annotations

import uuid

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.j60 import can as j60
from hal.sim.fake_j60 import FakeJ60Bus, decode_request, encode_reply
from hal.types import JointCommand
from pie_deploy.config.profile import load_profile
from pie_deploy.errors import UserError

PROFILE = load_profile()
IDS = PROFILE.j60.motor_ids
CONTROL = dict(j60.CONTROL_LAYOUT)
REPLY = dict(j60.REPLY_LAYOUT)


def test_can_id_round_trip_and_range():
    for cmd in j60.J60Cmd:
        for mid in range(16):
            cid = j60.can_id(cmd, mid)
            assert cid == cmd << 5 | mid and cid < 0x800  # an 11-bit standard ID
            assert j60.split_can_id(cid) == (cmd, mid)
    for bad in ((4, 16), (64, 1), (4, -1)):
        with pytest.raises(ValueError):
            j60.can_id(*bad)


def test_control_frame_bytes_match_the_frame_description():
    # kp 3 puts its two low bits in d3's top bits; velocity's top bits fill d3's low six
    data, flags = j60.pack_control(position=40.0, velocity=40.0, kp=3.0, kd=51.0, torque=-40.0)
    assert not any(flags.values())
    assert data == bytes([0xFF, 0xFF, 0xFF, 0x3F | 0xC0, 0x00, 0xFF, 0x00, 0x00])
    data, _ = j60.pack_control(position=-40.0, velocity=-40.0, kp=1023.0, kd=0.0, torque=40.0)
    assert data == bytes([0, 0, 0, 0xC0, 0xFF, 0, 0xFF, 0xFF])


def _within_step(got: float, want: float, qty: j60.Quantity) -> bool:
    return abs(got - want) <= qty.step + 1e-9


@settings(max_examples=300, deadline=None)
@given(q=st.floats(-40, 40), dq=st.floats(-40, 40), kp=st.floats(0, 1023), kd=st.floats(0, 51), tau=st.floats(-40, 40))
def test_control_round_trip_within_one_step_through_the_independent_decoder(q, dq, kp, kd, tau):
    data, flags = j60.pack_control(q, dq, kp, kd, tau)
    assert not any(flags.values())
    motor = decode_request(data)
    mine = j60.unpack_control(data)
    for name, want in (("position", q), ("velocity", dq), ("kp", kp), ("kd", kd), ("torque", tau)):
        assert _within_step(motor[name], want, CONTROL[name])
        assert mine[name] == pytest.approx(motor[name], abs=1e-9)


@settings(max_examples=300, deadline=None)
@given(q=st.floats(-40, 40), dq=st.floats(-40, 40), tau=st.floats(-40, 40), temp=st.floats(-20, 200), src=st.booleans())
def test_reply_round_trip_within_one_step(q, dq, tau, temp, src):
    r = j60.unpack_reply(encode_reply(q, dq, tau, temp, src))
    assert _within_step(r.position, q, REPLY["position"]) and _within_step(r.velocity, dq, REPLY["velocity"])
    assert _within_step(r.torque, tau, REPLY["torque"]) and _within_step(r.temperature, temp, REPLY["temperature"])
    assert r.temperature_source == ("motor" if src else "driver")


def test_extremes_exact_and_out_of_range_clamped_and_flagged_never_wrapped():
    r = j60.unpack_reply(encode_reply(40.0, -40.0, 40.0, 200.0, False))
    assert (r.position, r.velocity, r.torque, r.temperature) == (40.0, -40.0, 40.0, 200.0)
    data, flags = j60.pack_control(41.0, -1e9, 2000.0, -1.0, float("nan"))
    assert flags == {"position": True, "velocity": True, "kp": True, "kd": True, "torque": True}
    motor = decode_request(data)
    assert motor["position"] == 40.0  # not wrapped round to -40
    assert motor["velocity"] == -40.0 and motor["kp"] == 1023.0 and motor["kd"] == 0.0
    assert motor["torque"] == -40.0  # non-finite: the range's end, flagged


@settings(max_examples=200, deadline=None)
@given(values=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=5, max_size=5))
def test_any_input_packs_to_eight_bytes_inside_each_range(values):
    data, flags = j60.pack_control(*values)
    assert len(data) == 8
    decoded = decode_request(data)
    for (name, qty), v in zip(j60.CONTROL_LAYOUT, [values[0], values[1], values[2], values[3], values[4]]):
        assert qty.lo <= decoded[name] <= qty.hi
        inside = np.isfinite(v) and qty.lo <= v <= qty.hi
        assert flags[name] == (not inside)


def test_status_word_bits():
    s = j60.unpack_status_word(bytes([0x00, 0b100101]))
    assert s.errors == ["over_voltage", "over_current", "can_timeout"]
    assert s.over_voltage and not s.under_voltage and not s.ok
    assert j60.unpack_status_word(b"\0\0").ok


# ------------------------------------------------------------------------------------------------ bus vs fake
@pytest.fixture
def channel() -> str:
    return f"j60-test-{uuid.uuid4().hex[:8]}"


def _bus(channel: str, **kw) -> j60.J60Bus:
    return j60.J60Bus(PROFILE, interface="virtual", channel=channel, reply_timeout_s=0.05, **kw)


def test_connect_control_and_release_against_fake_motors(channel):
    start = {mid: 0.1 * k for k, mid in enumerate(IDS)}
    with FakeJ60Bus(IDS, channel=channel, initial_positions=start) as fake:
        bus = _bus(channel)
        bus.connect()
        assert all(m.enabled for m in fake.motors.values())
        first = bus.read_state()
        np.testing.assert_allclose(first.q, [start[mid] for mid in IDS], atol=REPLY["position"].step)
        assert first.stamp > 0 and bus.temperature_source[0] == "motor"
        target = PROFILE.stand.pose_array
        for _ in range(300):
            bus.send(JointCommand.hold(target, 20.0, 1.0))
        state = bus.read_state()
        np.testing.assert_allclose(state.q, target, atol=0.02)
        assert state.temperature[0] == pytest.approx(35.0, abs=2.0)
        assert sum(bus.stats.missing_replies) == 0
        # the motor saw what the card asked for, within one step
        req = fake.motors[IDS[4]].last_request
        assert _within_step(req["position"], target[4], CONTROL["position"]) and req["kp"] == pytest.approx(20, abs=1)
        # out of the joint's range: clamped to the profile's limit before it reaches the motor
        wild = JointCommand.hold(np.full(12, 5.0), 20.0, 1.0)
        bus.send(wild)
        assert fake.motors[IDS[2]].last_request["position"] == pytest.approx(PROFILE.joints.upper[2], abs=0.002)
        assert bus.stats.clamped_commands == 1
        bus.disconnect()
        assert not any(m.enabled for m in fake.motors.values())
        assert fake.motors[IDS[0]].last_request["kp"] == 0.0
        assert fake.motors[IDS[0]].last_request["kd"] == pytest.approx(PROFILE.damping.release_kd, abs=0.2)
        bus.disconnect()  # idempotent


def test_silent_motor_is_named_and_the_others_are_disabled(channel):
    with FakeJ60Bus(IDS, channel=channel, silent={IDS[2]}) as fake:
        with pytest.raises(UserError) as info:
            _bus(channel).connect()
        msg = str(info.value)
        assert msg.startswith(f"no reply from J60 motor {IDS[2]} (FL_Knee) on virtual channel {channel} within 50 ms")
        assert "check its power, wiring and CAN ID" in msg and "\n" not in msg
        assert not any(m.enabled for m in fake.motors.values())
        assert all(not m.last_request for m in fake.motors.values())  # no control frame reached any motor


def test_motor_error_bits_refuse_to_connect(channel):
    with FakeJ60Bus(IDS, channel=channel) as fake:
        fake.motors[IDS[7]].status_word = 1 << 3
        with pytest.raises(UserError, match=r"J60 motor 8 \(HL_HipY\) reports motor_over_temperature"):
            _bus(channel).connect()
        assert not any(m.enabled for m in fake.motors.values())


def test_set_home_and_status(channel):
    with FakeJ60Bus(IDS, channel=channel, initial_positions={IDS[0]: 0.7}) as fake:
        bus = _bus(channel)
        bus.connect()
        assert bus.read_state().q[0] == pytest.approx(0.7, abs=1e-4)
        bus.set_home([0])
        bus.send(JointCommand.damping(1.0))
        assert bus.read_state().q[0] == pytest.approx(0.0, abs=1e-3)
        fake.motors[IDS[5]].status_word = 1 << 5
        status = bus.read_status()
        assert status[5].can_timeout and status[0].ok
        bus.disconnect()


def test_unopenable_interface_is_one_line():
    bus = j60.J60Bus(PROFILE, interface="socketcan", channel="nonexistent-can9")
    with pytest.raises(UserError, match=r"cannot open CAN socketcan channel nonexistent-can9 at 1000000 bit/s"):
        bus.connect()
