"""The Swarmlink codec's errors: everything :mod:`.codec` (and :mod:`.ids`, :mod:`.link`) raises about a
frame or a value is a :class:`ProtocolError` (an :class:`~ava_drake.errors.AvaError` and a ``ValueError``).

Their own module, below the IDs, the codec and the counters, which all raise them.
"""

from __future__ import annotations

from ava_drake.errors import AvaError

__all__ = [
    "ProtocolError",
    "UnknownFrameError",
    "ForeignNodeError",
    "BadLengthError",
    "OutOfRangeError",
    "WrongDirectionError",
]


class ProtocolError(AvaError, ValueError):
    """A frame or a value that Swarmlink cannot carry; the subclass says why."""


class UnknownFrameError(ProtocolError):
    """Not a Swarmlink message: a standard 11-bit, remote or error frame, or an unknown type/priority."""


class ForeignNodeError(ProtocolError):
    """The node ID is not one of the assembly's quadrotors."""


class BadLengthError(ProtocolError):
    """The frame's DLC (or data length) is not 8."""


class OutOfRangeError(ProtocolError):
    """A value is NaN, infinite or outside the DBC's range (on encode, or after decoding)."""


class WrongDirectionError(ProtocolError):
    """A frame travelling the wrong way for this codec's role (e.g. telemetry arriving at a node)."""
