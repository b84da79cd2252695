"""Swarmlink arming, specified once: the node's mode transitions (a table) and the central's all-or-none arming.

The node side is :data:`NODE_TRANSITIONS`, a complete table ``(mode, event) -> mode`` over the five modes of
:class:`~.ids.Mode` (the HEARTBEAT's wire values) and the seven :class:`Event`; :func:`node_transition` reads
it, :func:`node_step` applies the events of one node update in their order (:data:`EVENT_ORDER`). The emulated
node (:class:`~.node.NodeEmulator`) runs on it, ``docs/protocol.md`` §8 prints it (:func:`transition_table_markdown`,
checked by ``tests/test_arming.py``), and a firmware port implements the same table.

The central side is :class:`CentralArming`: a pure class (no bus, no clock of its own) that says which ARM_MODE
frames to send when, from the modes the nodes' heartbeats report, and arms all nodes or none.

PX4 facts the table follows (PX4-Autopilot, ``src/modules/commander``):

- ``commander_params.yaml`` (and the older ``commander_params.c``): ``COM_DISARM_PRFLT`` = 10 s, "Time-out for
  auto disarm if not taking off": armed and not taken off within it, the vehicle disarms again (<= 0 disables);
  ``COM_DISARM_LAND`` = 2 s, auto disarm after a landing has been detected for that long (<= 0 disables);
  ``COM_OF_LOSS_T`` = 1 s, the offboard-loss time-out before the ``COM_OBL_RC_ACT`` action (0 Position,
  1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm in recent releases).
- ``Commander.cpp`` ``Commander::handleAutoDisarm``: while armed and not taken off since arming, a hysteresis of
  ``COM_DISARM_PRFLT`` runs from arming and disarms (reason ``auto_disarm_preflight``); after a takeoff, land
  detection held for ``COM_DISARM_LAND`` disarms (``auto_disarm_land``).
- ``Arming/ArmStateMachine/ArmStateMachine.cpp`` (``arming_transitions``): ARMED is entered from STANDBY
  (disarmed), after the pre-arm checks; a disarm is allowed from any armed state.

What Swarmlink's node does with them: ARMED is "armed, not yet flown": its motors idle (thrust setpoint 0; the
motors' idle speed is modelled downstream, ``thrust_min``) until the first setpoint, and it disarms after
``COM_DISARM_PRFLT`` without one. Land detection runs in the FAILSAFE descent only (``ava_drake.systems.faults``:
still below 0.3 m for 1 s), and disarms at once: the emulator folds ``COM_DISARM_LAND`` into that 1 s.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable

from .ids import Mode

__all__ = [
    "COM_DISARM_PRFLT",
    "COM_DISARM_LAND",
    "Event",
    "EVENT_ORDER",
    "NODE_TRANSITIONS",
    "node_transition",
    "node_step",
    "transition_table_markdown",
    "ARM_ACKS",
    "Status",
    "CentralArming",
    "central_heartbeat_mode",
]

COM_DISARM_PRFLT = 10.0  # s, PX4 default: armed without taking off (here: without a setpoint) this long -> disarm
COM_DISARM_LAND = 2.0  # s, PX4 default: landed this long -> disarm (the emulator's land detection already waits 1 s)

_EPS = 1e-9  # s: times compare with this slack (sums of 1/256 s periods)


class Event(enum.Enum):
    """What can change a node's mode, in the order one update applies them (:data:`EVENT_ORDER`)."""

    DISARM = "disarm"  # ARM_MODE DISARMED from the central: disarm, also a kill in flight (any mode)
    ARM = "arm"  # ARM_MODE ARMED (or OFFBOARD: offboard itself is entered by setpoints)
    SETPOINT = "setpoint"  # a new ATT_SETPOINT (protocol §5)
    HOLD_TIMEOUT = "hold timeout"  # the last setpoint older than hold_after (3 control periods)
    LOSS_TIMEOUT = "loss timeout"  # the last setpoint older than COM_OF_LOSS_T (1 s)
    LANDED = "landed"  # land detection (the failsafe descent: below 0.3 m, |v_z| < 0.1 m/s for 1 s)
    PREFLIGHT_TIMEOUT = "preflight timeout"  # ARMED for COM_DISARM_PRFLT without a setpoint


EVENT_ORDER: tuple[Event, ...] = tuple(Event)

_D, _A, _O, _H, _F = Mode.DISARMED, Mode.ARMED, Mode.OFFBOARD, Mode.HOLD, Mode.FAILSAFE

# The node's transitions, complete: every (mode, event); a pair that maps a mode to itself is "no change".
# A setpoint while DISARMED is ignored (and counted by the node).
NODE_TRANSITIONS: dict[tuple[Mode, Event], Mode] = {
    # fmt: off
    #                     DISARM  ARM  SETPOINT  HOLD_TIMEOUT  LOSS_TIMEOUT  LANDED  PREFLIGHT_TIMEOUT
    **dict(zip([(_D, e) for e in Event], [_D, _A, _D, _D, _D, _D, _D], strict=True)),
    **dict(zip([(_A, e) for e in Event], [_D, _A, _O, _A, _A, _A, _D], strict=True)),
    **dict(zip([(_O, e) for e in Event], [_D, _O, _O, _H, _F, _O, _O], strict=True)),
    **dict(zip([(_H, e) for e in Event], [_D, _H, _O, _H, _F, _H, _H], strict=True)),
    **dict(zip([(_F, e) for e in Event], [_D, _F, _O, _F, _F, _D, _F], strict=True)),
    # fmt: on
}


def node_transition(mode: Mode | int, event: Event) -> Mode:
    """The node's mode after ``event`` in ``mode`` (:data:`NODE_TRANSITIONS`)."""
    try:
        m = Mode(mode)
    except ValueError:
        raise ValueError(f"mode {mode!r} is not a Swarmlink mode (0..4: {', '.join(x.name for x in Mode)})") from None
    if not isinstance(event, Event):
        raise TypeError(f"event {event!r} is not an arming.Event (one of {', '.join(e.name for e in Event)})")
    return NODE_TRANSITIONS[(m, event)]


def node_step(mode: Mode | int, events: Iterable[Event]) -> Mode:
    """The mode after one node update whose ``events`` happened: applied in :data:`EVENT_ORDER` whatever order
    they are given in (so an ARM and a setpoint in one update arm, then fly; a DISARM with a setpoint disarms)."""
    happened = set(events)
    m = Mode(mode)
    for e in EVENT_ORDER:
        if e in happened:
            m = node_transition(m, e)
    return m


def transition_table_markdown() -> str:
    """:data:`NODE_TRANSITIONS` as the Markdown table of ``docs/protocol.md`` §8 (a bold cell is a change)."""
    head = "| mode \\ event | " + " | ".join(e.value for e in Event) + " |"
    rule = "|---" * (len(Event) + 1) + "|"
    rows = []
    for m in Mode:
        cells = []
        for e in Event:
            to = NODE_TRANSITIONS[(m, e)]
            cells.append("—" if to == m else f"**{to.name}**")
        rows.append(f"| {m.name} ({int(m)}) | " + " | ".join(cells) + " |")
    return "\n".join([head, rule, *rows])


# ---------------------------------------------------------------------------------------------- the central side

# the modes a node's heartbeat reports that acknowledge a requested mode
ARM_ACKS: dict[Mode, frozenset[Mode]] = {
    Mode.ARMED: frozenset({Mode.ARMED, Mode.OFFBOARD}),
    Mode.DISARMED: frozenset({Mode.DISARMED}),
}


class Status(enum.Enum):
    """Where the central's arming stands."""

    IDLE = "idle"  # nothing requested yet
    ARMING = "arming"  # ARMED requested; waiting for every node's acknowledgement
    ARMED = "armed"  # every node acknowledged ARMED
    ABORTED = "aborted"  # not every node acknowledged ARMED within ack_timeout: every node sent DISARMED
    DISARMING = "disarming"  # DISARMED requested; waiting for every node's acknowledgement
    DISARMED = "disarmed"  # every node acknowledged DISARMED


def central_heartbeat_mode(status: Status, flying: bool = False) -> Mode:
    """The mode the central reports in its own HEARTBEAT: DISARMED until every node is armed, ARMED once they
    are, OFFBOARD while it flies them (sends setpoints: ``flying``)."""
    if status is Status.ARMED:
        return Mode.OFFBOARD if flying else Mode.ARMED
    return Mode.DISARMED


class CentralArming:
    """The central computer's arming, all-or-none: which ARM_MODE frames to send, and when.

    ``request(ARMED, t)`` sends ARMED to every node at once (:meth:`due`) and repeats it every
    ``repeat_period`` to each node until its HEARTBEAT (:meth:`observe`) acknowledges it (ARMED or OFFBOARD);
    when every node has, :attr:`status` is ARMED. If any node has not within ``ack_timeout`` of the request,
    :attr:`status` is ABORTED, :attr:`reason` names the nodes, and every node is sent DISARMED, repeated until
    its heartbeat reports DISARMED. ``request(DISARMED, t)`` (from any status) does the same for DISARMED:
    DISARMING, then DISARMED once every node has acknowledged. Only heartbeats observed at or after a request
    acknowledge it. Nothing here reads a bus or a clock: the caller passes the times (s, one clock).
    """

    def __init__(self, node_ids: Iterable[int], ack_timeout: float = 1.0, repeat_period: float = 0.05):
        ids = list(node_ids)
        if not ids:
            raise ValueError("CentralArming needs at least one node ID (the assembly's sub_aircraft[*].node_id)")
        for n in ids:
            if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 127:
                raise ValueError(f"node ID {n!r} is not a quadrotor's node ID (an integer 1..127)")
        if len(set(ids)) != len(ids):
            raise ValueError(f"node IDs {ids} repeat one: give each node once")
        for name, v in (("ack_timeout", ack_timeout), ("repeat_period", repeat_period)):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} = {v!r} must be a finite number of seconds > 0")
        self.node_ids: tuple[int, ...] = tuple(ids)
        self.ack_timeout = float(ack_timeout)
        self.repeat_period = float(repeat_period)
        self.status = Status.IDLE
        self.reason: str | None = None
        self.reported: dict[int, Mode | None] = dict.fromkeys(ids)  # each node's newest heartbeat mode
        self._target: Mode | None = None
        self._t_request = -math.inf
        self._acked: dict[int, bool] = dict.fromkeys(ids, False)
        self._next: dict[int, float] = dict.fromkeys(ids, math.inf)

    @property
    def target(self) -> Mode | None:
        """The mode being sent (ARMED or DISARMED), None before the first request."""
        return self._target

    @property
    def pending(self) -> list[int]:
        """The nodes that have not acknowledged :attr:`target` yet (their ARM_MODE is still repeated)."""
        return [n for n in self.node_ids if self._target is not None and not self._acked[n]]

    def heartbeat_mode(self, flying: bool = False) -> Mode:
        """What the central's own HEARTBEAT reports now (:func:`central_heartbeat_mode`)."""
        return central_heartbeat_mode(self.status, flying)

    def request(self, mode: Mode | int, t: float) -> None:
        """Ask every node for ``mode`` (ARMED or DISARMED) at time ``t``: its ARM_MODE frames are due at once.

        ARMED while ARMING or ARMED changes nothing; ARMED while DISARMING is refused (ask again once
        :attr:`status` is DISARMED)."""
        try:
            m = Mode(mode)
        except ValueError:
            m = None
        if m not in (Mode.ARMED, Mode.DISARMED):
            raise ValueError(
                f"request mode {mode!r}: the central requests ARMED (1) or DISARMED (0); "
                "a node enters OFFBOARD by itself on its first setpoint"
            )
        t = self._time(t)
        if m is Mode.ARMED:
            if self.status in (Status.ARMING, Status.ARMED):
                return
            if self.status is Status.DISARMING:
                raise ValueError(
                    f"cannot arm while disarming (nodes {self.pending} have not reported DISARMED yet): "
                    "request ARMED again once status is DISARMED"
                )
            self.status = Status.ARMING
        else:
            self.status = Status.DISARMING
        self.reason = None
        self._start(m, t)

    def observe(self, node_id: int, reported_mode: Mode | int, t: float) -> None:
        """Node ``node_id``'s HEARTBEAT reported ``reported_mode`` at time ``t``."""
        if node_id not in self._acked:
            raise ValueError(f"node {node_id!r} is not one of this assembly's nodes {list(self.node_ids)}")
        try:
            mode = Mode(reported_mode)
        except ValueError:
            raise ValueError(f"node {node_id}: reported mode {reported_mode!r} is not a Swarmlink mode 0..4") from None
        t = self._time(t)
        self._tick(t)
        self.reported[node_id] = mode
        if self._target is not None and t >= self._t_request - _EPS and mode in ARM_ACKS[self._target]:
            self._acked[node_id] = True
        if not self.pending:
            if self.status is Status.ARMING:
                self.status = Status.ARMED
            elif self.status is Status.DISARMING:
                self.status = Status.DISARMED

    def due(self, t: float) -> list[tuple[int, Mode]]:
        """The ARM_MODE frames to send at time ``t``: (node ID, mode), in node order. Call it every control
        period; a node's frame comes on a request (or an abort) and then every ``repeat_period`` until that
        node acknowledges."""
        t = self._time(t)
        self._tick(t)
        out = []
        for n in self.pending:
            if t >= self._next[n] - _EPS:
                out.append((n, self._target))
                nxt = self._next[n] + self.repeat_period
                self._next[n] = nxt if t < nxt - _EPS else t + self.repeat_period
        return out

    # ------------------------------------------------------------------ internals

    @staticmethod
    def _time(t: float) -> float:
        if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t):
            raise ValueError(f"time t = {t!r} must be a finite number of seconds")
        return float(t)

    def _start(self, mode: Mode, t: float) -> None:
        self._target = mode
        self._t_request = t
        self._acked = dict.fromkeys(self.node_ids, False)
        self._next = dict.fromkeys(self.node_ids, t)

    def _tick(self, t: float) -> None:
        if self.status is Status.ARMING and self.pending and t >= self._t_request + self.ack_timeout - _EPS:
            silent = self.pending
            what = ", ".join(
                f"{n} ({'no heartbeat' if self.reported[n] is None else 'reports ' + self.reported[n].name})"
                for n in silent
            )
            self.reason = (
                f"not armed: node{'s' if len(silent) > 1 else ''} {what} did not acknowledge ARMED within "
                f"{self.ack_timeout:g} s; every node sent DISARMED"
            )
            self.status = Status.ABORTED
            self._start(Mode.DISARMED, t)
