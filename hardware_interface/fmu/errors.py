"""The FMU link's errors: every message or value the MAVLink side cannot use is an :class:`FmuError` (an
:class:`~ava_drake.errors.AvaError` and a ``ValueError``); the subclass says why. The systems count them by
class name (``hardware_interface.link.RejectCounter``) and never let one escape into the loop."""

from __future__ import annotations

from ava_drake.errors import AvaError

__all__ = [
    "FmuError",
    "UnsupportedFrameError",
    "NonFiniteFieldError",
    "BadQuaternionError",
    "EstimatorFailedError",
    "BadPilotInputError",
    "LinkClosedError",
]


class FmuError(AvaError, ValueError):
    """A MAVLink message or value the FMU link cannot use; the subclass says why."""


class UnsupportedFrameError(FmuError):
    """An ``ODOMETRY`` ``frame_id`` / ``child_frame_id`` this link does not convert (only NED earth-fixed pose
    frames, and body-FRD or NED-world velocity frames, are understood)."""


class NonFiniteFieldError(FmuError):
    """A field the state needs is NaN or infinite (MAVLink's "unknown")."""


class BadQuaternionError(FmuError):
    """A quaternion whose norm is not 1 (to 1e-3): zero, NaN-free garbage, or a corrupted frame."""


class EstimatorFailedError(FmuError):
    """``ODOMETRY.quality == -1``: the FMU says its estimate has failed."""


class BadPilotInputError(FmuError):
    """A pilot message that cannot be read as sticks: a channel missing, unused (UINT16_MAX / INT16_MAX) or
    outside its valid range."""


class LinkClosedError(FmuError):
    """The connection ended (end of file, or EIO once the other end of a pty or a USB serial port is gone)."""
