"""Swarmlink IDs and enums: the 29-bit frame ID, the message types, the values they carry and the rates.

Swarmlink is the CAN protocol between the AVA's central computer and its PX4 quadrotors. The wire
format lives in ``swarmlink.dbc`` (next to this file, :data:`DBC_PATH`); :mod:`.codec` is its codec;
``docs/protocol.md`` is the specification a firmware developer implements the node side from.

Frame IDs are 29-bit and laid out as DroneCAN's message frames (``../shared/DESIGN.md`` §7), with the
message types in DroneCAN's **vendor range** (20000-20999), in a block no published DroneCAN definition
uses (20640-20644): a DroneCAN node on the same bus (PX4's uavcan driver, the DroneCAN GUI tool) finds no
definition for them and drops them, instead of reading every frame as a standard message::

    bits 28..24  priority (0 highest)
    bits 23..8   message type (:class:`MsgType`, 20640..20644)
    bit  7       0 (DroneCAN uses 1 for service frames; Swarmlink has none)
    bits 6..0    node ID: the quadrotor's (1..127), the destination of central->node messages and the
                 source of node->central ones. Node 0 is the central computer's own address; only its
                 HEARTBEAT uses it (a quadrotor's heartbeat and the central's must not share an ID:
                 CAN forbids two transmitters of one identifier). DroneCAN reads source node 0 as an
                 anonymous frame of type ``type & 3``: HEARTBEAT's type is a multiple of 4, so that is
                 type 0, which no DroneCAN message has (1 would be the dynamic node ID allocation).

=============  ====  =====  ======================  =====================================================
message        prio  type   direction               payload (8 bytes, little-endian, NED/FRD)
=============  ====  =====  ======================  =====================================================
ARM_MODE          1  20641  central -> node         mode u8 (0 disarmed, 1 armed, 2 offboard), counter u8
ATT_SETPOINT      2  20642  central -> node         roll, pitch, yaw i16 (1e-4 rad, R_NED_FRD, ZYX), thrust
                                                    u12 (0..1 of thrust_max, along -z FRD), counter u4
ATT_TELEM         3  20643  node -> central         as ATT_SETPOINT: measured attitude, applied thrust
RATE_TELEM        3  20644  node -> central         p, q, r i16 (1e-3 rad/s, FRD), health u8, counter u8
HEARTBEAT        16  20640  both, 1 Hz              unique_id u32, uptime_s u24, health u2, mode u3,
                                                    protocol_version u3
=============  ====  =====  ======================  =====================================================
"""

from __future__ import annotations

import enum
import socket
import zlib
from functools import cache
from pathlib import Path

import can

from .errors import OutOfRangeError, UnknownFrameError

__all__ = [
    "DBC_PATH",
    "PROTOCOL_VERSION",
    "CENTRAL_NODE_ID",
    "NODE_ID_MAX",
    "PAYLOAD_LENGTH",
    "NODE_MASK",
    "ID_MASK_29",
    "CONTROL_RATE_HZ",
    "HEARTBEAT_PERIOD_S",
    "TELEMETRY_TIMEOUT_S",
    "HOLD_AFTER_PERIODS",
    "MsgType",
    "Direction",
    "PRIORITY",
    "DIRECTION",
    "COUNTER_MODULUS",
    "Mode",
    "Health",
    "frame_id",
    "split_frame_id",
    "sent_by_central",
    "central_rx_filters",
    "node_rx_filters",
    "sil_unique_id",
    "central_unique_id",
]

DBC_PATH = Path(__file__).with_name("swarmlink.dbc")
PROTOCOL_VERSION = 2  # HEARTBEAT.protocol_version (3 bits); 1 was the layout with types 0x0A01.. and no version
CENTRAL_NODE_ID = 0  # the central computer's address (its HEARTBEAT); never a quadrotor's
NODE_ID_MAX = 127
PAYLOAD_LENGTH = 8  # bytes, every Swarmlink message

NODE_MASK = 0x7F  # bits 6..0 of a frame ID: the node
ID_MASK_29 = 0x1FFFFFFF

# Rates and timeouts (the bridge's, the node emulator's and the CLI's defaults; tests hold them to these)
CONTROL_RATE_HZ = 256.0  # ATT_SETPOINT, ATT_TELEM and RATE_TELEM per node, every 1/256 s
HEARTBEAT_PERIOD_S = 1.0  # every node's and the central's HEARTBEAT
TELEMETRY_TIMEOUT_S = 0.1  # the central marks a node lost after this long without a new ATT_TELEM
HOLD_AFTER_PERIODS = 3  # a node holds level at hover thrust after this many control periods without a setpoint


class MsgType(enum.IntEnum):
    """Swarmlink message types: the 16-bit type field (bits 23..8) of the frame ID, in DroneCAN's vendor range."""

    HEARTBEAT = 20640
    ARM_MODE = 20641
    ATT_SETPOINT = 20642
    ATT_TELEM = 20643
    RATE_TELEM = 20644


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


_FROM_CENTRAL_IDS = frozenset([frame_id(t, 0) for t, d in DIRECTION.items() if d is Direction.CENTRAL_TO_NODE])


def sent_by_central(msg: can.Message) -> bool:
    """True for a frame the central computer sends (ARM_MODE, ATT_SETPOINT, its own HEARTBEAT), judged by
    its ID alone; False for anything else (node frames, error frames, foreign frames)."""
    if msg.is_error_frame or not msg.is_extended_id:
        return False
    aid = msg.arbitration_id
    return (aid & ~NODE_MASK) in _FROM_CENTRAL_IDS or aid == frame_id(MsgType.HEARTBEAT, CENTRAL_NODE_ID)


def _exact(can_id: int) -> dict:
    return {"can_id": can_id, "can_mask": ID_MASK_29, "extended": True}


def central_rx_filters(node_ids: list[int] | tuple[int, ...]) -> list[dict]:
    """python-can filters (``bus.set_filters``) passing exactly what the central computer receives: each
    node's ATT_TELEM, RATE_TELEM and HEARTBEAT (3 per node, exact 29-bit IDs). In the kernel on SocketCAN;
    error frames are not filtered by them (SocketCAN delivers those by their own mask)."""
    types = (MsgType.ATT_TELEM, MsgType.RATE_TELEM, MsgType.HEARTBEAT)
    return [_exact(frame_id(t, int(n))) for n in node_ids for t in types]


def node_rx_filters(node_id: int) -> list[dict]:
    """The filters a quadrotor's node sets: its ARM_MODE and ATT_SETPOINT, and the central's HEARTBEAT."""
    return [
        _exact(frame_id(MsgType.ARM_MODE, node_id)),
        _exact(frame_id(MsgType.ATT_SETPOINT, node_id)),
        _exact(frame_id(MsgType.HEARTBEAT, CENTRAL_NODE_ID)),
    ]


SIL_UNIQUE_ID_BASE = 0x53494C00  # "SIL\0": the emulated nodes' unique IDs are this | node ID


def sil_unique_id(node_id: int) -> int:
    """The unique ID an emulated node reports (0x53494C00 | node ID: distinct per node, "SIL" in a hex dump)."""
    return SIL_UNIQUE_ID_BASE | (int(node_id) & NODE_MASK)


@cache
def central_unique_id() -> int:
    """This computer's 32-bit unique ID for the central HEARTBEAT: CRC-32 of /etc/machine-id (systemd's
    machine ID), else of the host name."""
    try:
        text = Path("/etc/machine-id").read_text().strip()
    except OSError:
        text = ""
    return zlib.crc32((text or socket.gethostname()).encode())
