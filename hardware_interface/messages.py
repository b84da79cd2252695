"""The decoded Swarmlink messages: one frozen dataclass per message type, in ENU world / FLU body.

:meth:`.codec.Codec.decode` returns one of them (:data:`Decoded`); the arrays they hold are read-only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .ids import Health, Mode, MsgType

__all__ = ["Setpoint", "ArmMode", "AttTelem", "RateTelem", "Heartbeat", "Decoded"]


@dataclass(frozen=True, eq=False)
class Setpoint:
    """ATT_SETPOINT: the attitude and thrust the central asks node ``node_id`` for."""

    msg_type: ClassVar[MsgType] = MsgType.ATT_SETPOINT
    node_id: int
    R_WB_d: np.ndarray  # 3x3, desired attitude: body FLU in world ENU (read-only)
    thrust: float  # N, along +z FLU (0..thrust_max)
    counter: int  # 0..15


@dataclass(frozen=True, eq=False)
class ArmMode:
    """ARM_MODE: the mode the central asks node ``node_id`` for."""

    msg_type: ClassVar[MsgType] = MsgType.ARM_MODE
    node_id: int
    mode: Mode  # DISARMED, ARMED or OFFBOARD
    counter: int  # 0..255


@dataclass(frozen=True, eq=False)
class AttTelem:
    """ATT_TELEM: node ``node_id``'s measured attitude and applied thrust."""

    msg_type: ClassVar[MsgType] = MsgType.ATT_TELEM
    node_id: int
    R_WB: np.ndarray  # 3x3, body FLU in world ENU (read-only)
    thrust: float  # N, along +z FLU (0..thrust_max)
    counter: int  # 0..15


@dataclass(frozen=True, eq=False)
class RateTelem:
    """RATE_TELEM: node ``node_id``'s measured body rates."""

    msg_type: ClassVar[MsgType] = MsgType.RATE_TELEM
    node_id: int
    w_B: np.ndarray  # rad/s, angular velocity in body FLU (read-only, shape (3,))
    health: Health
    counter: int  # 0..255


@dataclass(frozen=True, eq=False)
class Heartbeat:
    """HEARTBEAT: 1 Hz status of node ``node_id`` (``CENTRAL_NODE_ID`` = 0: the central computer's)."""

    msg_type: ClassVar[MsgType] = MsgType.HEARTBEAT
    node_id: int
    uptime_s: int  # s since the sender booted (0..2**24 - 1)
    health: Health
    mode: Mode
    unique_id: int  # the sender's 32-bit unique ID (0..2**32 - 1)
    protocol_version: int  # the Swarmlink version it speaks (ids.PROTOCOL_VERSION is this one's), 0..7


Decoded = Setpoint | ArmMode | AttTelem | RateTelem | Heartbeat
