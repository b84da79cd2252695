"""Pre-arm checks on the bus: listen (send nothing) and report which nodes of the assembly are there and fit to fly.

:func:`listen` reads the bus for ``duration`` seconds of a monotonic clock without sending a frame and returns a
:class:`PreflightReport`: per node of the assembly file, its newest heartbeat (mode, health, when) and how many
attitude and rate telemetry frames arrived; nodes heard that the assembly does not name; frames rejected. A node
passes when its heartbeat is fresh (within ``heartbeat_timeout``, 3 s as DroneCAN's offline rule, of the end of
listening) and reports health OK, and its telemetry is fresh (within ``telemetry_timeout``).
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

    def failures(self) -> list[str]:
        """One phrase per failed check, in the assembly's node order; empty when every node is fit."""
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
        if self.unknown_nodes:
            out.append(f"nodes not in the assembly file on the bus: {', '.join(map(str, sorted(self.unknown_nodes)))}")
        return out

    @property
    def ok(self) -> bool:
        return not self.failures()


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
        elif isinstance(m, AttTelem):
            seen.att_frames += 1
            seen.telemetry_at = t
        elif isinstance(m, RateTelem):
            seen.rate_frames += 1
    report.end = clock()
    return report
