"""Pre-arm checks on the bus: listen (send nothing) and report which nodes of the assembly are there and fit to fly.

:func:`listen` reads the bus for ``duration`` seconds of a monotonic clock without sending a frame and returns a
:class:`PreflightReport`: per node of the assembly file, its newest heartbeat (mode, health, when) and how many
attitude and rate telemetry frames arrived; nodes heard that the assembly does not name; frames rejected. A node
passes when its heartbeat is fresh (within ``heartbeat_timeout``, 3 s as DroneCAN's offline rule, of the end of
listening) and reports health OK, speaks this protocol version (:data:`~.ids.PROTOCOL_VERSION`), reports
DISARMED (arming starts from DISARMED: a node already armed is a failure), is the board the assembly file names
(its heartbeat's unique ID equals ``sub_aircraft[*].unique_id`` where the file gives one) and no other node
reports the same unique ID; and its telemetry is fresh (within ``telemetry_timeout``). The FMU's freshness is
checked elsewhere: pass it to :meth:`PreflightReport.failures` (``fmu_fresh``) to have it named too.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from ava_drake.params import Assembly

from .codec import Codec
from .errors import ForeignNodeError, ProtocolError
from .ids import PROTOCOL_VERSION, Mode
from .link import RejectCounter
from .messages import AttTelem, Heartbeat, RateTelem

HEARTBEAT_TIMEOUT = 3.0  # s: DroneCAN calls a node offline after 3 s without NodeStatus (DESIGN.md §7)
# s: a node's telemetry must have arrived this recently. Looser than the bridge's 0.1 s link timeout in flight:
# pre-arm asks whether a node's estimator runs, and the listening process may be descheduled for a moment
TELEMETRY_TIMEOUT = 0.5


@dataclass
class NodeSeen:
    """What one node sent while we listened (times on the listening clock, s)."""

    heartbeat_at: float = -math.inf
    mode: int | None = None
    health: int | None = None
    unique_id: int | None = None  # of the newest heartbeat
    protocol_version: int | None = None  # of the newest heartbeat
    att_frames: int = 0
    rate_frames: int = 0
    telemetry_at: float = -math.inf


@dataclass
class PreflightReport:
    """The result of :func:`listen`; :meth:`failures` names every check that failed."""

    assembly: Assembly
    duration: float  # s listened
    end: float  # the clock at the end of listening
    nodes: dict[int, NodeSeen]
    unknown_nodes: set[int] = field(default_factory=set)  # node IDs heard that the assembly does not name
    rejects: RejectCounter = field(default_factory=RejectCounter)
    frames: int = 0
    heartbeat_timeout: float = HEARTBEAT_TIMEOUT
    telemetry_timeout: float = TELEMETRY_TIMEOUT

    def _label(self, node_id: int) -> str:
        name = next(s.name for s in self.assembly.subs if s.node_id == node_id)
        return f"{node_id} ({name})"

    def failures(self, fmu_fresh: bool | None = None) -> list[str]:
        """One phrase per failed check, in the assembly's node order; empty when every node is fit.

        ``fmu_fresh``: whether the FMU's estimate is fresh, if the caller checked it (False adds
        "FMU estimate not fresh"; None checks nothing)."""
        out = []
        no_hb = [n for n, s in self.nodes.items() if self.end - s.heartbeat_at > self.heartbeat_timeout]
        if no_hb:
            out.append(
                f"no heartbeat from node{'s' if len(no_hb) > 1 else ''} {', '.join(self._label(n) for n in no_hb)} "
                f"within {self.duration:g} s"
            )
        sick = [n for n, s in self.nodes.items() if n not in no_hb and s.health not in (0,)]
        if sick:
            out.append(f"node {', '.join(f'{self._label(n)} health {self.nodes[n].health}' for n in sick)} not OK")
        no_tel = [
            n for n, s in self.nodes.items() if n not in no_hb and self.end - s.telemetry_at > self.telemetry_timeout
        ]
        if no_tel:
            out.append(f"no fresh telemetry from node {', '.join(self._label(n) for n in no_tel)}")
        heard = [n for n in self.nodes if n not in no_hb]
        for n in heard:
            v = self.nodes[n].protocol_version
            if v != PROTOCOL_VERSION:
                out.append(f"node {self._label(n)} speaks protocol version {v}, not {PROTOCOL_VERSION}")
        for s in self.assembly.subs:
            got = self.nodes[s.node_id].unique_id
            if s.unique_id is not None and s.node_id in heard and got != s.unique_id:
                out.append(
                    f"node {self._label(s.node_id)} unique ID 0x{got:08X} heard, 0x{s.unique_id:08X} expected "
                    "(the assembly's unique_id: another board on this node ID)"
                )
        by_uid: dict[int, list[int]] = {}
        for n in heard:
            if self.nodes[n].unique_id is not None:
                by_uid.setdefault(self.nodes[n].unique_id, []).append(n)
        for uid, ns in by_uid.items():
            if len(ns) > 1:
                out.append(f"nodes {', '.join(self._label(n) for n in ns)} report one unique ID 0x{uid:08X}")
        armed = [n for n in heard if self.nodes[n].mode != Mode.DISARMED]
        if armed:
            what = ", ".join(f"{self._label(n)} {_mode_name(self.nodes[n].mode)}" for n in armed)
            out.append(f"node {what} not DISARMED: disarm before arming")
        if fmu_fresh is False:
            out.append("FMU estimate not fresh")
        if self.unknown_nodes:
            out.append(f"nodes not in the assembly file on the bus: {', '.join(map(str, sorted(self.unknown_nodes)))}")
        return out

    @property
    def ok(self) -> bool:
        return not self.failures()


def _mode_name(mode: int | None) -> str:
    try:
        return Mode(mode).name
    except ValueError:
        return f"mode {mode}"


def listen(
    bus: can.BusABC,
    assembly: Assembly,
    duration: float,
    codec: Codec | None = None,
    clock: Callable[[], float] = time.monotonic,
    poll: float = 0.01,
) -> PreflightReport:
    """Read ``bus`` for ``duration`` s (sending nothing) and report what each node of ``assembly`` sent."""
    codec = codec or Codec(assembly, role="central")
    nodes = {s.node_id: NodeSeen() for s in assembly.subs}
    t_end = clock() + duration
    report = PreflightReport(assembly, duration, t_end, nodes)
    while (now := clock()) < t_end:
        try:
            msg = bus.recv(timeout=min(poll, max(t_end - now, 0.0)))
        except can.CanError as e:
            report.rejects.record(e)
            continue
        if msg is None:
            continue
        report.frames += 1
        try:
            m = codec.decode(msg)
        except ForeignNodeError as e:  # a node the assembly file does not name: a misconfigured bus
            report.unknown_nodes.add(msg.arbitration_id & 0x7F)
            report.rejects.record(e)
            continue
        except ProtocolError as e:
            report.rejects.record(e)
            continue
        seen = nodes.get(m.node_id)
        if seen is None:  # the central's own frames (another central on the bus shows here too)
            continue
        t = clock()
        if isinstance(m, Heartbeat):
            seen.heartbeat_at, seen.mode, seen.health = t, int(m.mode), int(m.health)
            seen.unique_id, seen.protocol_version = int(m.unique_id), int(m.protocol_version)
        elif isinstance(m, AttTelem):
            seen.att_frames += 1
            seen.telemetry_at = t
        elif isinstance(m, RateTelem):
            seen.rate_frames += 1
    report.end = clock()
    return report
