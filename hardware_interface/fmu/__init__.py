"""The central FMU's link over MAVLink (pymavlink, ``common`` dialect, v2): the payload state in, the pilot's
sticks in, and, for the SIL, the simulated state out through a pty (DESIGN.md §9).

- ``frames``: the one NED/FRD → ENU/FLU conversion and the FMU-to-COM lever arm (pure functions);
- ``connection``: transports (serial device, fd, pymavlink connection strings), the resynchronising
  ``MavlinkFramer`` and ``MavlinkLink`` (reader thread or non-blocking ``poll``, inboxes, counters);
- ``source``: ``FmuEstimator`` (ordering by the FMU's timestamps, staleness) and ``FmuStateSource`` (Drake);
- ``pilot``: ``PilotReferenceSource`` (``MANUAL_CONTROL`` / ``RC_CHANNELS`` → a ``reference``, Drake);
- ``encoder``: ``FmuEncoder`` (a payload state → ``ODOMETRY``, ``ATTITUDE_QUATERNION``, ``LOCAL_POSITION_NED``);
- ``pty``: ``open_pty`` and ``open_fmu_pty_link`` (the serial port's stand-in);
- ``errors``: ``FmuError`` and its subclasses (counted by the systems, never raised into the loop).
"""

from .connection import Inbox, MavlinkFramer, MavlinkLink, open_transport
from .encoder import FmuEncoder, encode_state
from .errors import (
    BadPilotInputError,
    BadQuaternionError,
    EstimatorFailedError,
    FmuError,
    LinkClosedError,
    NonFiniteFieldError,
    UnsupportedFrameError,
)
from .frames import FmuSample, com_to_fmu, fmu_to_com, lever_arm, odometry_to_enu
from .pilot import PilotReferenceSource, Sticks
from .pty import FmuPtyLink, PtyPair, open_fmu_pty_link, open_pty
from .source import NO_ESTIMATE_STATE, FmuEstimator, FmuStateSource

__all__ = [
    "BadPilotInputError",
    "BadQuaternionError",
    "EstimatorFailedError",
    "FmuEncoder",
    "FmuError",
    "FmuEstimator",
    "FmuPtyLink",
    "FmuSample",
    "FmuStateSource",
    "Inbox",
    "LinkClosedError",
    "MavlinkFramer",
    "MavlinkLink",
    "NO_ESTIMATE_STATE",
    "NonFiniteFieldError",
    "PilotReferenceSource",
    "PtyPair",
    "Sticks",
    "UnsupportedFrameError",
    "com_to_fmu",
    "encode_state",
    "fmu_to_com",
    "lever_arm",
    "odometry_to_enu",
    "open_fmu_pty_link",
    "open_pty",
    "open_transport",
]
