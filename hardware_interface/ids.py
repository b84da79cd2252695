"""Swarmlink IDs and enums: the 29-bit frame ID, the message types and the values they carry.

Swarmlink is the CAN protocol between the AVA's central computer and its PX4 quadrotors. The wire
format lives in ``swarmlink.dbc`` (next to this file, :data:`DBC_PATH`); :mod:`.codec` is its codec.

Frame IDs are 29-bit and laid out as DroneCAN's (``../shared/DESIGN.md`` §7)::

    bits 28..24  priority (0 highest)
    bits 23..8   message type (:class:`MsgType`)
    bit  7       0 (DroneCAN uses 1 for service frames; Swarmlink has none)
    bits 6..0    node ID: the quadrotor's (1..127), the destination of central->node messages and the
                 source of node->central ones. Node 0 is the central computer's own address; only its
                 HEARTBEAT uses it (a quadrotor's heartbeat and the central's must not share an ID:
                 CAN forbids two transmitters of one identifier).

=============  ====  ========  ======================  =====================================================
message        prio  type      direction               payload
=============  ====  ========  ======================  =====================================================
ARM_MODE          1  0x0A02    central -> node         mode u8 (0 disarmed, 1 armed, 2 offboard), counter u8
ATT_SETPOINT      2  0x0A10    central -> node         roll, pitch, yaw i16 (1e-4 rad, R_NED_FRD, ZYX), thrust
                                                       u12 (0..1 of thrust_max, along -z FRD), counter u4
ATT_TELEM         3  0x0A20    node -> central         as ATT_SETPOINT: measured attitude, applied thrust
RATE_TELEM        3  0x0A21    node -> central         p, q, r i16 (1e-3 rad/s, FRD), health u8, counter u8
HEARTBEAT        16  0x0A01    both, 1 Hz              uptime_s u32, health u8, mode u8, vendor_status u16
=============  ====  ========  ======================  =====================================================
"""

from __future__ import annotations

import enum
from pathlib import Path

from .errors import OutOfRangeError, UnknownFrameError

__all__ = [
    "DBC_PATH",
    "CENTRAL_NODE_ID",
    "NODE_ID_MAX",
    "PAYLOAD_LENGTH",
    "NODE_MASK",
    "ID_MASK_29",
    "MsgType",
    "Direction",
    "PRIORITY",
    "DIRECTION",
    "COUNTER_MODULUS",
    "Mode",
    "Health",
    "frame_id",
    "split_frame_id",
]

DBC_PATH = Path(__file__).with_name("swarmlink.dbc")
CENTRAL_NODE_ID = 0  # the central computer's address (its HEARTBEAT); never a quadrotor's
NODE_ID_MAX = 127
PAYLOAD_LENGTH = 8  # bytes, every Swarmlink message

NODE_MASK = 0x7F  # bits 6..0 of a frame ID: the node
ID_MASK_29 = 0x1FFFFFFF


class MsgType(enum.IntEnum):
    """Swarmlink message types: the 16-bit type field (bits 23..8) of the frame ID."""

    HEARTBEAT = 0x0A01
    ARM_MODE = 0x0A02
    ATT_SETPOINT = 0x0A10
    ATT_TELEM = 0x0A20
    RATE_TELEM = 0x0A21


class Direction(enum.Enum):
    CENTRAL_TO_NODE = "central->node"
    NODE_TO_CENTRAL = "node->central"
    BOTH = "both"


PRIORITY: dict[MsgType, int] = {
    MsgType.ARM_MODE: 1,
    MsgType.ATT_SETPOINT: 2,
    MsgType.ATT_TELEM: 3,
    MsgType.RATE_TELEM: 3,
    MsgType.HEARTBEAT: 16,
}

DIRECTION: dict[MsgType, Direction] = {
    MsgType.ARM_MODE: Direction.CENTRAL_TO_NODE,
    MsgType.ATT_SETPOINT: Direction.CENTRAL_TO_NODE,
    MsgType.ATT_TELEM: Direction.NODE_TO_CENTRAL,
    MsgType.RATE_TELEM: Direction.NODE_TO_CENTRAL,
    MsgType.HEARTBEAT: Direction.BOTH,
}

COUNTER_MODULUS: dict[MsgType, int] = {
    MsgType.ARM_MODE: 256,
    MsgType.ATT_SETPOINT: 16,
    MsgType.ATT_TELEM: 16,
    MsgType.RATE_TELEM: 256,
}


class Mode(enum.IntEnum):
    """Flight mode (HEARTBEAT.mode; ARM_MODE.mode requests one of the first three)."""

    DISARMED = 0
    ARMED = 1
    OFFBOARD = 2
    HOLD = 3
    FAILSAFE = 4


class Health(enum.IntEnum):
    """Node health (HEARTBEAT.health, RATE_TELEM.health), as DroneCAN NodeStatus."""

    OK = 0
    WARNING = 1
    ERROR = 2
    CRITICAL = 3


def frame_id(msg_type: MsgType, node_id: int) -> int:
    """The 29-bit arbitration ID of ``msg_type`` for ``node_id`` (0..127): priority | type | 0 | node."""
    try:
        t = MsgType(msg_type)
    except ValueError:
        raise UnknownFrameError(f"message type {msg_type!r} is not a Swarmlink MsgType") from None
    if isinstance(node_id, bool) or not isinstance(node_id, int) or not 0 <= node_id <= NODE_ID_MAX:
        raise OutOfRangeError(f"node_id = {node_id!r} is outside 0..{NODE_ID_MAX}")
    return (PRIORITY[t] << 24) | (int(t) << 8) | node_id


def split_frame_id(arbitration_id: int) -> tuple[int, int, int]:
    """(priority 0..31, message type id 0..0xFFFF, node id 0..127) of a 29-bit frame ID.

    A pure split: the type id need not be a known :class:`MsgType` and bit 7 (DroneCAN's service
    flag, always 0 in Swarmlink) is not part of the result. Raises :class:`UnknownFrameError` only for
    an ID that does not fit in 29 bits.
    """
    if isinstance(arbitration_id, bool) or not isinstance(arbitration_id, int) or not 0 <= arbitration_id <= ID_MASK_29:
        raise UnknownFrameError(f"arbitration ID {arbitration_id!r} is not a 29-bit ID")
    return arbitration_id >> 24, (arbitration_id >> 8) & 0xFFFF, arbitration_id & NODE_MASK
