"""The SIL's FMU: the simulated payload state written as real MAVLink v2 (:class:`FmuEncoder`), so a SIL runs
the hardware path plant → MAVLink → pty → :class:`~.source.FmuStateSource`.

What it writes is what a PX4 FMU at ``fmu_position_P`` would send (the inverse of the source's conversion,
through the same functions of :mod:`.frames`):

- ``ODOMETRY``: ``time_usec``, ``frame_id = MAV_FRAME_LOCAL_NED``, ``child_frame_id = MAV_FRAME_BODY_FRD``
  (velocity in the body, as PX4 before v1.14) or ``MAV_FRAME_LOCAL_NED`` (``velocity_frame="ned"``, as PX4
  v1.14+), covariances unknown (first element NaN), ``estimator_type = MAV_ESTIMATOR_TYPE_AUTOPILOT``,
  ``quality = 100``;
- ``ATTITUDE_QUATERNION`` (``repr_offset_q`` all zero: "not supported") and ``LOCAL_POSITION_NED``, with
  ``time_boot_ms``.

Timestamps are the diagram's time plus ``boot_time`` (s): ``time_usec = round((t + boot_time)·1e6)``,
``time_boot_ms = round((t + boot_time)·1e3)`` — so periods under 1 ms repeat ``time_boot_ms`` (the source drops
such repeats as duplicates). Writing never blocks: a full link drops whole frames (``link.stats()["tx_dropped"]``).
A non-finite input state is skipped and counted, never sent.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from pydrake.systems.framework import LeafSystem
from pymavlink.dialects.v20 import common as mavlink2

from ava_drake.errors import AvaInputError
from ava_drake.params import Assembly
from ava_drake.rotations import quat_to_rotmat
from ava_drake.state import PAYLOAD_STATE_SIZE

from .connection import MavlinkLink
from .frames import com_to_fmu, enu_to_ned, flu_to_frd, lever_arm, quat_enu_flu_to_ned_frd

__all__ = ["FmuEncoder", "encode_state"]

_NAN_COV = [math.nan] + [0.0] * 20
MESSAGES = ("odometry", "attitude_quaternion", "local_position_ned")


def encode_state(
    mav: Any,  # a pymavlink MAVLink instance: its *_encode methods build the messages
    x: np.ndarray,
    r_FC_P: np.ndarray,
    t: float,
    messages: Sequence[str] = ("odometry",),
    velocity_frame: str = "body",
) -> list:
    """The MAVLink messages (pymavlink objects, not yet packed) an FMU at the lever arm's far end sends for the
    ``payload_state`` ``x`` (13, the AVA's COM) at FMU time ``t`` (s)."""
    p_WF, v_WF = com_to_fmu(x, r_FC_P)
    q_NF = quat_enu_flu_to_ned_frd(x[3:7])
    p_N, v_N = enu_to_ned(p_WF), enu_to_ned(v_WF)
    w_F = flu_to_frd(x[10:13])
    t_us, t_ms = round(t * 1e6), round(t * 1e3) & 0xFFFFFFFF
    out = []
    if "odometry" in messages:
        if velocity_frame == "body":
            child, v = mavlink2.MAV_FRAME_BODY_FRD, quat_to_rotmat(q_NF).T @ v_N
        else:
            child, v = mavlink2.MAV_FRAME_LOCAL_NED, v_N
        out.append(
            mav.odometry_encode(
                t_us,
                mavlink2.MAV_FRAME_LOCAL_NED,
                child,
                *p_N,
                list(q_NF),
                *v,
                *w_F,
                _NAN_COV,
                _NAN_COV,
                reset_counter=0,
                estimator_type=mavlink2.MAV_ESTIMATOR_TYPE_AUTOPILOT,
                quality=100,
            )  # fmt: skip
        )
    if "attitude_quaternion" in messages:
        out.append(mav.attitude_quaternion_encode(t_ms, *q_NF, *w_F, [0.0, 0.0, 0.0, 0.0]))
    if "local_position_ned" in messages:
        out.append(mav.local_position_ned_encode(t_ms, *p_N, *v_N))
    return out


class FmuEncoder(LeafSystem):
    """The simulated payload state as an FMU's MAVLink v2 stream, written into a :class:`~.connection.MavlinkLink`.

    .. pydrake_system::

        name: FmuEncoder
        input_ports:
        - payload_state

    Every ``period`` (s; a publish event, also at t = 0) it reads the state, moves it from the AVA's COM to
    the FMU (``fmu_position_P``, m, in F2), converts it to NED/FRD and sends ``messages`` (module docstring).

    Constructor: ``link`` (the FMU's end; the caller closes it), ``assembly`` (``h_c``), ``fmu_position_P``
    (m, F2), ``period`` (s, default 1/250), ``messages`` (any of ``"odometry"``, ``"attitude_quaternion"``,
    ``"local_position_ned"``; default ODOMETRY only), ``velocity_frame`` (``"body"`` or ``"ned"``),
    ``boot_time`` (s added to the diagram's time in the timestamps).

    Input ports:
      - ``payload_state`` (13): the simulated AVA COM state (``ava_drake.state``: m, quaternion, m/s, rad/s;
        ENU/FLU), required.

    Output ports: none. Statistics: :meth:`stats` (messages sent by type, states skipped as non-finite).
    """

    def __init__(
        self,
        link: MavlinkLink,
        assembly: Assembly,
        fmu_position_P: Sequence[float],
        *,
        period: float = 1.0 / 250.0,
        messages: Sequence[str] = ("odometry",),
        velocity_frame: str = "body",
        boot_time: float = 0.0,
    ):
        super().__init__()
        if not (period > 0 and math.isfinite(period)):
            raise AvaInputError(f"period = {period!r}: must be a finite number of seconds > 0")
        messages = tuple(messages)
        if not messages or any(m not in MESSAGES for m in messages):
            raise AvaInputError(f"messages = {messages!r}: choose from {MESSAGES}")
        if velocity_frame not in ("body", "ned"):
            raise AvaInputError(f"velocity_frame = {velocity_frame!r}: must be 'body' or 'ned'")
        if not (boot_time >= 0 and math.isfinite(boot_time)):
            raise AvaInputError(f"boot_time = {boot_time!r}: must be finite and >= 0")
        self.link = link
        self.r_FC_P = lever_arm(assembly.h_c, fmu_position_P)
        self.messages = messages
        self.velocity_frame = velocity_frame
        self.boot_time = float(boot_time)
        self.period = float(period)
        self.sent: dict[str, int] = {}
        self.skipped_nonfinite = 0
        self.send_failed = 0
        self.silent = False  # True: write nothing (an FMU that went quiet: the central's FMU-loss failsafe test)
        self.silenced = 0  # publish events skipped while silent
        self._in = self.DeclareVectorInputPort("payload_state", PAYLOAD_STATE_SIZE)
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)

    def _publish(self, context) -> None:
        if self.silent:
            self.silenced += 1
            return
        x = np.asarray(self._in.Eval(context), dtype=float)
        if not np.all(np.isfinite(x)) or np.linalg.norm(x[3:7]) < 1e-6:
            self.skipped_nonfinite += 1
            return
        msgs = encode_state(
            self.link.mav, x, self.r_FC_P, context.get_time() + self.boot_time, self.messages, self.velocity_frame
        )
        for m in msgs:
            if self.link.send(m):
                self.sent[m.get_type()] = self.sent.get(m.get_type(), 0) + 1
            else:
                self.send_failed += 1

    def stats(self) -> dict:
        return {
            "sent": dict(self.sent),
            "skipped_nonfinite": self.skipped_nonfinite,
            "send_failed": self.send_failed,
            "silenced": self.silenced,
        }
