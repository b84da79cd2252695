"""Swarmlink codec: round trips over python-can's virtual bus, the NED/FRD boundary, garbage frames, limits."""

from __future__ import annotations

import contextlib
import math
import re
import time
import uuid

import can
import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ava_drake.errors import AvaError
from ava_drake.params import load_assembly
from ava_drake.rotations import rotation_angle, rotmat_to_rpy, rpy_to_rotmat
from hardware_interface.bridge import CanBridge, TelemetryStore
from hardware_interface.bus import FaultSpec, FaultyBus
from hardware_interface.codec import (
    Codec,
    _float,
    enu_flu_to_ned_frd,
    enu_flu_to_rpy_ned_frd,
    flu_to_frd,
    ned_frd_to_enu_flu,
    rpy_ned_frd_to_enu_flu,
)
from hardware_interface.dbc import dbc_for_assembly
from hardware_interface.errors import (
    BadLengthError,
    ForeignNodeError,
    OutOfRangeError,
    ProtocolError,
    UnknownFrameError,
    WrongDirectionError,
)
from hardware_interface.ids import (
    CENTRAL_NODE_ID,
    DBC_PATH,
    DIRECTION,
    PRIORITY,
    Direction,
    Health,
    Mode,
    MsgType,
    central_rx_filters,
    frame_id,
    split_frame_id,
)
from hardware_interface.link import MAX_CLOCK_OFFSET_S, CounterTracker, RejectCounter, decode_error_frame, receive_age
from hardware_interface.messages import ArmMode, AttTelem, Heartbeat, RateTelem, Setpoint
from hardware_interface.node import NodeEmulator
from hardware_interface.schedule import swarmlink_load

ASM = load_assembly("prototype")
NODES = [s.node_id for s in ASM.subs]
TMAX = {s.node_id: s.thrust_max for s in ASM.subs}
ANY = Codec(ASM)
CENTRAL = Codec(ASM, role="central")
NODE = Codec(ASM, role="node")
TEMPLATE = cantools.database.load_file(str(DBC_PATH))

ANGLE_TOL = 0.5e-4 + 1e-9  # rad: half the 1e-4 quantum, plus float rounding
RATE_TOL = 0.5e-3 + 1e-9  # rad/s


@contextlib.contextmanager
def virtual_pair():
    """Two handles on a fresh in-process virtual channel: (sender, receiver)."""
    ch = f"test-protocol-{uuid.uuid4().hex}"
    tx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    rx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    try:
        yield tx, rx
    finally:
        tx.shutdown()
        rx.shutdown()


def over_the_bus(pair, msg: can.Message) -> can.Message:
    tx, rx = pair
    tx.send(msg)
    got = rx.recv(timeout=1.0)
    assert got is not None, "the virtual bus lost a frame"
    assert got.arbitration_id == msg.arbitration_id and bytes(got.data) == bytes(msg.data)
    return got


def wire(msg: can.Message) -> dict:
    """The frame's physical values as cantools reads them with the template DBC (NED/FRD, normalised thrust)."""
    return TEMPLATE.get_message_by_frame_id(msg.arbitration_id & ~0x7F).decode(msg.data, decode_choices=False)


def raw(msg: can.Message) -> dict:
    return TEMPLATE.get_message_by_frame_id(msg.arbitration_id & ~0x7F).decode(
        msg.data, decode_choices=False, scaling=False
    )


def angle_diff(a: float, b: float) -> float:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


def assert_strict_cantools_accepts(msg: can.Message) -> None:
    """The payload is one cantools' strict mode encodes identically (our range checks match the DBC's)."""
    m = TEMPLATE.get_message_by_frame_id(msg.arbitration_id & ~0x7F)
    assert m.encode(m.decode(msg.data, decode_choices=False), strict=True) == bytes(msg.data)


# --------------------------------------------------------------------- round trips, every message type

rpy_st = st.tuples(
    st.floats(-1.4, 1.4, allow_nan=False),  # roll
    st.floats(-1.4, 1.4, allow_nan=False),  # pitch
    st.floats(-50.0, 50.0, allow_nan=False),  # yaw: anywhere
)


@st.composite
def node_and_thrust(draw):
    node = draw(st.sampled_from(NODES))
    return node, draw(st.floats(0.0, TMAX[node], allow_nan=False))


@pytest.mark.parametrize("kind", ["setpoint", "att_telem"])
def test_attitude_messages_round_trip_to_their_quantisation(kind):
    encode = ANY.encode_setpoint if kind == "setpoint" else ANY.encode_att_telem
    receiver = NODE if kind == "setpoint" else CENTRAL
    cls = Setpoint if kind == "setpoint" else AttTelem
    with virtual_pair() as pair:

        @settings(max_examples=300, deadline=None)
        @given(rpy=rpy_st, nt=node_and_thrust(), counter=st.integers(0, 15))
        def check(rpy, nt, counter):
            node, thrust = nt
            R = rpy_to_rotmat(np.array(rpy))
            msg = encode(node, R, thrust, counter)
            assert msg.is_extended_id and msg.dlc == 8 and len(msg.data) == 8
            assert split_frame_id(msg.arbitration_id) == (PRIORITY[cls.msg_type], cls.msg_type, node)
            assert_strict_cantools_accepts(msg)
            d = receiver.decode(over_the_bus(pair, msg))
            assert isinstance(d, cls) and d.node_id == node and d.counter == counter
            R_d = d.R_WB_d if kind == "setpoint" else d.R_WB
            # angles on the wire (NED/FRD) to half a quantum
            want = rotmat_to_rpy(enu_flu_to_ned_frd(R))
            got = rotmat_to_rpy(enu_flu_to_ned_frd(R_d))
            assert max(angle_diff(a, b) for a, b in zip(want, got, strict=True)) <= ANGLE_TOL
            assert -math.pi <= wire(msg)["yaw"] <= 3.1416
            assert rotation_angle(R.T @ R_d) <= 3 * ANGLE_TOL
            assert abs(d.thrust - thrust) <= TMAX[node] / 4095 / 2 + 1e-12
            assert 0.0 <= d.thrust <= TMAX[node]

        check()


def test_arm_mode_round_trips():
    with virtual_pair() as pair:

        @settings(max_examples=100, deadline=None)
        @given(node=st.sampled_from(NODES), mode=st.sampled_from([0, 1, 2]), counter=st.integers(0, 255))
        def check(node, mode, counter):
            msg = ANY.encode_arm(node, mode, counter)
            assert split_frame_id(msg.arbitration_id) == (1, MsgType.ARM_MODE, node)
            assert_strict_cantools_accepts(msg)
            d = NODE.decode(over_the_bus(pair, msg))
            assert isinstance(d, ArmMode) and (d.node_id, d.mode, d.counter) == (node, mode, counter)
            assert isinstance(d.mode, Mode)
            assert bytes(msg.data)[2:] == bytes(6)  # reserved

        check()


def test_rate_telem_round_trips():
    with virtual_pair() as pair:

        @settings(max_examples=300, deadline=None)
        @given(
            node=st.sampled_from(NODES),
            w=st.tuples(*[st.floats(-30.0, 30.0, allow_nan=False)] * 3),
            health=st.integers(0, 3),
            counter=st.integers(0, 255),
        )
        def check(node, w, health, counter):
            msg = ANY.encode_rate_telem(node, np.array(w), health, counter)
            assert split_frame_id(msg.arbitration_id) == (3, MsgType.RATE_TELEM, node)
            assert_strict_cantools_accepts(msg)
            d = CENTRAL.decode(over_the_bus(pair, msg))
            assert isinstance(d, RateTelem) and (d.node_id, d.health, d.counter) == (node, health, counter)
            assert np.abs(d.w_B - np.array(w)).max() <= RATE_TOL

        check()


def test_heartbeat_round_trips_both_ways():
    with virtual_pair() as pair:

        @settings(max_examples=200, deadline=None)
        @given(
            node=st.sampled_from([CENTRAL_NODE_ID, *NODES]),
            uptime=st.integers(0, 2**24 - 1),
            health=st.integers(0, 3),
            mode=st.integers(0, 4),
            uid=st.integers(0, 2**32 - 1),
            version=st.integers(0, 7),
        )
        def check(node, uptime, health, mode, uid, version):
            msg = ANY.encode_heartbeat(node, uptime, health, mode, uid, version)
            assert split_frame_id(msg.arbitration_id) == (16, MsgType.HEARTBEAT, node)
            assert_strict_cantools_accepts(msg)
            receiver = NODE if node == CENTRAL_NODE_ID else CENTRAL
            d = receiver.decode(over_the_bus(pair, msg))
            assert isinstance(d, Heartbeat)
            assert (d.node_id, d.uptime_s, d.health, d.mode) == (node, uptime, health, mode)
            assert (d.unique_id, d.protocol_version) == (uid, version)
            assert isinstance(d.health, Health) and isinstance(d.mode, Mode)

        check()


# --------------------------------------------------------------------- the NED/FRD boundary, checked by hand


def test_enu_yaw_30_deg_is_ned_yaw_60_deg_on_the_wire():
    msg = ANY.encode_setpoint(1, rpy_to_rotmat(np.array([0.0, 0.0, math.radians(30)])), 20.0, 0)
    v = wire(msg)
    assert v["roll"] == pytest.approx(0.0, abs=1e-12) and v["pitch"] == pytest.approx(0.0, abs=1e-12)
    assert raw(msg)["yaw"] == round(math.radians(60) / 1e-4)  # 10472
    assert raw(msg)["thrust"] == 2048  # 20 N of 40 N: round(0.5 * 4095), half to even


def test_flu_roll_stays_roll_and_flu_pitch_flips_sign():
    # nose-left-up FLU roll +0.2 is right wing down: FRD roll +0.2; FLU pitch +0.3 (nose down) is FRD pitch -0.3;
    # facing east (ENU yaw 0) is NED yaw +90 deg
    v = wire(ANY.encode_att_telem(2, rpy_to_rotmat(np.array([0.2, 0.0, 0.0])), 0.0, 0))
    assert (v["roll"], v["pitch"], v["yaw"]) == pytest.approx((0.2, 0.0, 1.5708), abs=1e-12)
    v = wire(ANY.encode_att_telem(2, rpy_to_rotmat(np.array([0.0, 0.3, 0.0])), 0.0, 0))
    assert (v["roll"], v["pitch"], v["yaw"]) == pytest.approx((0.0, -0.3, 1.5708), abs=1e-12)


def test_flu_angular_velocity_1_2_3_is_frd_1_m2_m3_on_the_wire():
    msg = ANY.encode_rate_telem(3, np.array([1.0, 2.0, 3.0]), Health.OK, 7)
    assert raw(msg)["p"] == 1000 and raw(msg)["q"] == -2000 and raw(msg)["r"] == -3000
    assert np.allclose(CENTRAL.decode(msg).w_B, [1.0, 2.0, 3.0], atol=1e-12)


def test_yaw_is_wrapped_and_pi_is_representable():
    for yaw_enu in (math.pi / 2 + 1e-9, -math.pi / 2 - 1e-9, 7.0, -7.0):  # NED yaw near +-pi and beyond
        msg = ANY.encode_setpoint(1, rpy_to_rotmat(np.array([0.1, 0.2, yaw_enu])), 1.0, 1)
        assert -math.pi - 1e-4 <= wire(msg)["yaw"] <= math.pi + 1e-4
        R = ANY.decode(msg).R_WB_d
        assert rotation_angle(R.T @ rpy_to_rotmat(np.array([0.1, 0.2, yaw_enu]))) < 2e-4


def test_hardware_frames_by_hand():
    """ENU/FLU → NED/FRD (DESIGN.md §2). Level and facing east is the identity in ENU/FLU and a yaw of +90° in
    NED/FRD. A roll of +0.3 rad about the forward axis (right side down) is +0.3 roll in both; a pitch of +0.2
    about FLU's left axis is nose down, which FRD calls pitch -0.2."""
    Rz90, Rx03, Ry02 = (rpy_to_rotmat(np.array(rpy)) for rpy in ([0.0, 0.0, math.pi / 2], [0.3, 0, 0], [0, 0.2, 0]))
    np.testing.assert_allclose(enu_flu_to_ned_frd(np.eye(3)), Rz90, atol=1e-16)
    np.testing.assert_allclose(ned_frd_to_enu_flu(Rz90), np.eye(3), atol=1e-16)
    np.testing.assert_allclose(enu_flu_to_rpy_ned_frd(Rx03), [0.3, 0, math.pi / 2], atol=1e-15)
    np.testing.assert_allclose(enu_flu_to_rpy_ned_frd(Ry02), [0, -0.2, math.pi / 2], atol=1e-15)
    np.testing.assert_allclose(rpy_ned_frd_to_enu_flu(np.array([0.3, 0, math.pi / 2])), Rx03, atol=1e-15)
    np.testing.assert_allclose(rpy_ned_frd_to_enu_flu(np.array([0, -0.2, math.pi / 2])), Ry02, atol=1e-15)
    # facing north in ENU (yaw +90° about up) is yaw 0 in NED
    np.testing.assert_allclose(enu_flu_to_rpy_ned_frd(Rz90), [0, 0, 0], atol=1e-15)
    np.testing.assert_array_equal(flu_to_frd(np.array([1.0, 2.0, 3.0])), [1.0, -2.0, -3.0])
    rng = np.random.default_rng(12)
    for _ in range(10):
        R = rpy_to_rotmat(rng.uniform(-3.0, 3.0, size=3))
        np.testing.assert_allclose(ned_frd_to_enu_flu(enu_flu_to_ned_frd(R)), R, atol=1e-15)
        rpy = enu_flu_to_rpy_ned_frd(R)
        np.testing.assert_allclose(rpy_ned_frd_to_enu_flu(rpy), R, atol=1e-14)


def test_new_rotation_helpers_equal_the_compositions_they_replace():
    rng = np.random.default_rng(5)
    for rpy in rng.uniform([-math.pi, -1.55, -math.pi], [math.pi, 1.55, math.pi], size=(500, 3)):
        assert np.abs(rpy_ned_frd_to_enu_flu(rpy) - ned_frd_to_enu_flu(rpy_to_rotmat(rpy))).max() < 1e-14
        R = rpy_to_rotmat(rpy)
        assert np.abs(enu_flu_to_rpy_ned_frd(R) - rotmat_to_rpy(enu_flu_to_ned_frd(R))).max() < 1e-14


def test_cantools_with_the_template_dbc_reads_what_the_codec_reads():
    rng = np.random.default_rng(11)
    for _ in range(200):
        node = int(rng.choice(NODES))
        R = rpy_to_rotmat(rng.uniform(-1.4, 1.4, 3))
        for msg in (
            ANY.encode_setpoint(node, R, float(rng.uniform(0, TMAX[node])), int(rng.integers(16))),
            ANY.encode_att_telem(node, R, float(rng.uniform(0, TMAX[node])), int(rng.integers(16))),
        ):
            v, d = wire(msg), ANY.decode(msg)
            R_d = d.R_WB_d if isinstance(d, Setpoint) else d.R_WB
            assert (
                np.abs(ned_frd_to_enu_flu(rpy_to_rotmat(np.array([v["roll"], v["pitch"], v["yaw"]]))) - R_d).max()
                < 1e-12
            )
            assert v["thrust"] * TMAX[node] == pytest.approx(d.thrust, abs=1e-12) and v["counter"] == d.counter
        msg = ANY.encode_rate_telem(node, rng.uniform(-30, 30, 3), int(rng.integers(4)), int(rng.integers(256)))
        v, d = wire(msg), ANY.decode(msg)
        assert np.allclose(flu_to_frd(np.array([v["p"], v["q"], v["r"]])), d.w_B, atol=1e-15)
        assert (v["health"], v["counter"]) == (d.health, d.counter)
        msg = ANY.encode_heartbeat(node, int(rng.integers(2**24)), 2, 4, int(rng.integers(2**32)))
        v, d = wire(msg), ANY.decode(msg)
        assert (v["unique_id"], v["uptime_s"], v["health"], v["mode"], v["protocol_version"]) == (
            d.unique_id,
            d.uptime_s,
            d.health,
            d.mode,
            d.protocol_version,
        )


# --------------------------------------------------------------------- IDs


def test_frame_ids_and_their_split():
    assert [int(t) for t in MsgType] == [20640, 20641, 20642, 20643, 20644]  # 20640 = 0x50A0
    assert frame_id(MsgType.ATT_SETPOINT, 2) == 0x0250A202
    assert frame_id(MsgType.ARM_MODE, 127) == 0x0150A17F
    assert frame_id(MsgType.HEARTBEAT, 0) == 0x1050A000
    for t in MsgType:
        for node in (0, 1, 3, 127):
            fid = frame_id(t, node)
            assert fid < 2**29 and not fid & 0x80
            assert split_frame_id(fid) == (PRIORITY[t], int(t), node)
            assert TEMPLATE.get_message_by_frame_id(fid & ~0x7F).name == t.name
    assert split_frame_id(0x1FFFFFFF) == (31, 0xFFFF, 127)  # a pure split: unknown type, bit 7 ignored
    with pytest.raises(UnknownFrameError):
        split_frame_id(1 << 29)
    with pytest.raises(OutOfRangeError, match=r"node_id = 128 is outside 0\.\.127"):
        frame_id(MsgType.ATT_TELEM, 128)
    with pytest.raises(UnknownFrameError):
        frame_id(0x1234, 1)


def test_arm_mode_outranks_setpoints_outrank_telemetry_outranks_heartbeats():
    ids = [frame_id(t, 127) for t in (MsgType.ARM_MODE, MsgType.ATT_SETPOINT, MsgType.ATT_TELEM, MsgType.HEARTBEAT)]
    assert ids == sorted(ids)  # lower ID wins arbitration
    assert frame_id(MsgType.ATT_SETPOINT, 127) < frame_id(MsgType.ATT_TELEM, 1)


# --------------------------------------------------------------------- encode limits (before cantools)


@pytest.fixture
def no_cantools_encode(monkeypatch):
    """A codec whose cached cantools messages fail the test if they are asked to encode anything."""
    codec = Codec(ASM)
    for t in MsgType:

        def boom(*args, _t=t, **kwargs):
            raise AssertionError(f"cantools was called for {_t.name}")

        monkeypatch.setattr(codec.cantools_message(t), "encode", boom)
    return codec


@pytest.mark.parametrize(
    ("thrust", "message"),
    [
        (math.nan, "ATT_SETPOINT: thrust_N = nan is not finite"),
        (math.inf, "ATT_SETPOINT: thrust_N = inf is not finite"),
        (-math.inf, "ATT_SETPOINT: thrust_N = -inf is not finite"),
        (-0.001, "ATT_SETPOINT: thrust_N = -0.001 N is outside [0, 40] N (node 1's thrust_max; clamp it first)"),
        (40.5, "ATT_SETPOINT: thrust_N = 40.5 N is outside [0, 40] N (node 1's thrust_max; clamp it first)"),
    ],
)
def test_encode_rejects_bad_thrust_before_cantools(no_cantools_encode, thrust, message):
    with pytest.raises(OutOfRangeError, match=f"^{re.escape(message)}$"):
        no_cantools_encode.encode_setpoint(1, np.eye(3), thrust, 0)


def test_encode_rejects_bad_values_before_cantools(no_cantools_encode):
    c = no_cantools_encode
    R_nan = np.eye(3)
    R_nan[0, 1] = math.nan
    cases = [
        (lambda: c.encode_setpoint(1, R_nan, 1.0, 0), "ATT_SETPOINT: R_WB_d is not finite: [[1.0, nan, 0.0], "),
        (lambda: c.encode_att_telem(1, np.full((3, 3), math.inf), 1.0, 0), "ATT_TELEM: R_WB is not finite"),
        (lambda: c.encode_att_telem(1, 2 * np.eye(3), 1.0, 0), "ATT_TELEM: R_WB is not a rotation matrix (max |R^T"),
        (lambda: c.encode_att_telem(1, -np.eye(3), 1.0, 0), "ATT_TELEM: R_WB is not a rotation matrix (determinant"),
        (lambda: c.encode_att_telem(1, np.eye(2), 1.0, 0), "ATT_TELEM: R_WB must be a 3x3 rotation matrix, got shape"),
        (lambda: c.encode_setpoint(1, np.eye(3), 1.0, 16), "ATT_SETPOINT: counter = 16 is outside [0, 15]"),
        (lambda: c.encode_setpoint(1, np.eye(3), 1.0, 1.5), "ATT_SETPOINT: counter = 1.5 is not an integer"),
        (lambda: c.encode_rate_telem(1, [math.nan, 0, 0], 0, 0), "RATE_TELEM: w_B[0] = nan is not finite"),
        (lambda: c.encode_rate_telem(1, [0, 0, math.inf], 0, 0), "RATE_TELEM: w_B[2] = inf is not finite"),
        (
            lambda: c.encode_rate_telem(1, [0, 33.0, 0], 0, 0),
            "RATE_TELEM: w_B_FRD[1] = -33.0 rad/s is outside [-32.768, 32.767] rad/s",
        ),
        (lambda: c.encode_rate_telem(1, [0, 0, 0], 4, 0), "RATE_TELEM: health = 4 is outside [0, 3]"),
        (lambda: c.encode_rate_telem(1, [0, 0, 0], 0, 256), "RATE_TELEM: counter = 256 is outside [0, 255]"),
        (lambda: c.encode_arm(1, 3, 0), "ARM_MODE: mode = 3 is outside [0, 2]"),
        (lambda: c.encode_heartbeat(1, -1, 0, 0), "HEARTBEAT: uptime_s = -1 is outside [0, 16777215]"),
        (lambda: c.encode_heartbeat(1, 2**24, 0, 0), "HEARTBEAT: uptime_s = 16777216 is outside [0, 16777215]"),
        (lambda: c.encode_heartbeat(1, 5, 0, 5), "HEARTBEAT: mode = 5 is outside [0, 4]"),
        (lambda: c.encode_heartbeat(1, 5, 0, 0, 2**32), "HEARTBEAT: unique_id = 4294967296 is outside [0, 4294967295]"),
        (lambda: c.encode_heartbeat(1, 5, 0, 0, -1), "HEARTBEAT: unique_id = -1 is outside [0, 4294967295]"),
        (lambda: c.encode_heartbeat(1, 5, 0, 0, 7, 8), "HEARTBEAT: protocol_version = 8 is outside [0, 7]"),
    ]
    for call, message in cases:
        with pytest.raises(OutOfRangeError, match=f"^{re.escape(message)}"):
            call()
    for call in (
        lambda: c.encode_setpoint(4, np.eye(3), 1.0, 0),
        lambda: c.encode_setpoint(0, np.eye(3), 1.0, 0),
        lambda: c.encode_arm(True, 1, 0),
        lambda: c.encode_rate_telem(99, [0, 0, 0], 0, 0),
        lambda: c.encode_heartbeat(128, 0, 0, 0),
    ):
        with pytest.raises(ForeignNodeError, match=r"is not in assembly 'prototype' \(nodes 1, 2, 3\)$"):
            call()


def test_limits_themselves_encode():
    msg = ANY.encode_setpoint(1, np.eye(3), 40.0, 15)
    assert raw(msg)["thrust"] == 4095 and ANY.decode(msg).thrust == pytest.approx(40.0, abs=1e-12)
    assert raw(ANY.encode_setpoint(1, np.eye(3), 0.0, 0))["thrust"] == 0
    msg = ANY.encode_rate_telem(1, [32.767, -32.767, 32.768], 3, 255)
    assert (raw(msg)["p"], raw(msg)["q"], raw(msg)["r"]) == (32767, 32767, -32768)


def test_decoded_messages_are_read_only():
    d = ANY.decode(ANY.encode_setpoint(1, np.eye(3), 1.0, 0))
    with pytest.raises(ValueError):
        d.R_WB_d[0, 0] = 2.0
    with pytest.raises(AttributeError):
        d.thrust = 3.0  # type: ignore[misc]


# --------------------------------------------------------------------- decode validation and 10^5 garbage frames


def test_decode_rejects_each_kind_of_bad_frame():
    good = ANY.encode_att_telem(2, np.eye(3), 10.0, 3)
    d = bytes(good.data)
    aid = good.arbitration_id
    cases = [
        (can.Message(arbitration_id=0x123, is_extended_id=False, data=d), UnknownFrameError, "standard 11-bit"),
        (can.Message(arbitration_id=aid, is_remote_frame=True, dlc=8), UnknownFrameError, "remote"),
        (can.Message(arbitration_id=aid, is_error_frame=True, data=d), UnknownFrameError, "error"),
        (can.Message(arbitration_id=aid | 0x80, data=d), UnknownFrameError, "no Swarmlink message"),
        (can.Message(arbitration_id=aid ^ (1 << 24), data=d), UnknownFrameError, "no Swarmlink message"),
        (can.Message(arbitration_id=aid, data=d[:7]), BadLengthError, "DLC 7 with 7 data bytes, expected 8"),
        (can.Message(arbitration_id=aid, dlc=8, data=d[:5]), BadLengthError, "DLC 8 with 5 data bytes"),
        (can.Message(arbitration_id=aid & ~0x7F | 9, data=d), ForeignNodeError, "node 9 is not in assembly"),
        (can.Message(arbitration_id=aid & ~0x7F, data=d), ForeignNodeError, "node 0 is not in assembly"),
    ]
    for msg, err, text in cases:
        with pytest.raises(err, match=re.escape(text)):
            ANY.decode(msg)
    bad_health = bytearray(ANY.encode_rate_telem(1, [0, 0, 0], 0, 0).data)
    bad_health[6] = 4
    with pytest.raises(OutOfRangeError, match=r"RATE_TELEM frame 0x0350A401: health = 4 decoded, outside \[0, 3\]"):
        ANY.decode(can.Message(arbitration_id=frame_id(MsgType.RATE_TELEM, 1), data=bytes(bad_health)))
    bad_roll = bytearray(d)
    bad_roll[0:2] = (-32768).to_bytes(2, "little", signed=True)
    with pytest.raises(OutOfRangeError, match=r"roll = -3\.2768 decoded"):
        ANY.decode(can.Message(arbitration_id=aid, data=bytes(bad_roll)))
    reserved = bytearray(ANY.encode_arm(1, 1, 0).data)
    reserved[7] = 1
    with pytest.raises(OutOfRangeError, match="reserved"):
        ANY.decode(can.Message(arbitration_id=frame_id(MsgType.ARM_MODE, 1), data=bytes(reserved)))


def test_direction_is_checked_by_role():
    sp = ANY.encode_setpoint(1, np.eye(3), 1.0, 0)
    telem = ANY.encode_att_telem(1, np.eye(3), 1.0, 0)
    hb_node, hb_central = ANY.encode_heartbeat(1, 5, 0, 2), ANY.encode_heartbeat(0, 5, 0, 2)
    with pytest.raises(WrongDirectionError, match="ATT_SETPOINT frame 0x0250A201 from the central arrived at a 'cent"):
        CENTRAL.decode(sp)
    with pytest.raises(WrongDirectionError, match="from node 1 arrived at a 'node' codec"):
        NODE.decode(telem)
    with pytest.raises(WrongDirectionError):
        CENTRAL.decode(hb_central)
    with pytest.raises(WrongDirectionError):
        NODE.decode(hb_node)
    assert isinstance(NODE.decode(sp), Setpoint) and isinstance(CENTRAL.decode(telem), AttTelem)
    for m in (sp, telem, hb_node, hb_central):  # the default role takes both directions (a shared SIL codec)
        ANY.decode(m)
    with pytest.raises(ProtocolError, match="role = 'fmu'"):
        Codec(ASM, role="fmu")  # type: ignore[arg-type]


def test_1e5_random_frames_only_raise_protocol_errors_and_every_rejection_is_counted():
    rng = np.random.default_rng(2024)
    n_total = 100_000
    templates = {frame_id(t, 0) for t in MsgType}
    up_types = [MsgType.ATT_TELEM, MsgType.RATE_TELEM, MsgType.HEARTBEAT]
    down_types = [MsgType.ATT_SETPOINT, MsgType.ARM_MODE]
    foreign = [n for n in range(128) if n not in NODES]
    expected = dict.fromkeys(["UnknownFrameError", "BadLengthError", "ForeignNodeError", "WrongDirectionError"], 0)
    frames: list[can.Message] = []
    maybe_valid = 0  # frames that decode or fail only on their values
    for k in range(n_total):
        kind = k % 8
        dlc = int(rng.integers(0, 9))
        data = rng.integers(0, 256, 8, dtype=np.uint8).tobytes()
        if kind == 0:  # standard 11-bit frames
            frames.append(can.Message(arbitration_id=int(rng.integers(1 << 11)), is_extended_id=False, data=data[:dlc]))
            expected["UnknownFrameError"] += 1
        elif kind == 1:  # any 29-bit ID, any DLC; a few remote and error frames
            aid = int(rng.integers(1 << 29))
            if k % 64 == 1:
                frames.append(can.Message(arbitration_id=aid, is_remote_frame=True, dlc=dlc))
                expected["UnknownFrameError"] += 1
                continue
            if k % 64 == 9:
                frames.append(can.Message(arbitration_id=aid, is_error_frame=True, data=data[:dlc]))
                expected["UnknownFrameError"] += 1
                continue
            frames.append(can.Message(arbitration_id=aid, data=data[:dlc]))
            assert aid & ~0x7F not in templates  # (this seed never hits one of the 5 x 128 valid IDs)
            expected["UnknownFrameError"] += 1
        elif kind == 2:  # a valid type, a node not in the assembly (0 is no quadrotor except for HEARTBEAT)
            t = up_types[int(rng.integers(3))]
            node = int(rng.choice(foreign[1:] if t is MsgType.HEARTBEAT else foreign))
            frames.append(can.Message(arbitration_id=frame_id(t, node), data=data))
            expected["ForeignNodeError"] += 1
        elif kind == 3:  # a valid type and node, a wrong length
            t = list(MsgType)[int(rng.integers(5))]
            n_bytes = int(rng.integers(0, 8))
            frames.append(can.Message(arbitration_id=frame_id(t, int(rng.choice(NODES))), data=data[:n_bytes]))
            expected["BadLengthError"] += 1
        elif kind == 4:  # central->node traffic arriving at the central computer
            if k % 3 == 0:
                m = CENTRAL.encode_heartbeat(CENTRAL_NODE_ID, int(rng.integers(1000)), 0, 2)
            else:
                t = down_types[int(rng.integers(2))]
                m = can.Message(arbitration_id=frame_id(t, int(rng.choice(NODES))), data=data)
            frames.append(m)
            expected["WrongDirectionError"] += 1
        elif kind in (5, 6):  # valid node->central frames with corrupted bytes
            node = int(rng.choice(NODES))
            R = rpy_to_rotmat(rng.uniform(-1.4, 1.4, 3))
            m = [
                CENTRAL.encode_att_telem(node, R, float(rng.uniform(0, TMAX[node])), int(rng.integers(16))),
                CENTRAL.encode_rate_telem(node, rng.uniform(-30, 30, 3), int(rng.integers(4)), int(rng.integers(256))),
                CENTRAL.encode_heartbeat(node, int(rng.integers(2**24)), int(rng.integers(4)), int(rng.integers(5))),
            ][int(rng.integers(3))]
            b = bytearray(m.data)
            for _ in range(int(rng.integers(0, 3))):
                b[int(rng.integers(8))] ^= 1 << int(rng.integers(8))
            frames.append(can.Message(arbitration_id=m.arbitration_id, data=bytes(b)))
            maybe_valid += 1
        else:  # a valid node->central ID with random bytes
            t = up_types[int(rng.integers(3))]
            frames.append(can.Message(arbitration_id=frame_id(t, int(rng.choice(NODES))), data=data))
            maybe_valid += 1
    assert len(frames) == n_total

    rejects = RejectCounter()
    accepted = []
    t0 = time.perf_counter()
    for f in frames:
        try:
            accepted.append(CENTRAL.decode(f))
        except ProtocolError as e:  # anything else escapes and fails the test
            rejects.add(e)
    elapsed = time.perf_counter() - t0

    assert len(accepted) + rejects.total == n_total
    for reason, count in expected.items():
        assert rejects.by_reason.get(reason, 0) == count, (reason, rejects)
    assert set(rejects.by_reason) <= {*expected, "OutOfRangeError"}
    assert len(accepted) + rejects.by_reason.get("OutOfRangeError", 0) == maybe_valid
    assert rejects.by_reason["OutOfRangeError"] > 1000 and len(accepted) > 10_000  # both outcomes happen
    for d in accepted:  # what gets through is within the limits
        assert d.node_id in NODES
        if isinstance(d, AttTelem):
            assert np.abs(d.R_WB.T @ d.R_WB - np.eye(3)).max() < 1e-12 and 0 <= d.thrust <= TMAX[d.node_id]
        elif isinstance(d, RateTelem):
            assert np.abs(d.w_B).max() <= 32.768 and d.health in Health
        else:
            assert isinstance(d, Heartbeat) and d.mode in Mode and d.health in Health
    assert elapsed < 10.0, f"decoding 1e5 frames took {elapsed:.1f} s"


# --------------------------------------------------------------------- counters and reject counts


def test_counter_tracker_takes_any_other_counter_and_refuses_only_a_repeat():
    """One sender's frames arrive in order on CAN, so any counter other than the last accepted one is new, however
    far ahead (frames were lost in between); the same counter again is a repeat. Nothing is ever stale."""
    c = CounterTracker(16)
    assert c.accept("a", 14)  # first frame always accepted
    assert c.accept("a", 15)
    assert c.accept("a", 0)  # 15 -> 0: wrap
    assert not c.accept("a", 0) and c.repeated == 1
    assert c.accept("a", 15)  # 15 ahead (14 frames lost): new
    assert c.accept("a", 8)  # 9 ahead: new (the old rule called 9..15 ahead stale)
    assert c.accept("a", 1)
    assert c.accept("b", 3) and c.last("a") == 1 and c.last("b") == 3  # keys are independent
    c.reset("a")
    assert c.accept("a", 1) and c.accepted == 8  # after a reset even the last counter is new
    c.reset()
    assert c.last("b") is None and c.stale == 0
    big = CounterTracker(256)
    assert big.accept(1, 255) and big.accept(1, 0) and big.accept(1, 128) and big.accept(1, 1)  # 129 ahead: new
    assert not big.accept(1, 1) and big.repeated == 1 and big.stale == 0
    with pytest.raises(OutOfRangeError):
        c.accept("a", 16)
    with pytest.raises(ValueError):
        CounterTracker(1)


def test_reject_counter_counts_by_class_name():
    r = RejectCounter()
    assert r.total == 0 and r.by_reason == {}
    r.add(BadLengthError("x"))
    r.add(BadLengthError("y"))
    r.add(ForeignNodeError("z"))
    r.add(can.CanOperationError("bus off"))  # a receive loop may count anything rather than die
    assert r.total == 4 and r.by_reason == {"BadLengthError": 2, "ForeignNodeError": 1, "CanOperationError": 1}
    assert ANY.try_decode(can.Message(arbitration_id=1, is_extended_id=False), r) is None
    assert r.by_reason["UnknownFrameError"] == 1


def test_protocol_errors_are_ava_errors_and_value_errors():

    for cls in (UnknownFrameError, ForeignNodeError, BadLengthError, OutOfRangeError, WrongDirectionError):
        assert issubclass(cls, ProtocolError) and issubclass(cls, AvaError) and issubclass(cls, ValueError)


# --------------------------------------------------------------------- the per-assembly DBC


def test_dbc_for_assembly_decodes_a_real_frame_of_node_2():
    text = dbc_for_assembly(ASM)
    db = cantools.database.load_string(text, database_format="dbc")
    names = {m.name for m in db.messages}
    assert len(db.messages) == 5 * ASM.n + 1 and "HEARTBEAT_CENTRAL" in names
    assert {f"{t.name}_N{n}" for t in MsgType for n in NODES} <= names
    assert len({m.frame_id for m in db.messages}) == len(db.messages)
    R = rpy_to_rotmat(np.array([0.1, -0.2, 0.3]))
    msg = ANY.encode_setpoint(2, R, 30.0, 9)
    m = db.get_message_by_frame_id(msg.arbitration_id)
    assert m.name == "ATT_SETPOINT_N2" and m.is_extended_frame and m.senders == ["CENTRAL"]
    v = db.decode_message(msg.arbitration_id, msg.data)
    assert v["counter"] == 9 and v["thrust"] == pytest.approx(30.0 / 40.0, abs=1 / 4095)
    assert (v["roll"], v["pitch"], v["yaw"]) == pytest.approx(tuple(enu_flu_to_rpy_ned_frd(R)), abs=ANGLE_TOL)
    hb = ANY.encode_heartbeat(2, 42, 1, 2)
    assert db.get_message_by_frame_id(hb.arbitration_id).name == "HEARTBEAT_N2"
    assert db.decode_message(hb.arbitration_id, hb.data)["mode"] == "OFFBOARD"  # value tables survive
    assert db.get_message_by_frame_id(frame_id(MsgType.ATT_TELEM, 3)).senders == ["N3"]


def test_codec_refuses_a_dbc_that_is_not_the_template(tmp_path):
    p = tmp_path / "asm.dbc"
    p.write_text(dbc_for_assembly(ASM))  # per-node copies: no node-0 templates (but HEARTBEAT_CENTRAL)
    with pytest.raises(ProtocolError, match=r"frame 0x1050A000 must be the 8-byte extended message HEARTBEAT"):
        Codec(ASM, dbc_path=p)
    with pytest.raises(ProtocolError, match="cannot load the Swarmlink DBC"):
        Codec(ASM, dbc_path=tmp_path / "missing.dbc")


# --------------------------------------------------------------------- speed


def test_round_trips_are_fast():
    """Encode + decode of the per-period messages; the target is > 20,000 round trips/s (CI machines vary:
    this guards against a many-fold regression, the measured rate is printed)."""
    R = rpy_to_rotmat(np.array([0.1, -0.2, 0.3]))
    n = 6000
    t0 = time.perf_counter()
    for k in range(n // 3):
        ANY.decode(ANY.encode_setpoint(1, R, 20.0, k & 15))
        ANY.decode(ANY.encode_att_telem(2, R, 20.0, k & 15))
        ANY.decode(ANY.encode_rate_telem(3, (0.1, 0.2, 0.3), 0, k & 255))
    rate = n / (time.perf_counter() - t0)
    print(f"Swarmlink encode+decode: {rate:,.0f} round trips/s")
    assert rate > 5000


# --------------------------------------------------------------------- the per-assembly DBC, message by message

CENTRAL_TO_NODE = (MsgType.ARM_MODE, MsgType.ATT_SETPOINT)


def test_dbc_for_assembly_names_every_sender_receiver_and_comment():
    """What a CAN tool shows: one node per quadrotor (N1..N3, described by name, ID and thrust_max) after CENTRAL;
    each per-node copy sent by whoever the direction table says (central -> node: CENTRAL; telemetry and a
    quadrotor's heartbeat: that quadrotor) and received by the other end; the central's heartbeat received by
    every quadrotor; each comment the template's, prefixed with whose frame it is; the template's version."""
    db = cantools.database.load_string(dbc_for_assembly(ASM), database_format="dbc")
    assert db.version == TEMPLATE.version == "swarmlink 2"
    assert [(n.name, n.comment) for n in db.nodes] == [
        ("CENTRAL", "the central computer (node 0)"),
        ("N1", "quadrotor 'sub1', node 1, thrust_max 40 N"),
        ("N2", "quadrotor 'sub2', node 2, thrust_max 40 N"),
        ("N3", "quadrotor 'sub3', node 3, thrust_max 40 N"),
    ]
    for s in ASM.subs:
        n = s.node_id
        for t in MsgType:
            m = db.get_message_by_name(f"{t.name}_N{n}")
            template = TEMPLATE.get_message_by_name(t.name)
            assert m.frame_id == frame_id(t, n)
            down = t in CENTRAL_TO_NODE
            assert m.senders == (["CENTRAL"] if down else [f"N{n}"]), m.name
            assert {tuple(sig.receivers) for sig in m.signals} == {(f"N{n}",) if down else ("CENTRAL",)}, m.name
            assert m.comment == f"Node {n} ({s.name}). {template.comment}"
            assert [sig.name for sig in m.signals] == [sig.name for sig in template.signals]
    hb = db.get_message_by_name("HEARTBEAT_CENTRAL")
    assert hb.frame_id == 0x1050A000 and hb.senders == ["CENTRAL"]
    assert {tuple(sig.receivers) for sig in hb.signals} == {("N1", "N2", "N3")}
    assert hb.comment == f"The central computer. {TEMPLATE.get_message_by_name('HEARTBEAT').comment}"
    # the template itself is left as it was (the copies are deep)
    assert all(
        sig.receivers in (["QUAD"], ["CENTRAL"], ["QUAD", "CENTRAL"]) for m in TEMPLATE.messages for sig in m.signals
    )


def test_counter_tracker_edges():
    """The smallest modulus, 2: only the other value is new. Non-integers are refused; resetting one key (or one
    never seen) leaves the others; every repeat is counted."""
    two = CounterTracker(2)
    assert two.accept("k", 0) and two.accept("k", 1) and two.accept("k", 0) and not two.accept("k", 0)
    for bad in (1, 0, 2.5, 16.0, True, "16"):
        with pytest.raises(ValueError, match=f"^modulus = {re.escape(repr(bad))}: must be an integer >= 2$"):
            CounterTracker(bad)  # type: ignore[arg-type]
    c = CounterTracker(16)
    assert c.accept("a", 3) and c.accept("b", 5)
    assert not c.accept("a", 3) and not c.accept("a", 3) and c.repeated == 2
    c.reset("a")
    c.reset("never seen")  # no error
    assert c.last("a") is None and c.last("b") == 5
    with pytest.raises(OutOfRangeError, match=r"^counter = 16 is outside \[0, 15\]$"):
        c.accept("a", 16)
    with pytest.raises(OutOfRangeError, match=r"^counter = -1 is outside \[0, 15\]$"):
        c.accept("a", -1)


def test_reject_counter_repr_sorts_the_reasons():
    r = RejectCounter()
    for e in (UnknownFrameError("a"), BadLengthError("b"), UnknownFrameError("c")):
        r.add(e)
    assert repr(r) == "RejectCounter(total=3, by_reason={'BadLengthError': 1, 'UnknownFrameError': 2})"
    assert r.last_error is not None and str(r.last_error) == "c"


def test_encoder_errors_name_their_message():
    for call, name in (
        (lambda: ANY.encode_arm(9, 1, 0), "ARM_MODE"),
        (lambda: ANY.encode_setpoint(9, np.eye(3), 1.0, 0), "ATT_SETPOINT"),
        (lambda: ANY.encode_att_telem(9, np.eye(3), 1.0, 0), "ATT_TELEM"),
        (lambda: ANY.encode_rate_telem(9, [0, 0, 0], 0, 0), "RATE_TELEM"),
        (lambda: ANY.encode_heartbeat(9, 0, 0, 0), "HEARTBEAT"),
    ):
        with pytest.raises(ForeignNodeError, match=f"^{name}: node_id = 9 is not in assembly 'prototype'"):
            call()


def test_codec_names_what_is_wrong_with_a_dbc(tmp_path):
    """The template with ARM_MODE moved to another frame ID (every reference to it), or with ATT_SETPOINT
    renamed: the codec says which frame and what it found."""
    text = DBC_PATH.read_text()
    arm, sp = str(frame_id(MsgType.ARM_MODE, 0) | 0x80000000), str(frame_id(MsgType.ATT_SETPOINT, 0) | 0x80000000)
    assert (arm, sp) == ("2169544960", "2186322432")  # the DBC writes extended IDs with bit 31 set
    moved = tmp_path / "moved.dbc"
    moved.write_text(text.replace(arm, str(int(arm) + 5)))
    with pytest.raises(
        ProtocolError, match=rf"^{re.escape(str(moved))}: no message with frame ID 0x0150A100 \(ARM_MODE\)$"
    ):
        Codec(ASM, dbc_path=moved)
    renamed = tmp_path / "renamed.dbc"
    renamed.write_text(text.replace(f"BO_ {sp} ATT_SETPOINT:", f"BO_ {sp} ATT_SP:"))
    with pytest.raises(
        ProtocolError,
        match=rf"^{re.escape(str(renamed))}: frame 0x0250A200 must be the 8-byte extended message ATT_SETPOINT, "
        r"found ATT_SP \(8 bytes, extended=True\)$",
    ):
        Codec(ASM, dbc_path=renamed)
    assert Codec(ASM).node_ids == (1, 2, 3) and Codec(ASM).dbc_path == DBC_PATH


# --------------------------------------------------------------------- a codec built in the test; limits, messages
# (the module's codecs are built at import; these checks run on one made here, so a change to Codec.__init__ shows)


def _attitude_frame(node: int, roll_raw: int, pitch_raw: int = 0, yaw_raw: int = 0) -> can.Message:
    """An ATT_TELEM frame with hand-packed little-endian i16 angles (1e-4 rad), thrust 0, counter 0."""
    data = b"".join(v.to_bytes(2, "little", signed=True) for v in (roll_raw, pitch_raw, yaw_raw)) + bytes(2)
    return can.Message(arbitration_id=frame_id(MsgType.ATT_TELEM, node), data=data)


def test_a_fresh_codec_takes_its_ranges_from_the_dbc_to_the_quantum():
    """Roll is [-3.1416, 3.1416] rad in the DBC: raw +-31416 decodes, raw +-31417 (one 1e-4 quantum out) does not.
    The reserved ARM_MODE bits have no range in the DBC and must be 0."""
    codec = Codec(ASM, role="central")
    assert codec.role == "central" and Codec(ASM, role="node").role == "node"
    for raw_roll in (31416, -31416):
        d = codec.decode(_attitude_frame(1, raw_roll))
        assert isinstance(d, AttTelem)
        # roll about the body x axis by 3.1416 rad (FRD) is, in ENU/FLU, the same angle about FLU x
        assert rotation_angle(d.R_WB.T @ rpy_ned_frd_to_enu_flu((raw_roll * 1e-4, 0.0, 0.0))) < 1e-12
    for raw_roll in (31417, -31417):
        with pytest.raises(OutOfRangeError, match=rf"roll = {re.escape(repr(raw_roll * 1e-4))}.*outside \[-3\.1416"):
            codec.decode(_attitude_frame(1, raw_roll))
    arm = Codec(ASM).encode_arm(2, Mode.OFFBOARD, 200)
    assert bytes(arm.data) == bytes([2, 200, 0, 0, 0, 0, 0, 0])
    assert (NODE.decode(arm).mode, NODE.decode(arm).counter) == (Mode.OFFBOARD, 200)
    # the emulated node 3's unique ID 0x53494C03 ("SIL" 3) by default, uptime 7 (24 bits), then health 1 |
    # mode 3 << 2 | protocol version 2 << 5 = 0x4D
    hb = Codec(ASM).encode_heartbeat(3, 7, Health.WARNING, Mode.HOLD)
    assert bytes(hb.data) == bytes([0x03, 0x4C, 0x49, 0x53, 7, 0, 0, 0x4D])
    bad = bytearray(Codec(ASM).encode_rate_telem(1, [0, 0, 0], 0, 0).data)
    bad[6] = 4
    with pytest.raises(OutOfRangeError, match="health = 4 decoded"):
        Codec(ASM).decode(can.Message(arbitration_id=frame_id(MsgType.RATE_TELEM, 1), data=bytes(bad)))


def test_ned_yaw_of_exactly_pi_goes_on_the_wire_as_minus_pi():
    """FLU facing South (forward (0, -1, 0), left = East, up): NED yaw 180 deg exactly; the wire's range is
    [-pi, pi), so it is sent as -pi: raw -31416."""
    R = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert enu_flu_to_rpy_ned_frd(R)[2] == math.pi
    assert raw(ANY.encode_setpoint(1, R, 1.0, 0))["yaw"] == -31416


def test_frame_id_and_split_refuse_non_integers_and_take_zero():
    for bad in (True, 1.0, "1"):
        with pytest.raises(OutOfRangeError, match=rf"^node_id = {re.escape(repr(bad))} is outside 0\.\.127$"):
            frame_id(MsgType.ATT_TELEM, bad)  # type: ignore[arg-type]
        with pytest.raises(UnknownFrameError, match=rf"^arbitration ID {re.escape(repr(bad))} is not a 29-bit ID$"):
            split_frame_id(bad)  # type: ignore[arg-type]
    with pytest.raises(UnknownFrameError, match=r"^message type 4660 is not a Swarmlink MsgType$"):
        frame_id(0x1234, 1)  # type: ignore[arg-type]
    assert split_frame_id(0) == (0, 0, 0) and frame_id(MsgType.HEARTBEAT, 0) == (16 << 24) | (20640 << 8)


def test_rotation_checks_each_orthonormality_condition():
    """Six matrices, each breaking exactly one of |c_i| = 1 (i = 0, 1, 2) or c_i . c_j = 0 by about 1e-3 (the
    tolerance is 1e-5); and reflections, including one whose first cofactor is 0 (x <-> y)."""
    eps = 1e-3
    broken = []
    for i in range(3):  # a column 0.1 % too long
        m = np.eye(3)
        m[i, i] = 1.0 + eps
        broken.append(m)
    for i, j in ((0, 1), (0, 2), (1, 2)):  # column j tilted towards column i, still unit length
        m = np.eye(3)
        m[i, j], m[j, j] = math.sin(eps), math.cos(eps)
        broken.append(m)
    for m in broken:
        with pytest.raises(OutOfRangeError, match=r"^ATT_TELEM: R_WB is not a rotation matrix \(max \|R\^T R - I\|"):
            ANY.encode_att_telem(1, m, 1.0, 0)
    swap = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    for m in (swap, np.diag([1.0, 1.0, -1.0])):
        with pytest.raises(OutOfRangeError, match=r"\(determinant -1: a reflection\)$"):
            ANY.encode_att_telem(1, m, 1.0, 0)
    with pytest.raises(OutOfRangeError, match=r"^ATT_SETPOINT: R_WB_d is not a 3x3 matrix of numbers$"):
        ANY.encode_setpoint(1, [["a"] * 3] * 3, 1.0, 0)
    # numbers given as text are numbers (as float() takes them)
    text = [[str(v) for v in row] for row in np.eye(3)]
    assert bytes(ANY.encode_setpoint(1, text, 1.0, 0).data) == bytes(ANY.encode_setpoint(1, np.eye(3), 1.0, 0).data)


def test_value_errors_are_exact():
    cases = [
        (lambda: ANY.encode_arm(1, 1, 256), "ARM_MODE: counter = 256 is outside [0, 255]"),
        (lambda: ANY.encode_heartbeat(1, 0, 4, 0), "HEARTBEAT: health = 4 is outside [0, 3]"),
        (lambda: ANY.encode_rate_telem(1, [0, 33.0, 0], 0, 0),
         "RATE_TELEM: w_B_FRD[1] = -33.0 rad/s is outside [-32.768, 32.767] rad/s"),
        (lambda: ANY.encode_rate_telem(1, ["a", 0, 0], 0, 0), "RATE_TELEM: w_B is not a 3-vector of numbers"),
        (lambda: ANY.encode_rate_telem(1, [0, 0], 0, 0), "RATE_TELEM: w_B must be a 3-vector (rad/s), got shape (2,)"),
        (lambda: ANY.encode_setpoint(1, np.eye(3), "x", 0), "ATT_SETPOINT: thrust_N = 'x' is not a number"),
    ]  # fmt: skip
    for call, message in cases:
        with pytest.raises(OutOfRangeError, match=f"^{re.escape(message)}$"):
            call()
    assert np.allclose(ANY.decode(ANY.encode_rate_telem(1, ["1", "2", "3"], 0, 0)).w_B, [1, 2, 3], atol=1e-3)

    with pytest.raises(OutOfRangeError, match=r"^M: f = 5\.0 is outside \[0, 1\]$"):  # no unit, no reason
        _float("M", "f", 5, 0.0, 1.0)
    assert RejectCounter().last_error is None


def test_decode_errors_describe_the_frame():
    """Bits of the ID spelt out by hand: 0x1FFFFFFF is priority 31, type 0xFFFF = 65535, bit 7 1; 0x12345678 is
    priority 0x12 = 18, type 0x3456 = 13398, bit 7 0; 0x12345680 has bit 7 1 and bit 8 0."""
    cases = [
        (can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(8)),
         "frame 0x123 is a standard 11-bit frame; Swarmlink uses extended data frames"),
        (can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=8),
         "frame 0x123 is a remote frame; Swarmlink uses extended data frames"),
        (can.Message(arbitration_id=0x123, is_error_frame=True, data=bytes(8)),
         "frame 0x123 is an error frame; Swarmlink uses extended data frames"),
        (can.Message(arbitration_id=1 << 29, data=bytes(8)), "arbitration ID 0x20000000 is not a 29-bit ID"),
        (can.Message(arbitration_id=0, data=bytes(8)),
         "frame 0x00000000 (priority 0, type 0, bit 7 0) is no Swarmlink message"),
        (can.Message(arbitration_id=0x1FFFFFFF, data=bytes(8)),
         "frame 0x1FFFFFFF (priority 31, type 65535, bit 7 1) is no Swarmlink message"),
        (can.Message(arbitration_id=0x12345678, data=bytes(8)),
         "frame 0x12345678 (priority 18, type 13398, bit 7 0) is no Swarmlink message"),
        (can.Message(arbitration_id=0x12345680, data=bytes(8)),
         "frame 0x12345680 (priority 18, type 13398, bit 7 1) is no Swarmlink message"),
    ]  # fmt: skip
    for msg, text in cases:
        with pytest.raises(UnknownFrameError, match=f"^{re.escape(text)}$"):
            ANY.decode(msg)


def test_every_reflection_is_refused_and_a_bool_is_no_counter():
    """200 random reflections (pydrake rotations times diag(1, 1, -1): orthonormal, determinant -1) are refused
    as reflections; True is not a counter even though it is an int."""
    from pydrake.math import RollPitchYaw, RotationMatrix

    rng = np.random.default_rng(7)
    for rpy in rng.uniform(-3.0, 3.0, size=(200, 3)):
        M = RotationMatrix(RollPitchYaw(*rpy)).matrix() @ np.diag([1.0, 1.0, -1.0])
        with pytest.raises(OutOfRangeError, match=r"\(determinant -1: a reflection\)$"):
            ANY.encode_att_telem(1, M, 1.0, 0)
    with pytest.raises(OutOfRangeError, match=r"^ATT_SETPOINT: counter = True is not an integer$"):
        ANY.encode_setpoint(1, np.eye(3), 1.0, True)


# --------------------------------------------------------------------- DroneCAN on the same bus


def dronecan_reading(arbitration_id: int) -> tuple[int, int, bool]:
    """(data type ID, source node, anonymous) as DroneCAN reads a 29-bit message frame (libuavcan's
    ``Frame::parse``): source node = bits 6..0, service flag = bit 7, type = bits 23..8 — of which only the low 2
    bits for an anonymous frame (source node 0), the rest being a discriminator."""
    assert not arbitration_id & 0x80, "a service frame"
    src = arbitration_id & 0x7F
    type_id = (arbitration_id >> 8) & 0xFFFF
    return (type_id & 3 if src == 0 else type_id), src, src == 0


# Message type IDs in DroneCAN's vendor range that published definitions use (github.com/dronecan/DSDL: ardupilot,
# com.xckj, com.volz, com.aeronavics, cuav, ion, mppt, remoteid and the SIYI ESCs; 20100 is SIYI_ESC_ID_Get).
TAKEN_VENDOR_IDS = {
    *range(20000, 20011), 20020, 20035, 20036, 20050, 20100, 20101, 20110, 20111, 20130, 20131, *range(20150, 20158),
    20300, 20540, 20790, 20791, 20792, 20800, 20801, 20802, 20809,
}  # fmt: skip


def test_every_frame_is_a_dronecan_vendor_type_no_definition_uses_and_node_0_reads_as_no_message():
    """Every Swarmlink frame ID, to every node 0..127, read as DroneCAN reads it: a message type in the vendor range
    20000-20999 that no published definition uses (so PX4's uavcan driver and the DroneCAN GUI tool find no
    definition and drop it), or — the central's HEARTBEAT from node 0 — an anonymous frame of type 20640 & 3 = 0,
    which no message has (1 would be uavcan.protocol.dynamic_node_id.Allocation, which PX4's allocation server
    acts on). Version 1's types 0x0A01-0x0A21 (2561-2593) were DroneCAN's standard range, and its central
    heartbeat read as an anonymous type 0x0A01 & 3 = 1: an allocation request."""
    assert all(20000 <= int(t) <= 20999 and int(t) not in TAKEN_VENDOR_IDS for t in MsgType)
    assert int(MsgType.HEARTBEAT) % 4 == 0
    for t in MsgType:  # node 0 sends only HEARTBEAT (the encoders refuse node 0 for anything else)
        for node in range(0 if t is MsgType.HEARTBEAT else 1, 128):
            type_id, src, anonymous = dronecan_reading(frame_id(t, node))
            assert src == node and anonymous == (node == 0)
            assert type_id == (0 if anonymous else int(t))
    for encode in (lambda: ANY.encode_arm(0, 1, 0), lambda: ANY.encode_setpoint(0, np.eye(3), 1.0, 0)):
        with pytest.raises(ForeignNodeError):
            encode()
    assert dronecan_reading((16 << 24) | (0x0A01 << 8)) == (1, 0, True)  # version 1's central heartbeat
    assert all(2561 <= v <= 2593 for v in (0x0A01, 0x0A02, 0x0A10, 0x0A20, 0x0A21))


# --------------------------------------------------------------------- HEARTBEAT: protocol version, unique ID


def test_the_bridge_tracks_each_nodes_unique_id_and_counts_other_versions_and_other_boards():
    """Node 1's heartbeat from its board (unique ID 0x53494C01, version 2), again, then from another board
    (0xDEADBEEF) with the uptime still going up: one identity change, counted as a restart (counters afresh: the
    ATT_TELEM counter last accepted is new again). Node 3 speaking version 1 twice: 2 mismatches, no change."""

    store = TelemetryStore(Codec(ASM, role="central"), NODES)
    att = ANY.encode_att_telem(1, np.eye(3), 10.0, 5)
    store.on_message_received(att)
    for uptime, uid in ((3, None), (4, None), (5, 0xDEADBEEF)):
        store.on_message_received(ANY.encode_heartbeat(1, uptime, 0, 2, uid))
    store.on_message_received(att)  # counter 5 again: a repeat before, new after the other board's heartbeat
    for uptime in (7, 8):
        store.on_message_received(ANY.encode_heartbeat(3, uptime, 0, 2, protocol_version=1))
    ident = store.identity.as_dict()
    assert ident == {
        "unique_ids": {1: "0xDEADBEEF", 3: "0x53494C03"},
        "versions": {1: 2, 3: 1},
        "identity_changes": 1,
        "version_mismatches": 2,
    }
    assert store.restarts == {1: 1, 2: 0, 3: 0}
    assert store.nodes[1].att_seq == 2 and store.counters.repeated == 0
    assert store.rejects.total == 0 and store.received == 7


# --------------------------------------------------------------------- error frames (SocketCAN)


def error_frame(classes: int, data: list[int] | None = None) -> can.Message:
    """An error frame as python-can's SocketCAN interface delivers it: ``is_error_frame``, the class bits
    (linux/can/error.h) in the ID (``can_id & 0x7FF``, no EFF flag), 8 data bytes (``CAN_ERR_DLC``)."""
    return can.Message(arbitration_id=classes, is_extended_id=False, is_error_frame=True, dlc=8,
                       data=bytes((data or []) + [0] * (8 - len(data or []))))  # fmt: skip


def test_error_frames_decode_to_their_class_controller_status_and_state():

    bus_off = decode_error_frame(error_frame(0x040))
    assert (bus_off.classes, bus_off.state) == (("bus_off",), "bus-off")
    warn = decode_error_frame(error_frame(0x004, [0, 0x04]))  # CAN_ERR_CRTL, data[1] CAN_ERR_CRTL_RX_WARNING
    assert (warn.classes, warn.controller, warn.state) == (("controller",), ("rx_warning",), "error-warning")
    passive = decode_error_frame(error_frame(0x004 | 0x200, [0, 0x20, 0, 0, 0, 0, 130, 12]))  # TX passive, counters
    assert (passive.controller, passive.state, passive.tx_errors, passive.rx_errors) == (
        ("tx_passive",), "error-passive", 130, 12,
    )  # fmt: skip
    active = decode_error_frame(error_frame(0x004, [0, 0x40]))
    assert (active.controller, active.state) == (("back_to_active",), "error-active")
    assert decode_error_frame(error_frame(0x100)).state == "error-active"  # controller restarted
    prot = decode_error_frame(error_frame(0x008 | 0x080, [0, 0, 0x04, 0x0A]))  # stuff error in the data field
    assert (prot.classes, prot.state, prot.tx_errors) == (("protocol", "bus_error"), None, None)
    assert decode_error_frame(error_frame(0x002 | 0x020 | 0x001 | 0x010)).classes == (
        "tx_timeout", "lost_arbitration", "transceiver", "no_ack",
    )  # fmt: skip
    assert decode_error_frame(error_frame(0x400)).unknown_bits == 0x400
    with pytest.raises(ValueError, match="^frame 0x123 is not an error frame$"):
        decode_error_frame(can.Message(arbitration_id=0x123))


def test_the_bridge_counts_error_frames_apart_from_rejected_frames_and_reports_the_worst_state():
    """Through the store (as the Notifier hands frames over): warning, error-passive with counters 128/0, bus-off,
    restarted, a bus error; and one data frame that is no Swarmlink message. The 5 error frames are bus errors, not
    rejects; the state ends error-active (restarted) after the worst, bus-off; the stats carry it all."""

    bus = can.Bus(interface="virtual", channel=f"test-err-{uuid.uuid4().hex}", receive_own_messages=False)
    try:
        br = CanBridge(ASM, bus, notifier=False)
        for f in (
            error_frame(0x004, [0, 0x08]),
            error_frame(0x204, [0, 0x20, 0, 0, 0, 0, 128, 0]),
            error_frame(0x040),
            error_frame(0x100),
            error_frame(0x088, [0, 0, 0x01]),
            can.Message(arbitration_id=0x1234, data=bytes(8)),
        ):
            br.store.on_message_received(f)
        st = br.stats()
    finally:
        bus.shutdown()
    assert st["bus_errors"] == {
        "frames": 5,
        "by_kind": {"bus_error": 1, "bus_off": 1, "controller": 2, "error_counters": 1, "protocol": 1,
                    "restarted": 1, "tx_passive": 1, "tx_warning": 1},
        "state": "error-active",
        "worst": "bus-off",
        "tx_errors": 128,
        "rx_errors": 0,
    }  # fmt: skip
    assert st["rejected"] == {"UnknownFrameError": 1} and st["received"] == 0


# --------------------------------------------------------------------- kernel filters


def test_the_bridge_filters_its_bus_to_its_nodes_frames():
    """It sets python-can filters for exactly its nodes' ATT_TELEM, RATE_TELEM and HEARTBEAT (3 x 3 exact 29-bit
    IDs; SocketCAN applies them in the kernel, the virtual bus in software). On a virtual bus: of a setpoint (its
    own kind of frame), node 9's telemetry, a standard frame and node 2's ATT_TELEM, only the last comes out."""

    filters = central_rx_filters(NODES)
    assert len(filters) == 9 and all(f["can_mask"] == 0x1FFFFFFF and f["extended"] for f in filters)
    assert [f["can_id"] for f in filters[:3]] == [0x0350A301, 0x0350A401, 0x1050A001]
    ch = f"test-filters-{uuid.uuid4().hex}"
    tx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    rx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    try:
        CanBridge(ASM, rx, notifier=False)
        assert rx.filters == filters
        nine = can.Message(arbitration_id=frame_id(MsgType.ATT_TELEM, 9), data=bytes(8))
        ours = ANY.encode_att_telem(2, np.eye(3), 1.0, 1)
        for m in (
            ANY.encode_setpoint(1, np.eye(3), 1.0, 0),
            nine,
            can.Message(arbitration_id=0x101, is_extended_id=False, data=bytes(8)),
            ours,
        ):
            tx.send(m)
        got = rx.recv(timeout=1.0)
        assert got is not None and got.arbitration_id == ours.arbitration_id
        assert rx.recv(timeout=0.05) is None
    finally:
        tx.shutdown()
        rx.shutdown()


def test_a_fault_injector_hands_the_filters_to_the_bus_it_wraps():

    inner = can.Bus(interface="virtual", channel=f"test-ff-{uuid.uuid4().hex}", receive_own_messages=False)
    inner.set_filters([{"can_id": 1, "can_mask": 1, "extended": True}])
    fb = FaultyBus(inner, FaultSpec())
    try:
        assert inner.filters == [{"can_id": 1, "can_mask": 1, "extended": True}]  # wrapping keeps them
        fb.set_filters([{"can_id": 5, "can_mask": 0x1FFFFFFF, "extended": True}])
        assert inner.filters == [{"can_id": 5, "can_mask": 0x1FFFFFFF, "extended": True}]
    finally:
        fb.shutdown()


# --------------------------------------------------------------------- receive timestamps


def test_receive_age_is_the_time_since_the_receive_timestamp_on_the_wall_clock():

    now = lambda: 1_700_000_000.0  # noqa: E731
    assert receive_age(1_700_000_000.0 - 0.25, now) == pytest.approx(0.25, abs=1e-9)
    assert receive_age(0.0, now) == 0.0  # python-can's default: never went through a bus
    assert receive_age(1_700_000_000.0 + 0.01, now) == 0.0  # a clock step: not in the future
    assert receive_age(1234.5, now) == 0.0  # an interface counting from its own power-up
    assert receive_age(1_700_000_000.0 - MAX_CLOCK_OFFSET_S + 1, now) == pytest.approx(MAX_CLOCK_OFFSET_S - 1)
    assert receive_age(math.nan, now) == 0.0 and receive_age(math.inf, now) == 0.0


def test_link_freshness_counts_from_when_a_frame_was_received_not_from_when_the_bridge_saw_it():
    """The bridge's update at t = 0 takes node 1's ATT_TELEM received just now, node 2's received 0.3 s ago (it sat
    in a socket buffer while the process stalled) and node 3's without a timestamp: nodes 1 and 3 are fresh, node 2
    is lost at once (0.3 s > telemetry_timeout 0.1 s); one update later node 2's next frame, received now, makes
    it fresh again."""
    import time as _time

    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    bus = can.Bus(interface="virtual", channel=f"test-age-{uuid.uuid4().hex}", receive_own_messages=False)
    try:
        b = DiagramBuilder()
        br = b.AddSystem(CanBridge(ASM, bus, notifier=False))
        b.Connect(b.AddSystem(ConstantVectorSource(np.tile([1.0, 0, 0, 0], 3))).get_output_port(),
                  br.GetInputPort("attitude_command"))  # fmt: skip
        b.Connect(b.AddSystem(ConstantVectorSource(np.full(3, 20.0))).get_output_port(),
                  br.GetInputPort("thrust_command"))  # fmt: skip
        diagram = b.Build()
        ctx = diagram.CreateDefaultContext()
        now = _time.time()
        for node, stamp in ((1, now), (2, now - 0.3), (3, 0.0)):
            m = ANY.encode_att_telem(node, np.eye(3), 10.0, 1)
            m.timestamp = stamp
            br.store.on_message_received(m)
        from pydrake.systems.analysis import Simulator

        sim = Simulator(diagram, ctx)
        sim.AdvanceTo(0.0)
        health = br.GetOutputPort("link_health").Eval(br.GetMyContextFromRoot(sim.get_context()))
        assert health.tolist() == [1.0, 0.0, 1.0]
        assert br.stats()["link_losses"] == 0  # (never healthy yet: not a loss)
        m = ANY.encode_att_telem(2, np.eye(3), 10.0, 2)
        m.timestamp = _time.time()
        br.store.on_message_received(m)
        sim.AdvanceTo(1.5 / 256.0)  # (the update at 1/256 runs in the step that starts there)
        health = br.GetOutputPort("link_health").Eval(br.GetMyContextFromRoot(sim.get_context()))
        assert health.tolist() == [1.0, 1.0, 1.0]
    finally:
        bus.shutdown()


# --------------------------------------------------------------------- outages of 1 to 40 frames

PERIOD = 1.0 / 256.0


def first_accepted_after_outage(n_lost: int, modulus: int = 16, k0: int = 20) -> tuple[int, int]:
    """A sender counting (k + 1) mod ``modulus`` on frame k; frames k0 .. k0 + n_lost - 1 lost. Returns (the first
    frame index the tracker accepts after the outage, repeats counted)."""
    c = CounterTracker(modulus)
    for k in range(k0):
        assert c.accept("n", (k + 1) % modulus)
    k = k0 + n_lost
    while not c.accept("n", (k + 1) % modulus):
        k += 1
    return k, c.repeated


@pytest.mark.parametrize("modulus", [16, 256])
def test_after_an_outage_of_1_to_40_frames_the_first_frame_is_new_unless_it_repeats_the_last_counter(modulus):
    """For every outage of N = 1..40 frames the first frame after it (index k0 + N) is accepted, except when its
    counter equals the last accepted one, (N + 1) mod m = 0: N = 15 and 31 for the 4-bit counter (ATT_SETPOINT,
    ATT_TELEM), none up to 40 for the 8-bit one (RATE_TELEM, ARM_MODE; N = 255 would be). Then it is counted as a
    repeat and the next frame, one period later, is accepted. (Version 1 refused N = 8..15 mod 16 for up to 8.)"""
    for n in range(1, 41):
        k, repeated = first_accepted_after_outage(n, modulus)
        wraps = (n + 1) % modulus == 0
        assert (k, repeated) == ((20 + n + 1, 1) if wraps else (20 + n, 0)), n
    assert [n for n in range(1, 41) if first_accepted_after_outage(n, modulus)[1]] == (
        [15, 31] if modulus == 16 else []
    )


class _OneNodeTelemetry:
    """Builds a LeafSystem feeding the bridge's store every period (the frame of period k at k/256 s, counter
    (k + 1) mod 16) for nodes 1..3, node 2's missing for periods k0 .. k0 + n_lost - 1."""

    def __new__(cls, bridge, k0: int, n_lost: int):
        from pydrake.systems.framework import LeafSystem

        class Telemetry(LeafSystem):
            def __init__(self):
                super().__init__()
                self.DeclarePeriodicPublishEvent(PERIOD, 0.0, self._send)

            def _send(self, context) -> None:
                k = round(context.get_time() / PERIOD)
                for nid in NODES:
                    if nid == 2 and k0 <= k < k0 + n_lost:
                        continue
                    bridge.store.on_message_received(ANY.encode_att_telem(nid, np.eye(3), 10.0, (k + 1) % 16))

        return Telemetry()


def link_health_rows(k0: int, n_lost: int, periods: int) -> tuple[np.ndarray, dict]:
    """The bridge alone (no Notifier) with that telemetry for ``periods`` updates: node 2's link_health output
    after each update k = 0 .. periods - 1 (sampled half a period later), and the bridge's stats."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder, LeafSystem
    from pydrake.systems.primitives import ConstantVectorSource

    rows: list[float] = []

    class Probe(LeafSystem):
        def __init__(self):
            super().__init__()
            self._u = self.DeclareVectorInputPort("link_health", ASM.n)
            self.DeclarePeriodicPublishEvent(PERIOD, 0.5 * PERIOD, lambda ctx: rows.append(self._u.Eval(ctx)[1]))

    class _Null(can.BusABC):
        def __init__(self):
            super().__init__(channel="null")

        def send(self, msg, timeout=None) -> None:
            pass

        def _recv_internal(self, timeout):
            return None, False

    b = DiagramBuilder()
    br = b.AddSystem(CanBridge(ASM, _Null(), period=PERIOD, notifier=False))
    b.Connect(b.AddSystem(ConstantVectorSource(np.tile([1.0, 0, 0, 0], 3))).get_output_port(),
              br.GetInputPort("attitude_command"))  # fmt: skip
    b.Connect(b.AddSystem(ConstantVectorSource(np.full(3, 20.0))).get_output_port(), br.GetInputPort("thrust_command"))
    b.AddSystem(_OneNodeTelemetry(br, k0, n_lost))
    b.Connect(br.GetOutputPort("link_health"), b.AddSystem(Probe()).get_input_port())
    Simulator(b.Build()).AdvanceTo((periods - 0.25) * PERIOD)
    return np.array(rows), br.stats()


def test_link_health_after_outages_of_1_to_40_frames_recovers_on_the_first_new_frame():
    """Node 2's ATT_TELEM lost for N = 1..40 periods from period k0 = 10. Its last frame before is period 9's. The
    bridge marks it lost at the first update with t - 9/256 > 0.1 s, period 9 + 26 = 35, so only outages of 26
    frames or more lose it (N <= 25: healthy throughout). It is healthy again at the update that sees the first
    accepted frame: period 10 + N, or 10 + N + 1 for N = 31, whose first frame repeats the last counter (a 4-bit
    counter after 32 frames); exactly one link loss for N >= 26."""
    k0 = 10
    for n in range(1, 41):
        health, st = link_health_rows(k0, n, periods=k0 + n + 4)
        back = k0 + n + (1 if (n + 1) % 16 == 0 else 0)
        lost = np.flatnonzero(health < 0.5).tolist()
        assert lost == list(range(35, back)), (n, lost)  # empty for N <= 25
        assert st["link_losses"] == (1 if lost else 0) and st["stale_counters"] == 0, n
        assert st["repeated_counters"] == (1 if n in (15, 31) else 0), n


# --------------------------------------------------------------------- 10^5 random and 10^5 bit-flipped frames,
# into the bridge's receive path (the Notifier's listener) and the node's (its bus drain)

TEMPLATE_IDS = {frame_id(t, 0): t for t in MsgType}
STRUCTURAL = ("UnknownFrameError", "BadLengthError", "ForeignNodeError", "WrongDirectionError")


def expected_reason(m: can.Message, role: str) -> str | None:
    """What ``Codec.decode`` must say of frame ``m`` by its documented order of checks (frame kind, ID, length,
    node, direction), before it looks at the values: the error's class name, or None (the values decide)."""

    if m.is_error_frame or m.is_remote_frame or not m.is_extended_id or m.is_fd:
        return "UnknownFrameError"
    t = TEMPLATE_IDS.get(m.arbitration_id & ~0x7F)
    if t is None:
        return "UnknownFrameError"
    if m.dlc != 8 or len(m.data) != 8:
        return "BadLengthError"
    node = m.arbitration_id & 0x7F
    if node not in NODES and not (t is MsgType.HEARTBEAT and node == CENTRAL_NODE_ID):
        return "ForeignNodeError"
    from_central = DIRECTION[t] is Direction.CENTRAL_TO_NODE or node == CENTRAL_NODE_ID
    if role != "any" and from_central != (role == "node"):
        return "WrongDirectionError"
    return None


def fuzz_frames(kind: str, n: int, seed: int) -> list[can.Message]:
    """``random``: any ID (11 or 29 bits), DLC 0..8, any bytes, a few remote and error frames. ``flipped``: valid
    frames of every type, both directions, each with 1 to 3 of its 100 bits flipped: 29 ID bits, the 4 DLC bits
    (the data cut to the DLC, at most 8 bytes), the 64 data bits, and the extended, remote and error flags."""
    rng = np.random.default_rng(seed)
    frames = []
    if kind == "random":
        for k in range(n):
            ext = bool(rng.integers(2))
            aid = int(rng.integers(1 << 29)) if ext else int(rng.integers(1 << 11))
            dlc = int(rng.integers(0, 9))
            data = rng.integers(0, 256, dlc, dtype=np.uint8).tobytes()
            rtr, err = k % 97 == 1, k % 89 == 2  # a few remote and error frames
            frames.append(can.Message(arbitration_id=aid, is_extended_id=ext, dlc=dlc, data=data,
                                      is_remote_frame=rtr, is_error_frame=err, check=False))  # fmt: skip
        return frames
    valid = []
    for _ in range(400):
        node = int(rng.choice(NODES))
        R = rpy_to_rotmat(rng.uniform(-1.4, 1.4, 3))
        valid += [
            ANY.encode_setpoint(node, R, float(rng.uniform(0, TMAX[node])), int(rng.integers(16))),
            ANY.encode_att_telem(node, R, float(rng.uniform(0, TMAX[node])), int(rng.integers(16))),
            ANY.encode_rate_telem(node, rng.uniform(-30, 30, 3), int(rng.integers(4)), int(rng.integers(256))),
            ANY.encode_arm(node, int(rng.integers(3)), int(rng.integers(256))),
            ANY.encode_heartbeat(int(rng.choice([0, node])), int(rng.integers(2**24)), 0, int(rng.integers(5))),
        ]
    for _ in range(n):
        m = valid[int(rng.integers(len(valid)))]
        aid, dlc, data = m.arbitration_id, 8, bytearray(m.data)
        ext, rtr, err = True, False, False
        for pos in rng.choice(100, size=int(rng.integers(1, 4)), replace=False).tolist():
            if pos < 29:
                aid ^= 1 << pos
            elif pos < 33:
                dlc ^= 1 << (pos - 29)
            elif pos < 97:
                data[(pos - 33) // 8] ^= 1 << ((pos - 33) % 8)
            elif pos == 97:
                ext = not ext
            elif pos == 98:
                rtr = not rtr
            else:
                err = not err
        frames.append(can.Message(arbitration_id=aid if ext else aid & 0x7FF, is_extended_id=ext, dlc=dlc,
                                  data=bytes(data[: min(dlc, 8)]), is_remote_frame=rtr, is_error_frame=err,
                                  check=False))  # fmt: skip
    return frames


@pytest.mark.parametrize("kind", ["random", "flipped"])
def test_1e5_frames_into_the_bridges_receive_path_nothing_escapes_everything_is_counted(kind):
    """Each frame goes to the TelemetryStore as the Notifier hands it over. Error frames are counted as bus errors,
    every other frame is rejected with exactly the reason the check order gives (counted by reason, per class as
    predicted) or reaches the value checks: then it is received or rejected out of range. The counts add up to
    10^5 and nothing raises."""

    frames = fuzz_frames(kind, 100_000, seed=31 if kind == "random" else 32)
    store = TelemetryStore(Codec(ASM, role="central"), NODES)
    want = dict.fromkeys(STRUCTURAL, 0)
    error_frames = value_level = 0
    for m in frames:
        if m.is_error_frame:
            error_frames += 1
            continue
        reason = expected_reason(m, "central")
        if reason is None:
            value_level += 1
        else:
            want[reason] += 1
    for m in frames:
        store.on_message_received(m)  # nothing may escape
    got = store.rejects.by_reason
    assert {r: got.get(r, 0) for r in STRUCTURAL} == want
    assert set(got) <= {*STRUCTURAL, "OutOfRangeError"}
    assert store.bus_errors.frames == error_frames
    assert store.received + got.get("OutOfRangeError", 0) == value_level
    assert store.bus_errors.frames + store.rejects.total + store.received == len(frames)
    # this seed's numbers: (unknown, bad length, foreign node, wrong direction, error frames, received, out of range)
    counts = (*want.values(), error_frames, store.received, got.get("OutOfRangeError", 0))
    assert (
        counts
        == {
            "random": (98876, 0, 0, 0, 1124, 0, 0),  # random IDs: hardly ever a Swarmlink one
            "flipped": (40373, 5398, 7088, 22327, 2058, 20696, 2060),
        }[kind]
    )


@pytest.mark.parametrize("kind", ["random", "flipped"])
def test_1e5_frames_into_the_nodes_receive_path_nothing_escapes_everything_is_counted(kind):
    """The same through a virtual bus into node 1's NodeEmulator drain (its own codec, role "node"). 8-byte
    extended frames for another node are skipped unread (ignored); the rest are rejected with the predicted
    reason, or reach the value checks and are then a setpoint or an ARM_MODE for node 1 (received), another
    valid frame (ignored) or out of range. The counts add up to 10^5."""

    frames = fuzz_frames(kind, 100_000, seed=33 if kind == "random" else 34)
    want = dict.fromkeys(STRUCTURAL, 0)
    skipped = value_level = 0
    for m in frames:
        if m.is_extended_id and (m.arbitration_id & 0x7F) != 1 and m.dlc == 8:
            skipped += 1
            continue
        reason = expected_reason(m, "node")
        if reason is None:
            value_level += 1
        else:
            want[reason] += 1
    with virtual_pair() as (tx, rx):
        node = NodeEmulator(ASM, 0, rx, Codec(ASM, role="node"))
        for k in range(0, len(frames), 5000):
            for m in frames[k : k + 5000]:
                tx.send(m)
            node._drain()
    got = node.rejects.by_reason
    assert {r: got.get(r, 0) for r in STRUCTURAL} == want
    assert set(got) <= {*STRUCTURAL, "OutOfRangeError"}
    assert node.received + node.ignored + got.get("OutOfRangeError", 0) == skipped + value_level
    assert node.received + node.ignored + node.rejects.total == len(frames)
    # this seed's numbers: (unknown, bad length, foreign node, wrong direction, skipped, received, ignored, out of
    # range); no foreign node is rejected: a foreign node's 8-byte frame is skipped, a shorter one is a bad length
    counts = (*want.values(), skipped, node.received, node.ignored, got.get("OutOfRangeError", 0))
    assert (
        counts
        == {
            "random": (94389, 0, 0, 0, 5611, 0, 5611, 0),
            # 236 of the "received" are valid ARM_MODE frames for node 1, which the node now acts on
            "flipped": (14513, 5616, 0, 7368, 66564, 3070, 66564, 2869),
        }[kind]
    )


# --------------------------------------------------------------------- docs/protocol.md says what the code does


def test_the_protocol_document_shows_the_ids_frames_and_bus_loads_the_code_gives():
    """docs/protocol.md's ID table (template IDs), its example frames (ID and bytes, row by row, against the codec's
    encoding of the inputs each row describes) and its bus-load table (against ``swarmlink_load``)."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text()
    for t in MsgType:
        assert f"| {t.name} | {PRIORITY[t]} | {int(t)} |" in text and f"`0x{frame_id(t, 0):08X} \\| n`" in text, t
    examples = re.findall(r"^\| [^|]+ \| `([0-9A-F]{8})` \| `((?:[0-9A-F]{2} ?){8})` \|$", text, flags=re.M)
    R_north, roll = rpy_to_rotmat(np.array([0.0, 0.0, math.pi / 2])), rpy_to_rotmat(np.array([0.1, 0.0, math.pi / 2]))
    frames = [
        ANY.encode_setpoint(2, R_north, 20.0, 5),
        ANY.encode_setpoint(2, roll, 20.0, 5),
        ANY.encode_att_telem(2, R_north, 19.5, 6),
        ANY.encode_rate_telem(2, np.array([0.5, -0.25, 1.0]), 0, 200),  # FLU; FRD 0.5, 0.25, -1.0
        ANY.encode_arm(2, Mode.OFFBOARD, 7),
        ANY.encode_heartbeat(1, 42, Health.OK, Mode.OFFBOARD),
        ANY.encode_heartbeat(0, 42, Health.OK, Mode.OFFBOARD, unique_id=0x12345678),
    ]
    assert examples == [(f"{f.arbitration_id:08X}", bytes(f.data).hex(" ").upper()) for f in frames]
    for rate in (256, 128):
        row = next(ln for ln in text.splitlines() if ln.startswith(f"| {rate} Hz |"))
        cells = [c.strip() for c in row.strip("|").split("|")][1:7]
        assert cells == [f"{100 * swarmlink_load(n, float(rate)):.2f} %" for n in range(1, 7)], rate
