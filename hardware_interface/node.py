"""An emulated PX4 sub-aircraft behind a bus node: decodes setpoints, publishes telemetry and heartbeat, arms and
disarms on ARM_MODE and on setpoint loss behaves as PX4 offboard does (the modes: :mod:`.arming`)."""

from __future__ import annotations

import enum
import math

import can
import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ava_drake.params import Assembly
from ava_drake.rotations import quat_to_rotmat, rotmat_to_quat, rotmat_to_rpy, rpy_to_rotmat
from ava_drake.systems.faults import (
    COM_OF_LOSS_T,
    HOLD_THRUST_FRACTION,
    LAND_DETECT_HEIGHT,
    LAND_DETECT_SPEED,
    LAND_DETECT_TIME,
    descent_thrust_fraction,
)

from .arming import COM_DISARM_PRFLT, Event, node_step
from .codec import Codec
from .errors import ProtocolError
from .link import CounterTracker, RejectCounter
from .messages import ArmMode, Setpoint


class NodeMode(enum.IntEnum):
    """The node's mode, as its heartbeat reports it (HEARTBEAT.mode in the DBC)."""

    DISARMED = 0
    ARMED = 1
    OFFBOARD = 2
    HOLD = 3
    FAILSAFE = 4


# discrete state: q_sp(4) thrust_sp(1) mode(1) t_last_setpoint(1) uptime_offset(1) att_counter(1) rate_counter(1)
# t_still_since(1): since when the descent has been still (land detection), -inf while moving
_Q, _T, _MODE, _TLAST, _UP0, _CA, _CR, _STILL = slice(0, 4), 4, 5, 6, 7, 8, 9, 10
_SIZE = 11


class NodeEmulator(LeafSystem):
    """The bus side of one emulated PX4 quadrotor (plant side of the SIL).

    .. pydrake_system::

        name: NodeEmulator
        input_ports:
        - sub_state
        - thrust
        - vertical_estimate (optional)
        output_ports:
        - attitude_setpoint
        - thrust_setpoint
        - mode

    Every ``period`` it drains its bus handle without blocking (``recv(timeout=0)`` until the
    queue is empty; python-can's own ``can_filters`` would end a non-blocking drain at the
    first filtered frame), decodes the frames addressed to its node (8-byte extended frames
    for other nodes are skipped and counted as ignored; bad frames are counted, never
    raised), and holds the newest one for the PX4 attitude controller.

    Its mode follows the one table of :mod:`.arming` (:data:`~.arming.NODE_TRANSITIONS`, ``docs/protocol.md``
    §8), on the events of each update: ``ARM_MODE`` DISARMED (disarm; a kill in flight, from any mode) or ARMED
    (arms, from DISARMED only); a new setpoint (OFFBOARD from ARMED, HOLD or FAILSAFE; ignored and counted in
    ``ignored_disarmed`` while DISARMED); the age of the last setpoint beyond ``hold_after`` (OFFBOARD → HOLD:
    level at its heading with the hover thrust) and beyond ``COM_OF_LOSS_T`` = ``failsafe_after`` (→ FAILSAFE,
    our ``COM_OBL_RC_ACT``: a controlled descent, level at its heading, at ``MPC_LAND_SPEED`` (0.7 m/s) on its
    own vertical-speed estimate (``vertical_estimate``; thrust = hover share · (1 + K (v_d − v_z)/g), K = 2 /s,
    within 0.5-1.5 × hover), so the assembly comes down at 0.7 m/s if every node is in failsafe); land detection
    in that descent (below 0.3 m above home with |v_z| < 0.1 m/s for 1 s: still alone is not enough, since the
    others can hold the platform up) → DISARMED; and ARMED for ``COM_DISARM_PRFLT`` = ``disarm_preflight``
    (10 s) without a setpoint → DISARMED. DISARMED puts out thrust 0; ARMED idles at thrust setpoint 0 (the
    motors' idle is modelled downstream). A node starts in ``initial_mode``: ARMED by default (the SIL's
    scenarios start in the air: the hover share until its first update, whose setpoint makes it OFFBOARD),
    DISARMED for a ground start. The timers run on simulation time, from the last accepted setpoint (or from
    arming), so a test can assert them; every mode change is in ``mode_log``.

    It publishes ATT_TELEM and RATE_TELEM every ``telemetry_period``, HEARTBEAT at 1 Hz and, right after an
    update that changed its mode, at once (so the central's acknowledgement of ARM_MODE is not up to 1 s
    late); every heartbeat sent is in ``heartbeat_log``. Uptime counts since its (re)start: :meth:`restart`,
    or ``restart_times``, makes it go backwards.

    Input ports:
      - ``sub_state`` (7): the quadrotor's q_WB and w_WB_B (rad/s), ENU/FLU, required.
      - ``thrust`` (1): the thrust its PX4 loop applies, N, required.
      - ``vertical_estimate`` (2): its own estimate of its height above home (m) and vertical speed (m/s, up),
        optional (without it the failsafe descent holds the hover share open loop and never detects a landing).

    Output ports:
      - ``attitude_setpoint`` (4): q_WB_d for the PX4 attitude controller.
      - ``thrust_setpoint`` (1): N.
      - ``mode`` (1): :class:`NodeMode`.
    """

    def __init__(
        self,
        assembly: Assembly,
        index: int,
        bus: can.BusABC,
        codec: Codec | None = None,
        period: float = 1.0 / 256.0,
        telemetry_period: float = 1.0 / 256.0,
        hold_after: float | None = None,
        failsafe_after: float = COM_OF_LOSS_T,
        hover_thrust: float | None = None,
        restart_times: list[float] | None = None,
        initial_mode: NodeMode = NodeMode.ARMED,
        disarm_preflight: float = COM_DISARM_PRFLT,
    ):
        super().__init__()
        self.index = index
        sub = assembly.subs[index]
        self.node_id = sub.node_id
        self.bus = bus
        self.codec = codec or Codec(assembly, role="node")
        self.hold_after = 3.0 * period if hold_after is None else hold_after  # s: "a few missed periods"
        self.failsafe_after = failsafe_after
        self.disarm_preflight = disarm_preflight  # s, COM_DISARM_PRFLT (<= 0: never)
        self.hover = assembly.m_t * assembly.gravity / assembly.n if hover_thrust is None else hover_thrust
        self._tmax = sub.thrust_max
        self._g = assembly.gravity
        self.rejects = RejectCounter()
        self.counters = CounterTracker(16)
        self.received = 0
        self.ignored = 0
        self.mode_log: list[tuple[float, NodeMode]] = []  # (simulation time, new mode)
        self.heartbeat_log: list[tuple[float, NodeMode]] = []  # (simulation time, mode) of every heartbeat sent
        try:
            initial_mode = NodeMode(initial_mode)
        except ValueError:
            raise ValueError(
                f"initial_mode = {initial_mode!r} is not a node mode; give NodeMode.ARMED (in the air) or DISARMED "
                "(on the ground)"
            ) from None
        x0 = np.zeros(_SIZE)
        x0[_Q] = [1.0, 0, 0, 0]
        # an in-air start (ARMED) holds the hover share until its first update, which normally brings a setpoint
        x0[_T] = 0.0 if initial_mode == NodeMode.DISARMED else self.hover
        x0[_MODE] = initial_mode
        x0[_TLAST] = 0.0  # an ARMED start counts COM_DISARM_PRFLT from t = 0, as if armed then
        x0[_STILL] = -math.inf
        self.ignored_disarmed = 0  # setpoints that arrived while DISARMED
        self._xd = self.DeclareDiscreteState(BasicVector(x0))
        self._state_port = self.DeclareVectorInputPort("sub_state", 7)
        self._thrust_port = self.DeclareVectorInputPort("thrust", 1)
        self._vz_port = self.DeclareVectorInputPort("vertical_estimate", 2)
        # half a period after the bridge's events: the setpoint sent at t_k is acted on at t_k + period/2,
        # as a node reacting on arrival would (up to the half period), and not a whole period late
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.5 * period, self._update)
        self.DeclarePeriodicPublishEvent(telemetry_period, 0.0, self._telemetry)
        self.DeclarePeriodicPublishEvent(1.0, 0.0, self._heartbeat)
        self.DeclareVectorOutputPort("attitude_setpoint", 4, self._calc_q, prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("thrust_setpoint", 1, self._calc_t, prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("mode", 1, self._calc_mode, prerequisites_of_calc={self.xd_ticket()})
        self._restart_pending = False
        self._restart_times = sorted(restart_times or [])  # s, simulation times of emulated reboots
        self._tx_counter = 0
        self._rate_counter = 0
        self.send_errors = 0

    # ------------------------------------------------------------------ receive + mode logic

    def _drain(self) -> tuple[Setpoint | None, ArmMode | None]:
        newest, arm = None, None
        while True:
            try:
                msg = self.bus.recv(timeout=0.0)
            except can.CanError as e:
                self.rejects.record(e)
                return newest, arm
            if msg is None:
                return newest, arm
            if msg.is_extended_id and (msg.arbitration_id & 0x7F) != self.node_id and msg.dlc == 8:
                self.ignored += 1  # addressed to another node (or another node's telemetry): not ours to check
                continue
            try:
                m = self.codec.decode(msg)
            except ProtocolError as e:
                self.rejects.record(e)
                continue
            except Exception as e:  # noqa: BLE001 - never let a frame stop the node
                self.rejects.record(e)
                continue
            if isinstance(m, Setpoint) and m.node_id == self.node_id:
                self.received += 1
                if self.counters.accept("sp", m.counter):
                    newest = m
            elif isinstance(m, ArmMode) and m.node_id == self.node_id:
                self.received += 1
                arm = m
            else:
                self.ignored += 1  # a valid frame, not a setpoint for this node

    def _update(self, context, discrete_state) -> None:
        t = context.get_time()
        x = context.get_discrete_state(self._xd).get_value().copy()
        if self._restart_times and t >= self._restart_times[0]:
            self._restart_times.pop(0)
            self._restart_pending = True
        if self._restart_pending:
            self._restart_pending = False
            x[_UP0] = t
            self.counters.reset("sp")
        sp, arm = self._drain()
        mode = NodeMode(int(x[_MODE]))
        # the events of this update, applied in arming.EVENT_ORDER by the one table (arming.NODE_TRANSITIONS)
        events = set()
        if arm is not None:  # the central's ARM_MODE: DISARMED disarms (a kill in flight); ARMED/OFFBOARD arms
            events.add(Event.DISARM if int(arm.mode) == NodeMode.DISARMED else Event.ARM)
        if sp is not None:
            events.add(Event.SETPOINT)
        armed = node_step(mode, events & {Event.DISARM, Event.ARM})
        if armed == NodeMode.ARMED and mode == NodeMode.DISARMED:
            x[_TLAST] = t  # COM_DISARM_PRFLT and the offboard-loss timers start from arming
        if sp is not None and armed == NodeMode.DISARMED:
            self.ignored_disarmed += 1  # the table ignores it; counted
        elif sp is not None:
            x[_TLAST] = t
        age = t - x[_TLAST]
        if age > self.hold_after:
            events.add(Event.HOLD_TIMEOUT)
        if age > self.failsafe_after:
            events.add(Event.LOSS_TIMEOUT)
        if self.disarm_preflight > 0 and age >= self.disarm_preflight - 1e-9:
            events.add(Event.PREFLIGHT_TIMEOUT)
        new = NodeMode(node_step(mode, events - {Event.LANDED}))
        if new == NodeMode.FAILSAFE and self._landed(context, t, x):  # the descent's thrust into x
            new = NodeMode(node_step(new, {Event.LANDED}))
        # what each mode flies
        if new == NodeMode.DISARMED or new == NodeMode.ARMED:
            x[_T] = 0.0  # motors off (DISARMED) or idling (ARMED: thrust setpoint 0, idle modelled downstream)
        elif new == NodeMode.OFFBOARD and sp is not None:
            x[_Q] = rotmat_to_quat(sp.R_WB_d)
            x[_T] = min(max(sp.thrust, 0.0), self._tmax)
            x[_STILL] = -math.inf
        elif new in (NodeMode.HOLD, NodeMode.FAILSAFE) and new != mode:
            # level at the current heading
            q = self._state_port.Eval(context)[0:4]
            yaw = rotmat_to_rpy(quat_to_rotmat(q))[2]
            x[_Q] = rotmat_to_quat(rpy_to_rotmat(np.array([0.0, 0.0, yaw])))
            if new == NodeMode.HOLD:
                x[_T] = self.hover * HOLD_THRUST_FRACTION
        if new != mode:
            self.mode_log.append((t, new))
            # at once, from the update itself (a publish event at this time would still see the old mode), as a
            # node sending on the change would: the central's acknowledgement is not up to 1 s late
            self._send_heartbeat(t, x[_UP0], new)
        x[_MODE] = float(new)
        discrete_state.get_mutable_vector(self._xd).SetFromVector(x)

    def _landed(self, context, t: float, x: np.ndarray) -> bool:
        """The failsafe descent's thrust into ``x``; True once land detection holds (the table's LANDED)."""
        if not self._vz_port.HasValue(context):
            x[_T] = self.hover
            return False
        height, vz = self._vz_port.Eval(context).tolist()
        x[_T] = self.hover * float(descent_thrust_fraction(vz, self._g))
        if abs(vz) < LAND_DETECT_SPEED and height < LAND_DETECT_HEIGHT:
            if x[_STILL] == -math.inf:
                x[_STILL] = t
            return t - x[_STILL] >= LAND_DETECT_TIME
        x[_STILL] = -math.inf
        return False

    # ------------------------------------------------------------------ transmit

    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg, timeout=0.0)
        except can.CanError:
            self.send_errors += 1

    def _telemetry(self, context) -> None:
        x = self._state_port.Eval(context)
        T = float(self._thrust_port.Eval(context)[0])
        self._tx_counter = (self._tx_counter + 1) % 16
        self._rate_counter = (self._rate_counter + 1) % 256
        try:
            self._send(self.codec.encode_att_telem(self.node_id, quat_to_rotmat(x[0:4]), min(max(T, 0.0), self._tmax),
                                                   self._tx_counter))  # fmt: skip
            self._send(self.codec.encode_rate_telem(self.node_id, x[4:7], 0, self._rate_counter))
        except ProtocolError as e:
            self.rejects.record(e)

    def _heartbeat(self, context) -> None:
        xd = context.get_discrete_state(self._xd).get_value()
        self._send_heartbeat(context.get_time(), xd[_UP0], NodeMode(int(xd[_MODE])))

    def _send_heartbeat(self, t: float, up0: float, mode: NodeMode) -> None:
        try:
            self._send(self.codec.encode_heartbeat(self.node_id, int(max(0.0, t - up0)), 0, int(mode)))
        except ProtocolError as e:
            self.rejects.record(e)
        self.heartbeat_log.append((t, mode))

    def restart(self) -> None:
        """Emulate a reboot: uptime starts again from 0 at the next update, counters reset."""
        self._restart_pending = True

    # ------------------------------------------------------------------ outputs

    def _calc_q(self, context, output) -> None:
        output.SetFromVector(context.get_discrete_state(self._xd).get_value()[_Q])

    def _calc_t(self, context, output) -> None:
        output.SetAtIndex(0, context.get_discrete_state(self._xd).get_value()[_T])

    def _calc_mode(self, context, output) -> None:
        output.SetAtIndex(0, context.get_discrete_state(self._xd).get_value()[_MODE])
