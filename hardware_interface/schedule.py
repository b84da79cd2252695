"""Swarmlink's traffic on the bus: which messages go out when (from the DBC), and the bus load they make.

Which messages go out every control period, which once a second and which only on change comes from
the DBC (attributes ``SwarmlinkSchedule``, ``SwarmlinkDirection``, ``GenMsgCycleTime``): per node and
period ATT_SETPOINT (down), ATT_TELEM and RATE_TELEM (up) = 3 frames; HEARTBEAT at 1 Hz from every
node plus one from the central computer (node 0); ARM_MODE only on change (not in the steady load).

Frame timing (bits, seconds, load of equal frames) is generic CAN and lives in :mod:`.can_timing`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cantools

from ava_drake.errors import AvaInputError

from .can_timing import DEFAULT_BITRATE, DEFAULT_LIMIT, frame_time, largest_n, positive_rate
from .ids import DBC_PATH

__all__ = ["ScheduledMessage", "swarmlink_messages", "swarmlink_load", "swarmlink_max_nodes"]


@dataclass(frozen=True)
class ScheduledMessage:
    """One DBC message and when it is sent."""

    name: str
    length: int  # bytes
    extended: bool
    schedule: str  # "ControlPeriod" (every control period, per node), "Heartbeat" (cycle_time_ms) or "Event"
    direction: str  # "CentralToNode", "NodeToCentral" or "Both"
    cycle_time_ms: int | None  # GenMsgCycleTime, for "Heartbeat"

    def frames_per_s(self, n: int, rate_hz: float) -> float:
        """Frames per second of this message on a bus of ``n`` nodes at ``rate_hz``."""
        if self.schedule == "ControlPeriod":
            return n * rate_hz
        if self.schedule == "Heartbeat":
            senders = {"Both": n + 1, "NodeToCentral": n}.get(self.direction, 1)  # "Both": + the central's
            return senders * 1000.0 / float(self.cycle_time_ms or 1000)
        return 0.0  # on change only


def _attr(db_msg: Any, defs: dict, name: str) -> Any:
    attr = db_msg.dbc.attributes.get(name) if db_msg.dbc is not None else None
    d = defs.get(name)
    value = attr.value if attr is not None else (d.default_value if d is not None else None)
    if d is not None and d.type_name == "ENUM" and isinstance(value, int):
        value = d.choices[value]
    return value


def swarmlink_messages(dbc_path: str | Path = DBC_PATH) -> tuple[ScheduledMessage, ...]:
    """The template messages of the Swarmlink DBC and their schedule attributes."""
    db = cantools.database.load_file(str(dbc_path))
    defs = db.dbc.attribute_definitions if db.dbc is not None else {}
    out = []
    for m in db.messages:
        out.append(
            ScheduledMessage(
                name=m.name,
                length=m.length,
                extended=m.is_extended_frame,
                schedule=str(_attr(m, defs, "SwarmlinkSchedule") or "Event"),
                direction=str(_attr(m, defs, "SwarmlinkDirection") or "Both"),
                cycle_time_ms=m.cycle_time,
            )
        )
    return tuple(out)


def swarmlink_load(
    n: int,
    rate_hz: float,
    bitrate: float = DEFAULT_BITRATE,
    *,
    fd: bool = False,
    data_bitrate: float | None = None,
    worst_case_stuffing: bool = True,
    messages: tuple[ScheduledMessage, ...] | None = None,
) -> float:
    """Bus load (fraction) of ``n`` nodes at control rate ``rate_hz`` with the DBC's messages and schedules."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise AvaInputError(f"n = {n!r}: must be an integer >= 0")
    rate_hz = positive_rate("rate", rate_hz)
    msgs = swarmlink_messages() if messages is None else messages
    return sum(
        m.frames_per_s(n, rate_hz)
        * frame_time(
            m.length, m.extended, bitrate, fd=fd, data_bitrate=data_bitrate, worst_case_stuffing=worst_case_stuffing
        )
        for m in msgs
    )


def swarmlink_max_nodes(rate_hz: float, limit: float = DEFAULT_LIMIT, **kwargs: Any) -> int:
    """Largest n with ``swarmlink_load(n, rate_hz, **kwargs) <= limit`` (not capped at 127)."""
    msgs = kwargs.pop("messages", None) or swarmlink_messages()
    return largest_n(lambda n: swarmlink_load(n, rate_hz, messages=msgs, **kwargs), limit)
