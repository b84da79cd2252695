"""Swarmlink link state, for the bridge and the node emulator: rolling counters per sender
(:class:`CounterTracker`), rejected frames by reason (:class:`RejectCounter`), the bus's error frames
(:class:`BusErrorCounter`), each node's identity from its heartbeat (:class:`NodeIdentity`) and the age
of a frame from its receive timestamp (:func:`receive_age`)."""

from __future__ import annotations

import math
import operator
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass

import can

from .errors import OutOfRangeError

__all__ = [
    "CounterTracker",
    "RejectCounter",
    "BusErrorCounter",
    "ErrorFrame",
    "decode_error_frame",
    "NodeIdentity",
    "receive_age",
    "MAX_CLOCK_OFFSET_S",
]


class CounterTracker:
    """Rolling-counter check per key (e.g. (node, message)) for a counter modulo ``modulus``.

    CAN delivers one sender's frames in the order they were sent (a node queues its frames and arbitration
    never reorders one transmitter's), so a frame whose counter **differs** from the last accepted one is
    new, whatever the difference: frames lost in between do not matter (``DESIGN.md`` §7). A frame whose
    counter **equals** the last accepted one is a repeat (a duplicated frame, or a sender whose counter
    is stuck: re-sending an old buffer) and is refused and counted in :attr:`repeated`.

    The price of a counter of m values: after an outage of exactly ``k m - 1`` frames (15, 31, ... for
    a 4-bit counter) the next frame carries the last accepted counter again, so it is taken for a repeat
    and the frame after it is the first accepted, one period later. Accepting a repeated counter after a
    long enough gap instead would let a stuck sender through once every m periods (its link would never
    time out); refusing it keeps a stuck sender lost.

    :attr:`stale` is always 0 (no counter is "older" when frames are never reordered); it is kept because
    the bridge reports it. Call :meth:`reset` when a node restarts (its HEARTBEAT uptime went backwards).
    """

    def __init__(self, modulus: int):
        if isinstance(modulus, bool) or not isinstance(modulus, int) or modulus < 2:
            raise ValueError(f"modulus = {modulus!r}: must be an integer >= 2")
        self.modulus = modulus
        self._last: dict[Hashable, int] = {}
        self.accepted = 0
        self.repeated = 0
        self.stale = 0

    def accept(self, key: Hashable, counter: int) -> bool:
        """True if ``counter`` is new for ``key`` (and remember it); False (counted) if it repeats the last."""
        try:
            ok = not isinstance(counter, bool) and 0 <= operator.index(counter) < self.modulus
        except TypeError:
            ok = False
        if not ok:
            raise OutOfRangeError(f"counter = {counter!r} is outside [0, {self.modulus - 1}]")
        counter = operator.index(counter)
        if self._last.get(key) == counter:
            self.repeated += 1
            return False
        self._last[key] = counter
        self.accepted += 1
        return True

    def last(self, key: Hashable) -> int | None:
        """The last accepted counter of ``key`` (None before the first)."""
        return self._last.get(key)

    def reset(self, key: Hashable | None = None) -> None:
        """Forget ``key`` (all keys if None): its next frame is accepted whatever its counter."""
        if key is None:
            self._last.clear()
        else:
            self._last.pop(key, None)


class RejectCounter:
    """Counts rejected frames by reason: the exception's class name (``"BadLengthError"``, ...).

    Meant for :class:`ProtocolError` subclasses; any exception is accepted, so a receive loop can
    count an unexpected one (e.g. ``CanOperationError``) the same way instead of dying.
    """

    def __init__(self) -> None:
        self.by_reason: dict[str, int] = {}
        self.last_error: BaseException | None = None

    def add(self, error: BaseException) -> None:
        """Count ``error`` under its class name."""
        name = type(error).__name__
        self.by_reason[name] = self.by_reason.get(name, 0) + 1
        self.last_error = error

    record = add

    @property
    def total(self) -> int:
        return sum(self.by_reason.values())

    def __repr__(self) -> str:
        return f"RejectCounter(total={self.total}, by_reason={dict(sorted(self.by_reason.items()))})"


# --------------------------------------------------------------------------- error frames (SocketCAN)

# Error classes: the bits of the error frame's ID (linux/can/error.h, as python-can delivers them in
# ``Message.arbitration_id`` with ``is_error_frame`` set). Names are the counters' keys.
ERROR_CLASSES: tuple[tuple[int, str], ...] = (
    (0x001, "tx_timeout"),  # CAN_ERR_TX_TIMEOUT
    (0x002, "lost_arbitration"),  # CAN_ERR_LOSTARB, data[0] = bit
    (0x004, "controller"),  # CAN_ERR_CRTL, data[1] below
    (0x008, "protocol"),  # CAN_ERR_PROT, data[2] type, data[3] location
    (0x010, "transceiver"),  # CAN_ERR_TRX, data[4]
    (0x020, "no_ack"),  # CAN_ERR_ACK
    (0x040, "bus_off"),  # CAN_ERR_BUSOFF
    (0x080, "bus_error"),  # CAN_ERR_BUSERROR
    (0x100, "restarted"),  # CAN_ERR_RESTARTED
    (0x200, "error_counters"),  # CAN_ERR_CNT: data[6] TX, data[7] RX error counter
)
# Controller status, data[1] with CAN_ERR_CRTL (CAN_ERR_CRTL_*)
CONTROLLER_STATUS: tuple[tuple[int, str], ...] = (
    (0x01, "rx_overflow"),
    (0x02, "tx_overflow"),
    (0x04, "rx_warning"),
    (0x08, "tx_warning"),
    (0x10, "rx_passive"),
    (0x20, "tx_passive"),
    (0x40, "back_to_active"),
)
_KNOWN_CLASS_BITS = 0x3FF

# The controller's fault confinement state, worst last (ISO 11898-1: error counters > 96 warning,
# > 127 error passive, TX counter > 255 bus-off).
STATES = ("error-active", "error-warning", "error-passive", "bus-off")


@dataclass(frozen=True)
class ErrorFrame:
    """One decoded error frame: its class names, controller status names, error counters and the state
    it implies (None when it says nothing about the state, e.g. a lost arbitration)."""

    classes: tuple[str, ...]
    controller: tuple[str, ...]
    tx_errors: int | None  # data[6] when CAN_ERR_CNT is set
    rx_errors: int | None  # data[7]
    state: str | None
    unknown_bits: int  # class bits this decoder does not know (0 normally)


def decode_error_frame(msg: can.Message) -> ErrorFrame:
    """Decode a SocketCAN error frame (``msg.is_error_frame``): the class bits of its ID and its data bytes.

    The state: ``bus-off`` with CAN_ERR_BUSOFF; else ``error-passive`` / ``error-warning`` from the controller
    status bits (RX or TX), ``error-active`` with CAN_ERR_CRTL_ACTIVE or CAN_ERR_RESTARTED; else None.
    Missing data bytes read as 0 (an error frame has 8, ``CAN_ERR_DLC``).
    """
    if not msg.is_error_frame:
        raise ValueError(f"frame 0x{msg.arbitration_id:X} is not an error frame")
    cls = int(msg.arbitration_id)
    data = bytes(msg.data) + bytes(8)
    classes = tuple(name for bit, name in ERROR_CLASSES if cls & bit)
    ctrl = tuple(name for bit, name in CONTROLLER_STATUS if cls & 0x004 and data[1] & bit)
    counters = bool(cls & 0x200)
    state: str | None = None
    if cls & 0x040:
        state = "bus-off"
    elif "rx_passive" in ctrl or "tx_passive" in ctrl:
        state = "error-passive"
    elif "rx_warning" in ctrl or "tx_warning" in ctrl:
        state = "error-warning"
    elif "back_to_active" in ctrl or cls & 0x100:
        state = "error-active"
    return ErrorFrame(
        classes=classes,
        controller=ctrl,
        tx_errors=data[6] if counters else None,
        rx_errors=data[7] if counters else None,
        state=state,
        unknown_bits=cls & ~_KNOWN_CLASS_BITS,
    )


class BusErrorCounter:
    """Counts the bus's error frames by class and controller status, and tracks the controller's state.

    :meth:`add` takes any frame with ``is_error_frame`` set (nothing raises): :attr:`frames` counts them,
    :attr:`by_kind` counts each class and status name (``bus_off``, ``rx_passive``, ...), :attr:`state` is
    the latest state an error frame implied (``error-active`` until one says otherwise), :attr:`worst`
    the worst one seen, and :attr:`tx_errors` / :attr:`rx_errors` the latest error counters reported.
    """

    def __init__(self) -> None:
        self.frames = 0
        self.by_kind: dict[str, int] = {}
        self.state = STATES[0]
        self.worst = STATES[0]
        self.tx_errors: int | None = None
        self.rx_errors: int | None = None

    def add(self, msg: can.Message) -> ErrorFrame:
        e = decode_error_frame(msg)
        self.frames += 1
        for name in (*e.classes, *e.controller) + (("unknown_class",) if e.unknown_bits else ()):
            self.by_kind[name] = self.by_kind.get(name, 0) + 1
        if e.state is not None:
            self.state = e.state
            if STATES.index(e.state) > STATES.index(self.worst):
                self.worst = e.state
        if e.tx_errors is not None:
            self.tx_errors, self.rx_errors = e.tx_errors, e.rx_errors
        return e

    def as_dict(self) -> dict:
        return {
            "frames": self.frames,
            "by_kind": dict(sorted(self.by_kind.items())),
            "state": self.state,
            "worst": self.worst,
            "tx_errors": self.tx_errors,
            "rx_errors": self.rx_errors,
        }


# --------------------------------------------------------------------------- node identity (HEARTBEAT)


class NodeIdentity:
    """Each node's unique ID and protocol version as its HEARTBEAT reports them.

    :meth:`observe` returns ``"new"`` (the first heartbeat of the node), ``"same"``, or ``"changed"``: another
    unique ID answers as this node ID — a swapped board, or two boards configured with one node ID
    (counted in :attr:`changes`; the caller should treat it as a restart). A protocol version other than
    ``expected_version`` is counted in :attr:`version_mismatches` (every heartbeat that carries it).
    """

    def __init__(self, expected_version: int):
        self.expected_version = expected_version
        self.unique_id: dict[int, int] = {}
        self.version: dict[int, int] = {}
        self.changes = 0
        self.version_mismatches = 0

    def observe(self, node_id: int, unique_id: int, version: int) -> str:
        if version != self.expected_version:
            self.version_mismatches += 1
        self.version[node_id] = version
        last = self.unique_id.get(node_id)
        self.unique_id[node_id] = unique_id
        if last is None:
            return "new"
        if last == unique_id:
            return "same"
        self.changes += 1
        return "changed"

    def as_dict(self) -> dict:
        return {
            "unique_ids": {n: f"0x{u:08X}" for n, u in sorted(self.unique_id.items())},
            "versions": dict(sorted(self.version.items())),
            "identity_changes": self.changes,
            "version_mismatches": self.version_mismatches,
        }


# --------------------------------------------------------------------------- receive timestamps

MAX_CLOCK_OFFSET_S = 86_400.0  # a receive timestamp further than this from the wall clock is not on it


def receive_age(timestamp: float, now: Callable[[], float] = time.time) -> float:
    """Seconds since a frame was received, from its receive timestamp (``msg.timestamp``).

    python-can stamps received frames with the wall clock (``time.time()``: SocketCAN's kernel timestamp,
    the virtual bus's send time). A frame that never went through a bus (python-can's default timestamp
    0.0, e.g. one a test builds) or whose timestamp is not on the wall clock (some interfaces count from
    their own power-up; anything more than :data:`MAX_CLOCK_OFFSET_S` away) has age 0: received now. A
    timestamp slightly in the future (clock steps) also gives 0.
    """
    if not (isinstance(timestamp, (int, float)) and math.isfinite(timestamp) and timestamp > 0):
        return 0.0
    age = now() - float(timestamp)
    if not abs(age) <= MAX_CLOCK_OFFSET_S:
        return 0.0
    return max(0.0, age)
