"""Motion SDK wire format: layouts match the reference struct layout byte for byte, round trips for every field
including extremes, out-of-range values clamped and flagged (never wrapped), malformed datagrams refused."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hal.lite3 import sdk
from hal.types import JointCommand
from pie_deploy.config.profile import load_profile

PROFILE = load_profile()
LIMITS = sdk.CommandLimits.from_profile(PROFILE)
F32_MAX = sdk.F32_MAX

# The reference layouts, written with struct from the protocol description (independent of the numpy dtypes).
REF_HEADER = struct.Struct("<3I")
REF_COMMAND = struct.Struct("<3I60f")
REF_STATE = struct.Struct("<3I I i 9f 48f 4x 12d")


def _command(rng: np.random.Generator) -> JointCommand:
    lo, hi = LIMITS.bounds()
    m = rng.uniform(lo, hi)
    return JointCommand(q=m[:, 0], dq=m[:, 1], tau_ff=m[:, 2], kp=m[:, 3], kd=m[:, 4])


def test_sizes_and_header_only_codes():
    assert REF_COMMAND.size == sdk.COMMAND_DATAGRAM_SIZE == 252
    assert REF_STATE.size == sdk.STATE_DATAGRAM_SIZE == 348
    for code in (sdk.CODE_TAKE_CONTROL, sdk.CODE_RELEASE_CONTROL, sdk.CODE_ZERO_POSE):
        data = sdk.pack_simple(code)
        assert data == REF_HEADER.pack(code, 0, 0)
        assert sdk.classify(data) == code
    with pytest.raises(ValueError):
        sdk.pack_simple(sdk.CODE_JOINT_COMMAND)


@given(
    code=st.integers(0, 2**32 - 1),
    value=st.integers(0, 2**32 - 1),
    type_=st.integers(0, 255),
    count=st.integers(0, 2**24 - 1),
)
def test_header_round_trip_every_field_to_its_extremes(code, value, type_, count):
    data = sdk.pack_header(code, value, type_, count)
    assert data == REF_HEADER.pack(code, value, type_ | count << 8)
    assert sdk.unpack_header(data) == sdk.Header(code, value, type_, count)


def test_header_fields_out_of_range_are_refused_not_wrapped():
    for bad in ((2**32, 0, 0, 0), (1, -1, 0, 0), (1, 0, 256, 0), (1, 0, 0, 2**24)):
        with pytest.raises(ValueError):
            sdk.pack_header(*bad)


def test_joint_command_layout_matches_reference_and_round_trips():
    rng = np.random.default_rng(1)
    for _ in range(50):
        cmd = _command(rng)
        data, report = sdk.pack_joint_command(cmd, LIMITS)
        assert report.ok
        ref = REF_COMMAND.pack(0x0111, 240, 1, *np.stack([cmd.q, cmd.dq, cmd.tau_ff, cmd.kp, cmd.kd], 1).ravel())
        assert data == ref
        back = sdk.unpack_joint_command(data)
        for name in ("q", "dq", "tau_ff", "kp", "kd"):
            np.testing.assert_allclose(getattr(back, name), getattr(cmd, name), rtol=1e-6, atol=1e-6)


def test_joint_command_fields_sit_where_the_sdk_reads_them():
    cmd = JointCommand()
    cmd.kd[3] = 1.25  # joint 3 (FR_HipX), field 4 (kd)
    cmd.q[11] = 2.5  # last joint, position
    data, _ = sdk.pack_joint_command(cmd)
    assert struct.unpack_from("<f", data, 12 + (3 * 5 + 4) * 4)[0] == 1.25
    assert struct.unpack_from("<f", data, 12 + (11 * 5 + 0) * 4)[0] == 2.5


def test_joint_command_extremes_are_clamped_and_flagged_never_wrapped():
    cmd = JointCommand.hold(PROFILE.stand.pose_array, 30.0, 1.0)
    cmd.q[2] = 1e6  # far above the knee's range
    cmd.dq[0] = -1e40  # beyond float32
    cmd.tau_ff[5] = 1e3
    cmd.kp[7] = -5.0
    cmd.kd[8] = 1e9
    data, report = sdk.pack_joint_command(cmd, LIMITS)
    back = sdk.unpack_joint_command(data)
    assert back.q[2] == pytest.approx(PROFILE.joints.upper[2])
    assert back.dq[0] == pytest.approx(-PROFILE.joints.velocity_limit[0])
    assert back.tau_ff[5] == pytest.approx(PROFILE.joints.torque_limit[5])
    assert back.kp[7] == 0.0 and back.kd[8] == pytest.approx(sdk.DEFAULT_KD_MAX)
    flagged = {(int(j), sdk.COMMAND_FIELDS[f]) for j, f in zip(*np.nonzero(report.clamped))}
    assert flagged == {(2, "q"), (0, "dq"), (5, "tau"), (7, "kp"), (8, "kd")}
    assert "clamped joint 2 q" in report.describe()
    # Without robot limits only float32's range applies: a huge value saturates instead of becoming inf.
    data, report = sdk.pack_joint_command(cmd)
    back = sdk.unpack_joint_command(data)
    assert back.dq[0] == pytest.approx(-F32_MAX) and report.clamped[0, 1]
    assert back.q[2] == pytest.approx(1e6)


def test_non_finite_command_joint_only_damps():
    cmd = JointCommand.hold(PROFILE.stand.pose_array, 30.0, 1.0)
    cmd.q[4] = np.nan
    cmd.tau_ff[9] = np.inf
    data, report = sdk.pack_joint_command(cmd, LIMITS)
    back = sdk.unpack_joint_command(data)
    assert np.isfinite(back.q).all() and np.isfinite(back.tau_ff).all()
    assert back.kp[4] == 0.0 and back.kp[9] == 0.0 and back.tau_ff[9] == 0.0
    assert back.kp[0] == 30.0 and back.kd[4] == 1.0
    assert report.nonfinite[4, 0] and report.nonfinite[9, 2] and not report.ok


finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=200, deadline=None)
@given(m=arrays(np.float64, (12, 5), elements=finite_or_not))
def test_any_command_packs_into_a_valid_datagram_inside_the_limits(m):
    cmd = JointCommand(q=m[:, 0], dq=m[:, 1], tau_ff=m[:, 2], kp=m[:, 3], kd=m[:, 4])
    data, report = sdk.pack_joint_command(cmd, LIMITS)
    assert len(data) == 252 and sdk.classify(data) == sdk.CODE_JOINT_COMMAND
    back = sdk.command_matrix(sdk.unpack_joint_command(data))
    lo, hi = LIMITS.bounds()
    # float32 rounding of a bound may land a hair outside it
    assert np.all(back >= lo - 1e-6 * np.abs(lo) - 1e-7) and np.all(back <= hi + 1e-6 * np.abs(hi) + 1e-7)
    inside = np.isfinite(m) & (m >= lo) & (m <= hi)
    assert not np.any(report.clamped & inside)
    assert np.array_equal(report.nonfinite, ~np.isfinite(m))


def _wire_state(rng: np.random.Generator) -> sdk.WireState:
    return sdk.WireState(
        tick_ms=int(rng.integers(0, 2**32)),
        imu_timestamp_ms=int(rng.integers(-(2**31), 2**31)),
        rpy_deg=rng.uniform(-180, 180, 3),
        gyro=rng.normal(0, 100, 3),
        acc=rng.normal(0, 20, 3),
        q=rng.uniform(-3, 3, 12),
        dq=rng.normal(0, 20, 12),
        tau=rng.normal(0, 30, 12),
        temperature=rng.uniform(-20, 120, 12),
        contact_force=rng.normal(0, 100, 12),
    )


def test_state_layout_matches_reference_and_round_trips_every_field():
    rng = np.random.default_rng(2)
    for _ in range(50):
        ws = _wire_state(rng)
        data, report = sdk.pack_state(ws)
        assert report.ok
        joints = np.stack([ws.q, ws.dq, ws.tau, ws.temperature], 1).ravel()
        ref = REF_STATE.pack(0x0906, 336, 1, ws.tick_ms, ws.imu_timestamp_ms, *ws.rpy_deg, *ws.gyro, *ws.acc,
                             *joints, *ws.contact_force)  # fmt: skip
        assert data == ref
        back = sdk.unpack_state(data)
        assert back.tick_ms == ws.tick_ms and back.imu_timestamp_ms == ws.imu_timestamp_ms
        for name in ("rpy_deg", "gyro", "acc", "q", "dq", "tau", "temperature"):
            np.testing.assert_allclose(getattr(back, name), getattr(ws, name), rtol=1e-6, atol=1e-5)
        np.testing.assert_array_equal(back.contact_force, ws.contact_force)  # float64 on the wire


def test_state_extremes_round_trip_exactly():
    ws = sdk.WireState(tick_ms=2**32 - 1, imu_timestamp_ms=-(2**31), rpy_deg=np.array([F32_MAX, -F32_MAX, 0.0]),
                       contact_force=np.full(12, 1e300))  # fmt: skip
    back = sdk.unpack_state(sdk.pack_state(ws)[0])
    assert back.tick_ms == 2**32 - 1 and back.imu_timestamp_ms == -(2**31)
    assert back.rpy_deg[0] == F32_MAX and back.rpy_deg[1] == -F32_MAX
    assert back.contact_force[0] == 1e300
    ws = sdk.WireState(tick_ms=0, imu_timestamp_ms=2**31 - 1)
    back = sdk.unpack_state(sdk.pack_state(ws)[0])
    assert back.tick_ms == 0 and back.imu_timestamp_ms == 2**31 - 1


def test_state_out_of_range_is_clamped_and_flagged_never_wrapped():
    ws = sdk.WireState(tick_ms=2**32 + 5, imu_timestamp_ms=-(2**40), gyro=np.array([1e39, 0, np.nan]))
    data, report = sdk.pack_state(ws)
    back = sdk.unpack_state(data)
    assert back.tick_ms == 2**32 - 1  # not 4
    assert back.imu_timestamp_ms == -(2**31)
    assert back.gyro[0] == F32_MAX and back.gyro[2] == 0.0
    named = report.describe()
    assert "clamped tick_ms" in named and "clamped imu_timestamp_ms" in named and "non-finite gyro" in named
    assert sdk.pack_state(sdk.WireState(tick_ms=-1))[0][12:16] == b"\0\0\0\0"


def test_malformed_state_datagrams_are_refused_with_a_reason():
    good, _ = sdk.pack_state(_wire_state(np.random.default_rng(3)))
    cases = {
        "size": [good[:-1], good + b"\0", b"", good[:12]],
        "code": [REF_HEADER.pack(0x0907, 336, 1) + good[12:]],
        "header": [REF_HEADER.pack(0x0906, 335, 1) + good[12:], REF_HEADER.pack(0x0906, 336, 0) + good[12:]],
        "nonfinite": [good[:40] + struct.pack("<f", float("nan")) + good[44:]],
    }
    for reason, datagrams in cases.items():
        for data in datagrams:
            with pytest.raises(sdk.MalformedDatagram) as info:
                sdk.unpack_state(data)
            assert info.value.reason == reason
    # a NaN contact force (a field many robots leave unused) is not a reason to drop the state
    data = good[:-8] + struct.pack("<d", float("nan"))
    assert np.isnan(sdk.unpack_state(data).contact_force[-1])


def test_classify_knows_each_kind_and_refuses_the_rest():
    cmd, _ = sdk.pack_joint_command(JointCommand())
    state, _ = sdk.pack_state(sdk.WireState())
    assert sdk.classify(cmd) == sdk.CODE_JOINT_COMMAND and sdk.classify(state) == sdk.CODE_STATE
    for data, reason in (
        (cmd[:-4], "size"),
        (sdk.pack_simple(sdk.CODE_TAKE_CONTROL) + b"x", "size"),
        (REF_HEADER.pack(0x1234, 0, 0), "code"),
        (b"\x11\x01", "size"),
    ):
        with pytest.raises(sdk.MalformedDatagram) as info:
            sdk.classify(data)
        assert info.value.reason == reason
    with pytest.raises(sdk.MalformedDatagram):
        sdk.unpack_joint_command(cmd[:12] + struct.pack("<f", float("inf")) + cmd[16:])
