"""The CAN bridge (central side): setpoints out, telemetry in, link health — a Drake system."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import can
import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ava_drake.params import Assembly
from ava_drake.rotations import quat_to_rotmat, rotmat_to_quat

from .arming import CentralArming, Status
from .bus import SimClock
from .codec import Codec
from .errors import ProtocolError
from .ids import CENTRAL_NODE_ID, PROTOCOL_VERSION, Mode, central_rx_filters
from .link import BusErrorCounter, CounterTracker, NodeIdentity, RejectCounter, receive_age
from .messages import AttTelem, Heartbeat, RateTelem


@dataclass
class _Latest:
    """The newest telemetry of one node, as the Notifier thread stores it."""

    q_WB: np.ndarray = field(default_factory=lambda: np.array([1.0, 0, 0, 0]))
    w_B: np.ndarray = field(default_factory=lambda: np.zeros(3))
    thrust: float = 0.0
    att_seq: int = 0  # how many attitude frames were accepted
    rate_seq: int = 0
    uptime: float | None = None
    mode: int = -1  # the newest heartbeat's mode (ids.Mode); -1 before the first
    health: int = 0
    rx_time: float = 0.0  # receive timestamp (msg.timestamp) of the newest accepted attitude frame
    hb_seq: int = 0  # how many heartbeats were accepted


class TelemetryStore(can.Listener):
    """A thread-safe latest-value store filled by a ``can.Notifier``; every bad frame is counted, none raises."""

    def __init__(self, codec: Codec, node_ids: list[int]):
        self.codec = codec
        self.nodes = {nid: _Latest() for nid in node_ids}
        self.lock = threading.Lock()
        self.rejects = RejectCounter()
        self.counters = CounterTracker(16)
        self.rate_counters = CounterTracker(256)
        self.restarts = dict.fromkeys(node_ids, 0)
        self.received = 0
        self.ignored = 0  # valid frames not meant for the central computer (e.g. its own setpoints)
        self.bus_errors = BusErrorCounter()  # the bus's error frames: bus-off, error-passive, warnings
        self.identity = NodeIdentity(PROTOCOL_VERSION)  # each node's unique ID and version (HEARTBEAT)

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame:  # SocketCAN reports controller and bus errors as error frames: counted
            with self.lock:
                self.bus_errors.add(msg)
            return
        try:
            m = self.codec.decode(msg)
        except ProtocolError as e:
            self.rejects.record(e)
            return
        except Exception as e:  # noqa: BLE001 - a listener error would kill the Notifier thread
            self.rejects.record(e)
            return
        with self.lock:
            self.received += 1
            node = self.nodes.get(m.node_id)
            if node is None:
                self.ignored += 1
                return
            if isinstance(m, AttTelem):
                if self.counters.accept(("att", m.node_id), m.counter):
                    node.q_WB = rotmat_to_quat(m.R_WB)
                    node.thrust = m.thrust
                    node.att_seq += 1
                    node.rx_time = msg.timestamp
            elif isinstance(m, RateTelem):
                if self.rate_counters.accept(("rate", m.node_id), m.counter):
                    node.w_B = np.asarray(m.w_B, dtype=float)
                    node.health = m.health
                    node.rate_seq += 1
            elif isinstance(m, Heartbeat):
                other_board = self.identity.observe(m.node_id, m.unique_id, m.protocol_version) == "changed"
                if other_board or (node.uptime is not None and m.uptime_s < node.uptime):
                    # uptime went backwards (or another board answers): the node restarted; counters start afresh
                    self.restarts[m.node_id] += 1
                    self.counters.reset(("att", m.node_id))
                    self.rate_counters.reset(("rate", m.node_id))
                node.uptime = m.uptime_s
                node.mode = int(m.mode)
                node.hb_seq += 1
            else:
                self.ignored += 1

    def on_error(self, exc: Exception) -> None:  # python-can calls this instead of dying
        self.rejects.record(exc)

    def snapshot(self) -> list[_Latest]:
        with self.lock:
            return [
                _Latest(
                    n.q_WB.copy(),
                    n.w_B.copy(),
                    n.thrust,
                    n.att_seq,
                    n.rate_seq,
                    n.uptime,
                    n.mode,
                    n.health,
                    n.rx_time,
                    n.hb_seq,
                )  # fmt: skip
                for n in self.nodes.values()
            ]


# discrete state per node: q(4) w(3) thrust(1) last_att_seq(1) t_last_new(1) health(1) mode(1) = 12,
# then one for the whole bridge: the arming status (its index in arming.Status)
_PER_NODE = 12
ARMING_CODES = {i: s.name for i, s in enumerate(Status)}  # arming_status output value -> Status name
_ARMING_INDEX = {s: i for i, s in enumerate(Status)}


class CanBridge(LeafSystem):
    """Central side of the Swarmlink bus: sends each sub-aircraft's setpoint, reads its telemetry.

    .. pydrake_system::

        name: CanBridge
        input_ports:
        - attitude_command
        - thrust_command
        - send_enable (optional)
        - arm_request (optional)
        output_ports:
        - sub_states
        - thrust
        - link_health
        - node_modes
        - arming_status

    Every ``period`` (the setpoint rate) the bridge encodes each quadrotor's attitude and
    thrust command (ENU/FLU in, NED/FRD on the wire: ``hardware_interface/protocol.py``) and
    sends it; then it copies the newest telemetry from its :class:`TelemetryStore` (filled
    by a ``can.Notifier`` thread) into its discrete state, so its outputs are
    sample-and-hold and never block on the bus. A node whose attitude telemetry has not
    advanced for ``telemetry_timeout`` seconds of simulation time is marked lost.
    Commands that cannot be encoded (NaN, out of range) are clamped or replaced by the last
    good one and counted; send errors (bus-off, full queues: python-can raises
    ``CanOperationError``) are counted and the frame retried once, never raised.

    **Arming** (``arm_request`` connected; ``hardware_interface.arming``): when the requested mode changes to
    ARMED or DISARMED, the bridge's :class:`~.arming.CentralArming` sends ``ARM_MODE`` to every node and repeats
    it until each node's HEARTBEAT acknowledges it — all-or-none: if one node does not acknowledge ARMED within
    ``arm_timeout``, every node is sent DISARMED (``arming_status`` ABORTED). The central's own HEARTBEAT reports
    DISARMED until every node is armed, then ARMED, and OFFBOARD while setpoints go out. Without ``arm_request``
    nothing is armed by the bridge (the SIL's nodes start armed) and its heartbeat reports OFFBOARD.

    Input ports:
      - ``attitude_command`` (4n): q_WB_d per sub-aircraft (w, x, y, z), ENU world / FLU body, required.
      - ``thrust_command`` (n): T_i, N, required (clamped to [0, thrust_max] before encoding).
      - ``send_enable`` (1): setpoints go out while > 0.5, none otherwise; optional (always sent).
      - ``arm_request`` (1): the mode to ask every node for: ``ids.Mode`` DISARMED (0) or ARMED (1); any other
        value (−1) asks nothing; optional.

    Output ports:
      - ``sub_states`` (7n): measured q_WB and w_WB_B (rad/s) per sub-aircraft, ENU/FLU.
      - ``thrust`` (n): the thrust each node reports applying, N.
      - ``link_health`` (n): 1 while the node's telemetry is fresh, 0 once it is lost.
      - ``node_modes`` (n): each node's mode from its newest HEARTBEAT (``ids.Mode``), −1 before the first.
      - ``arming_status`` (1): the index of :class:`~.arming.Status` (:data:`ARMING_CODES` names them).

    Statistics: :meth:`stats` (frames sent, send errors, received, rejected by reason,
    stale/repeated counters, node restarts, link-loss events).
    """

    def __init__(
        self,
        assembly: Assembly,
        bus: can.BusABC,
        codec: Codec | None = None,
        period: float = 1.0 / 256.0,
        telemetry_timeout: float = 0.1,
        heartbeat_period: float = 1.0,
        clock: SimClock | None = None,
        notifier: bool = True,
        arm_timeout: float = 1.0,
        arm_repeat: float = 0.05,
        time_scale: float = 1.0,
    ):
        super().__init__()
        self.assembly = assembly
        self.bus = bus
        self.codec = codec or Codec(assembly, role="central")
        self.node_ids = [s.node_id for s in assembly.subs]
        self._tmax = assembly.thrust_max.copy()
        self.period = period
        self.timeout = telemetry_timeout
        self.clock = clock or SimClock()
        # diagram seconds per wall second: a frame's age from its (wall-clock) receive timestamp, in diagram time
        # (1 on the aircraft; below 1 when both sides of a cross-process emulation run slower than real time)
        self.time_scale = float(time_scale)
        self.store = TelemetryStore(self.codec, self.node_ids)
        bus.set_filters(central_rx_filters(self.node_ids))  # only its nodes' frames: in the kernel on SocketCAN
        self.notifier = can.Notifier(bus, [self.store], timeout=0.01) if notifier else None
        n = assembly.n
        self._n = n
        self._counter = 0
        self._hb_counter = 0
        self.sent = 0
        self.send_errors = 0
        self.send_retries_failed = 0
        self.encode_rejects = RejectCounter()
        self.link_losses = 0
        self._t_start: float | None = None  # s, the first update: a node never heard by start + timeout is lost
        self._never_heard: set[int] = set(range(assembly.n))
        self._last_good = [(np.array([1.0, 0, 0, 0]), 0.0) for _ in range(n)]
        self.arming = CentralArming(self.node_ids, ack_timeout=arm_timeout, repeat_period=arm_repeat)
        self._arm_requested: int | None = None  # the last arm_request acted on
        self._arm_counter = 0
        self._hb_seen = [0] * n  # heartbeats already handed to self.arming, per node
        self.arm_frames_sent = 0
        self.setpoints_withheld = 0  # periods send_enable held the setpoints back
        self._sending = False
        x0 = np.zeros(_PER_NODE * n + 1)
        for i in range(n):
            x0[_PER_NODE * i] = 1.0
            x0[_PER_NODE * i + 9] = -math.inf  # no telemetry yet
            x0[_PER_NODE * i + 11] = -1.0  # no heartbeat yet
        x0[-1] = _ARMING_INDEX[Status.IDLE]
        self._xd = self.DeclareDiscreteState(BasicVector(x0))
        self._q_port = self.DeclareVectorInputPort("attitude_command", 4 * n)
        self._t_port = self.DeclareVectorInputPort("thrust_command", n)
        self._enable_port = self.DeclareVectorInputPort("send_enable", 1)
        self._arm_port = self.DeclareVectorInputPort("arm_request", 1)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclarePeriodicPublishEvent(heartbeat_period, 0.0, self._heartbeat)
        self.DeclareVectorOutputPort("sub_states", 7 * n, self._calc_states, prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("thrust", n, self._calc_thrust, prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("link_health", n, self._calc_health, prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("node_modes", n, self._calc_modes, prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("arming_status", 1, self._calc_arming, prerequisites_of_calc={self.xd_ticket()})

    # ------------------------------------------------------------------ sending

    def _send(self, msg: can.Message) -> None:
        for attempt in range(2):
            try:
                self.bus.send(msg, timeout=0.0)
                self.sent += 1
                return
            except can.CanError:
                self.send_errors += 1
                if attempt == 1:
                    self.send_retries_failed += 1

    def _send_setpoints(self, context) -> None:
        q_all = self._q_port.Eval(context).reshape(self._n, 4)
        T_all = self._t_port.Eval(context)
        self._counter = (self._counter + 1) % 16
        for i, nid in enumerate(self.node_ids):
            q, T = q_all[i], float(T_all[i])
            if not (np.all(np.isfinite(q)) and np.linalg.norm(q) > 1e-6 and math.isfinite(T)):
                self.encode_rejects.record(ValueError("non-finite command"))
                q, T = self._last_good[i]
            T = min(max(T, 0.0), float(self._tmax[i]))
            try:
                msg = self.codec.encode_setpoint(nid, quat_to_rotmat(q), T, self._counter)
            except ProtocolError as e:
                self.encode_rejects.record(e)
                continue
            self._last_good[i] = (q, T)
            self._send(msg)

    def _heartbeat(self, context) -> None:
        self.clock.t = context.get_time()
        if self._arm_port.HasValue(context):
            mode = int(self.arming.heartbeat_mode(flying=self._sending))
        else:  # no arming here (SIL nodes start armed): the central flies them
            mode = int(Mode.OFFBOARD)
        try:
            self._send(self.codec.encode_heartbeat(CENTRAL_NODE_ID, int(context.get_time()), 0, mode))
        except ProtocolError as e:
            self.encode_rejects.record(e)

    def _run_arming(self, context, t: float, snapshot: list[_Latest]) -> None:
        """Hand new heartbeats to the arming, act on a changed ``arm_request``, send the ARM_MODE frames due."""
        for i, latest in enumerate(snapshot):
            if latest.hb_seq != self._hb_seen[i] and latest.mode >= 0:
                self._hb_seen[i] = latest.hb_seq
                self.arming.observe(self.node_ids[i], latest.mode, t)
        if not self._arm_port.HasValue(context):
            return
        req = int(round(float(self._arm_port.Eval(context)[0])))
        if req in (Mode.DISARMED, Mode.ARMED) and req != self._arm_requested:
            try:
                self.arming.request(req, t)
                self._arm_requested = req
            except ValueError as e:  # arming while a disarm is pending: asked again next period
                self.encode_rejects.record(e)
        for nid, mode in self.arming.due(t):
            self._arm_counter = (self._arm_counter + 1) % 256
            try:
                self._send(self.codec.encode_arm(nid, mode, self._arm_counter))
                self.arm_frames_sent += 1
            except ProtocolError as e:
                self.encode_rejects.record(e)

    # ------------------------------------------------------------------ the periodic step

    def _update(self, context, discrete_state) -> None:
        t = context.get_time()
        self.clock.t = t
        if self._t_start is None:
            self._t_start = t
        snapshot = self.store.snapshot()
        self._run_arming(context, t, snapshot)
        self._sending = not self._enable_port.HasValue(context) or self._enable_port.Eval(context)[0] > 0.5
        if self._sending:
            self._send_setpoints(context)
        else:
            self.setpoints_withheld += 1
        x = context.get_discrete_state(self._xd).get_value().copy()
        for i, latest in enumerate(snapshot):
            s = x[_PER_NODE * i : _PER_NODE * (i + 1)]
            if latest.att_seq != s[8]:
                s[0:4] = latest.q_WB
                s[4:7] = latest.w_B
                s[7] = latest.thrust
                s[8] = latest.att_seq
                # when it was received, not when this update saw it
                s[9] = t - self.time_scale * receive_age(latest.rx_time)
            was_ok = s[10] > 0.5
            ok = (t - s[9]) <= self.timeout
            if was_ok and not ok:
                self.link_losses += 1
            if i in self._never_heard:
                if latest.att_seq > 0:
                    self._never_heard.discard(i)
                elif t - self._t_start > self.timeout:  # it never came up: that is a lost link too, counted once
                    self._never_heard.discard(i)
                    self.link_losses += 1
            s[10] = 1.0 if ok else 0.0
            s[11] = float(latest.mode)
        x[-1] = _ARMING_INDEX[self.arming.status]
        discrete_state.get_mutable_vector(self._xd).SetFromVector(x)

    # ------------------------------------------------------------------ outputs

    def _node(self, context, i: int) -> np.ndarray:
        x = context.get_discrete_state(self._xd).get_value()
        return x[_PER_NODE * i : _PER_NODE * (i + 1)]

    def _calc_states(self, context, output) -> None:
        out = np.empty(7 * self._n)
        for i in range(self._n):
            s = self._node(context, i)
            out[7 * i : 7 * i + 7] = s[0:7]
        output.SetFromVector(out)

    def _calc_thrust(self, context, output) -> None:
        output.SetFromVector(np.array([self._node(context, i)[7] for i in range(self._n)]))

    def _calc_health(self, context, output) -> None:
        output.SetFromVector(np.array([self._node(context, i)[10] for i in range(self._n)]))

    def _calc_modes(self, context, output) -> None:
        output.SetFromVector(np.array([self._node(context, i)[11] for i in range(self._n)]))

    def _calc_arming(self, context, output) -> None:
        output.SetAtIndex(0, context.get_discrete_state(self._xd).get_value()[-1])

    # ------------------------------------------------------------------ lifecycle

    def stats(self) -> dict:
        st = self.store
        return {
            "sent": self.sent,
            "send_errors": self.send_errors,
            "send_retries_failed": self.send_retries_failed,
            "encode_rejects": dict(self.encode_rejects.by_reason),
            "received": st.received,
            "ignored": st.ignored,
            "rejected": dict(st.rejects.by_reason),
            "stale_counters": st.counters.stale + st.rate_counters.stale,
            "repeated_counters": st.counters.repeated + st.rate_counters.repeated,
            "restarts": dict(st.restarts),
            "link_losses": self.link_losses,
            "arming": {
                "status": self.arming.status.name,
                "reason": self.arming.reason,
                "arm_frames_sent": self.arm_frames_sent,
            },
            "setpoints_withheld": self.setpoints_withheld,
            "notifier_alive": self.notifier is None or self.notifier.exception is None,
            "bus_errors": st.bus_errors.as_dict(),
            "identity": st.identity.as_dict(),
        }

    DRAIN_LIMIT = 100_000  # frames read at most when closing (a bus still being written to cannot hold us)

    def close(self) -> None:
        """Stop the Notifier, then hand every frame already on the bus to the store, so that none that
        arrived is lost from the counts (the Notifier may stop between two of its reads); safe to call
        twice. The bus belongs to whoever opened it."""
        if self.notifier is not None:
            self.notifier.stop()
            self.notifier = None
            for _ in range(self.DRAIN_LIMIT):
                try:
                    msg = self.bus.recv(timeout=0.0)
                except can.CanError:  # the bus was shut down first: nothing left to read
                    break
                if msg is None:
                    break
                self.store(msg)
