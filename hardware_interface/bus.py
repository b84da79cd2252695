"""Opening the bus (python-can's own configuration), a simulation clock, a fault-injecting bus, a traffic log.

:func:`open_bus` follows python-can's conventions: ``interface``, ``channel`` and
``bitrate`` come from the arguments, else from python-can's configuration (the
``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_BITRATE`` environment variables or a
``can.ini`` / ``~/.canrc`` file), else the in-process ``virtual`` interface.

:class:`FaultyBus` wraps any ``can.BusABC`` and drops, delays, duplicates or reorders
frames, and cuts the link in time windows (all seeded, and timed by the *simulation*
clock so a test can assert when a fault happened). It is itself a ``BusABC``, so the CAN
bridge and a ``can.Notifier`` use it as they would the real bus.

:class:`CanLog` writes every frame on a channel, both ways, with python-can's own ``Logger``
(``.asc``, ``.blf`` or candump's ``.log``, chosen by the suffix), from a bus handle of its own: what
a bus tap (candump) sees. ``ava can sil --can-log`` uses it; so can the hardware loop.
"""

from __future__ import annotations

import heapq
import itertools
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from ava_drake.errors import AvaInputError

from .ids import MsgType, frame_id, split_frame_id

DEFAULT_CHANNEL = "ava-swarmlink"


def open_bus(interface: str | None = None, channel: str | None = None, bitrate: int | None = None, **kwargs: Any):
    """A python-can bus from the arguments, python-can's configuration, or ``virtual``."""
    given = {k: v for k, v in {"interface": interface, "channel": channel, "bitrate": bitrate}.items() if v}
    try:
        cfg = can.util.load_config(config=given)
    except (can.CanInterfaceNotImplementedError, ValueError) as e:
        raise AvaInputError(f"CAN configuration: {e}") from None
    if not cfg.get("interface"):
        cfg = {"interface": "virtual", "channel": cfg.get("channel") or DEFAULT_CHANNEL}
    if cfg["interface"] == "udp_multicast":
        raise AvaInputError("CAN interface 'udp_multicast' leaves this machine; use 'virtual' for tests and SIL")
    try:
        return can.Bus(**{**cfg, **kwargs})
    except (can.CanError, OSError, ImportError, ValueError) as e:
        raise AvaInputError(
            f"cannot open CAN bus {cfg.get('interface')}:{cfg.get('channel')}: {e} "
            "(set interface/channel/bitrate, or CAN_INTERFACE / CAN_CHANNEL, or use 'virtual')"
        ) from None


class SimClock:
    """The simulation time (s), written by the systems at their events, read by the fault injector."""

    def __init__(self) -> None:
        self.t = 0.0


@dataclass
class FaultSpec:
    """What the fault injector does (probabilities per frame, times in simulation seconds)."""

    drop: float = 0.0  # probability a frame is lost
    duplicate: float = 0.0  # probability a frame is sent twice
    reorder: float = 0.0  # probability a frame is held back behind the next one
    delay: float = 0.0  # s, every frame's delivery delay (simulation time)
    outages: list[tuple[float, float, tuple[int, ...] | None]] = field(default_factory=list)
    # (t_start, t_end, node IDs or None for all): frames of those nodes are lost inside the window
    directions: str = "both"  # "send", "recv" or "both": where the faults act
    seed: int = 0

    def validate(self) -> FaultSpec:
        for name in ("drop", "duplicate", "reorder"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise AvaInputError(f"fault '{name}' = {v}: a probability must be in [0, 1]")
        if self.delay < 0:
            raise AvaInputError(f"fault 'delay' = {self.delay}: must be >= 0 s")
        if self.directions not in ("send", "recv", "both"):
            raise AvaInputError(f"fault 'directions' = {self.directions!r}: choose send, recv or both")
        for w in self.outages:
            if len(w) != 3 or w[1] < w[0]:
                raise AvaInputError(
                    f"fault outage {w!r}: give (t_start, t_end, node IDs or None) with t_end >= t_start"
                )
        return self


class FaultyBus(can.BusABC):
    """A bus wrapper that injects :class:`FaultSpec` faults on send and/or receive; counts what it did."""

    def __init__(self, bus: can.BusABC, spec: FaultSpec, clock: SimClock | None = None):
        self._bus = bus
        self.spec = spec.validate()
        self.clock = clock or SimClock()
        self._rng = np.random.default_rng(spec.seed)
        self._lock = threading.Lock()
        self._held: list[tuple[float, int, can.Message]] = []  # delayed frames (release time, seq, frame)
        self._seq = itertools.count()
        self._reorder_slot: can.Message | None = None
        self._pending: list[can.Message] = []  # received frames still to hand out (duplicates, releases)
        self.counts = {"dropped": 0, "duplicated": 0, "reordered": 0, "delayed": 0, "outage": 0}
        self._wrapping = False  # (BusABC.__init__ clears the filters: not the wrapped bus's)
        super().__init__(channel=getattr(bus, "channel_info", "faulty"))
        self._wrapping = True
        self.channel_info = f"faulty({getattr(bus, 'channel_info', '?')})"

    # ------------------------------------------------------------------ the fault decisions

    def _in_outage(self, msg: can.Message) -> bool:
        t = self.clock.t
        node = split_frame_id(msg.arbitration_id)[2] if msg.is_extended_id else None
        return any(a <= t < b and (nodes is None or node in nodes) for a, b, nodes in self.spec.outages)

    def _faulted(self, msg: can.Message) -> list[can.Message]:
        """The frames to deliver now for ``msg`` (0, 1 or 2 of them; held ones come later)."""
        with self._lock:
            if self._in_outage(msg):
                self.counts["outage"] += 1
                return []
            if self._rng.random() < self.spec.drop:
                self.counts["dropped"] += 1
                return []
            out = [msg]
            if self._rng.random() < self.spec.duplicate:
                self.counts["duplicated"] += 1
                out.append(msg)
            if self._reorder_slot is not None:
                out.append(self._reorder_slot)  # the held one goes after this one
                self._reorder_slot = None
            elif self._rng.random() < self.spec.reorder:
                self.counts["reordered"] += 1
                self._reorder_slot = out.pop(0)
            if self.spec.delay > 0:
                for m in out:
                    heapq.heappush(self._held, (self.clock.t + self.spec.delay, next(self._seq), m))
                self.counts["delayed"] += len(out)
                out = []
            return out

    def _release(self) -> list[can.Message]:
        with self._lock:
            out = []
            while self._held and self._held[0][0] <= self.clock.t:
                out.append(heapq.heappop(self._held)[2])
            return out

    # ------------------------------------------------------------------ BusABC

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        frames = self._faulted(msg) if self.spec.directions in ("send", "both") else [msg]
        for m in self._release() + frames if self.spec.directions in ("send", "both") else frames:
            self._bus.send(m, timeout)

    def _apply_filters(self, filters) -> None:
        """``set_filters`` goes to the wrapped bus (in the kernel on SocketCAN, which lets error frames through
        by their own mask); what that bus returns is filtered already."""
        if self._wrapping:
            self._bus.set_filters(filters)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.spec.directions in ("recv", "both"):
            with self._lock:
                if self._pending:
                    return self._pending.pop(0), True
            msg = self._bus.recv(timeout)
            frames = self._release() + (self._faulted(msg) if msg is not None else [])
            if not frames:
                return None, True
            with self._lock:
                self._pending.extend(frames[1:])
            return frames[0], True
        return self._bus.recv(timeout), True

    def shutdown(self) -> None:
        super().shutdown()
        self._bus.shutdown()


# --------------------------------------------------------------------------- several emulated nodes, one handle


class NodeBusHub:
    """One handle on a bus shared by the emulated nodes of one process (the CAN SIL), with a bus view per node.

    On the aircraft each node's CAN controller passes only its own frames (``ids.node_rx_filters``: its
    ATT_SETPOINT and ARM_MODE, the central's HEARTBEAT). python-can's ``virtual`` interface copies every frame to
    every handle on the channel (``copy.deepcopy``, about a quarter of the SIL's time with a handle per node) and
    filters only after; the hub holds one handle, drains it, and routes each frame to the view of the node whose
    filter passes it, as the controllers would. A frame no node-specific filter claims (the central's HEARTBEAT,
    anything unknown or malformed) goes to every view, so a node still counts and rejects what reaches it.
    What the views send goes out on the one handle. The hub shuts its handle down when the last view is shut
    (``shutdown`` is safe to call twice).
    """

    def __init__(self, bus: can.BusABC, node_ids: list[int] | tuple[int, ...]):
        self.bus = bus
        self._queues: dict[int, deque[can.Message]] = {int(n): deque() for n in node_ids}
        self._route = {frame_id(t, int(n)): int(n) for n in node_ids for t in (MsgType.ATT_SETPOINT, MsgType.ARM_MODE)}
        self._open = set(self._queues)
        self._lock = threading.Lock()
        self.routed = 0  # frames delivered to one view
        self.broadcast = 0  # frames delivered to every view (the central's HEARTBEAT among them)

    def view(self, node_id: int) -> NodeBusView:
        """The bus of node ``node_id`` (one of the hub's)."""
        if int(node_id) not in self._queues:
            raise AvaInputError(f"NodeBusHub: node {node_id} is not one of {sorted(self._queues)}")
        return NodeBusView(self, int(node_id))

    def _deliver(self, msg: can.Message) -> None:
        node = self._route.get(msg.arbitration_id) if msg.is_extended_id else None
        if node is not None:
            self._queues[node].append(msg)
            self.routed += 1
        else:
            for q in self._queues.values():
                q.append(msg)
            self.broadcast += 1

    def _pop(self, node_id: int, timeout: float | None) -> can.Message | None:
        """The node's next frame: what is queued, else what waits on the handle (waiting up to ``timeout`` s for
        one frame, as python-can's ``recv`` does, when ``timeout`` is not 0)."""
        with self._lock:
            q = self._queues[node_id]
            if not q:
                msg = self.bus.recv(timeout=0.0)
                while msg is not None:
                    self._deliver(msg)
                    msg = self.bus.recv(timeout=0.0)
            if not q and timeout != 0.0:
                msg = self.bus.recv(timeout=timeout)
                if msg is not None:
                    self._deliver(msg)
            return q.popleft() if q else None

    def _close(self, node_id: int) -> None:
        with self._lock:
            self._open.discard(node_id)
            last = not self._open
        if last:
            self.bus.shutdown()


class NodeBusView(can.BusABC):
    """One node's bus on a :class:`NodeBusHub`: receives what that node's filters pass, sends on the hub's handle."""

    def __init__(self, hub: NodeBusHub, node_id: int):
        self._hub = hub
        self.node_id = node_id
        super().__init__(channel=f"{getattr(hub.bus, 'channel_info', 'bus')}/node{node_id}")
        self.channel_info = f"node {node_id} on {getattr(hub.bus, 'channel_info', 'bus')}"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._hub.bus.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self._hub._pop(self.node_id, timeout), False  # (python-can applies this view's own filters, if any)

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self._hub._close(self.node_id)


# --------------------------------------------------------------------------- the traffic log

CAN_LOG_SUFFIXES = (".asc", ".blf", ".log")  # Vector ASC, Vector BLF, candump -l (python-can's Logger by suffix)


def check_can_log_path(path: str | Path) -> Path:
    """``path`` as a Path if python-can's Logger writes a format CAN tools read from its suffix, else
    :class:`~ava_drake.errors.AvaInputError` naming the suffix."""
    p = Path(path)
    if p.suffix.lower() not in CAN_LOG_SUFFIXES:
        raise AvaInputError(
            f"CAN log '{p}': the suffix '{p.suffix}' is none of {', '.join(CAN_LOG_SUFFIXES)} "
            "(Vector ASC, Vector BLF, candump's log format: python-can's Logger picks the format by suffix)"
        )
    return p


class _LogListener(can.Listener):
    def __init__(self, log: CanLog):
        self.log = log

    def on_message_received(self, msg: can.Message) -> None:
        self.log._write(msg)

    def on_error(self, exc: Exception) -> None:  # the Notifier calls this instead of dying
        self.log.errors.append(exc)


class CanLog:
    """Every frame on ``interface``/``channel``, both ways, into ``path`` with python-can's ``Logger``.

    It opens its own bus handle on the channel and logs what arrives there: on SocketCAN the kernel loops
    this computer's own frames back to every other socket on the interface, flagged as sent (``is_rx``
    False: ``Tx`` in ASC, ``T`` in candump's format), and python-can's ``virtual`` bus hands every frame
    to every other handle on the channel. There ``direction`` (a function: True for a frame this computer
    sent, e.g. :func:`~.ids.sent_by_central`) marks the direction, since the virtual bus calls every frame
    received. Frames a fault injector drops before the wire are not on it, so not in the log.

    Use as a context manager or call :meth:`close` (idempotent): it stops the Notifier, writes what is
    still queued, and closes the file. :attr:`frames` counts the frames written, :attr:`sent` those marked
    sent, :attr:`errors` any the writer raised (none, normally).
    """

    def __init__(
        self,
        path: str | Path,
        interface: str = "virtual",
        channel: str | None = None,
        *,
        direction: Callable[[can.Message], bool] | None = None,
        **bus_kwargs: Any,
    ):
        self.path = check_can_log_path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.direction = direction
        self.frames = 0
        self.sent = 0
        self.errors: list[Exception] = []
        self._lock = threading.Lock()
        kwargs = {"receive_own_messages": False, **bus_kwargs}
        try:
            self.bus = can.Bus(interface=interface, channel=channel, **kwargs)
        except (can.CanError, OSError, ImportError, ValueError) as e:
            raise AvaInputError(f"CAN log: cannot open {interface}:{channel} to listen on: {e}") from None
        self.writer = can.Logger(str(self.path))
        # BLF and ASC number their channels: python-can reads a number off the end of a channel *name*, so a
        # name ending in digits ("ava-sil-…5219") would become channel 5220, or overflow BLF's 16 bits. One bus
        # is one channel here: let the writer use its own (channel 1)
        self._numbered = self.path.suffix.lower() in (".blf", ".asc")
        self._listener = _LogListener(self)
        self.notifier: can.Notifier | None = can.Notifier(self.bus, [self._listener], timeout=0.01)

    def _write(self, msg: can.Message) -> None:
        with self._lock:
            if self.direction is not None:
                msg.is_rx = not self.direction(msg)
            if self._numbered:
                msg.channel = None
            self.writer.on_message_received(msg)
            self.frames += 1
            self.sent += not msg.is_rx

    def close(self) -> None:
        if self.notifier is None:
            return
        self.notifier.stop()
        self.notifier = None
        for _ in range(1_000_000):  # what arrived but the Notifier had not read yet
            try:
                msg = self.bus.recv(timeout=0.0)
            except can.CanError:
                break
            if msg is None:
                break
            self._write(msg)
        self.writer.stop()
        self.bus.shutdown()

    def __enter__(self) -> CanLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
