"""An emulated PX4 sub-aircraft behind a bus node: decodes setpoints, publishes telemetry and heartbeat,
and on setpoint loss behaves as PX4 offboard does."""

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
    raised), and holds the newest one for the PX4 attitude controller. As PX4
    offboard mode does on setpoint loss (``DESIGN.md`` §5): after ``hold_after`` seconds
    without a new setpoint it holds level at its heading with the hover thrust (HOLD); after
    ``COM_OF_LOSS_T`` = ``failsafe_after`` seconds it enters FAILSAFE, our ``COM_OBL_RC_ACT``: a controlled
    descent, level at its heading, at ``MPC_LAND_SPEED`` (0.7 m/s) on its own vertical-speed estimate
    (``vertical_estimate``; thrust = hover share · (1 + K (v_d − v_z)/g), K = 2 /s, within 0.5-1.5 × hover), so
    the assembly comes down at 0.7 m/s if every node is in failsafe; then land detection (below 0.3 m above
    home with |v_z| < 0.1 m/s for 1 s: still alone is not enough, since the others can hold the platform up)
    and DISARMED: thrust 0. A new setpoint returns it to OFFBOARD from HOLD or FAILSAFE,
    not from DISARMED. ``ARM_MODE`` from the central sets DISARMED (thrust 0: disarm, kill) or ARMED; a node
    starts in ``initial_mode`` (ARMED by default: the SIL's scenarios start in the air), and ignores setpoints
    (counted) while DISARMED. The mode timers run on simulation time, so the test can assert them. It
    publishes ATT_TELEM and RATE_TELEM every ``telemetry_period`` and HEARTBEAT at 1 Hz
    (uptime since its (re)start: :meth:`restart`, or ``restart_times``, makes it go backwards).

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
    ):
        super().__init__()
        self.index = index
        sub = assembly.subs[index]
        self.node_id = sub.node_id
        self.bus = bus
        self.codec = codec or Codec(assembly, role="node")
        self.hold_after = 3.0 * period if hold_after is None else hold_after  # s: "a few missed periods"
        self.failsafe_after = failsafe_after
        self.hover = assembly.m_t * assembly.gravity / assembly.n if hover_thrust is None else hover_thrust
        self._tmax = sub.thrust_max
        self._g = assembly.gravity
        self.rejects = RejectCounter()
        self.counters = CounterTracker(16)
        self.received = 0
        self.ignored = 0
        self.mode_log: list[tuple[float, NodeMode]] = []  # (simulation time, new mode)
        x0 = np.zeros(_SIZE)
        x0[_Q] = [1.0, 0, 0, 0]
        x0[_T] = self.hover
        x0[_MODE] = NodeMode(initial_mode)
        x0[_TLAST] = -math.inf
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
        new = mode
        if arm is not None:  # the central's ARM_MODE: disarm (kill) or arm
            if int(arm.mode) == NodeMode.DISARMED:
                new = NodeMode.DISARMED
            elif mode == NodeMode.DISARMED:
                new = NodeMode.ARMED
                x[_TLAST] = t  # the offboard-loss timers start from arming
        if new == NodeMode.DISARMED:
            if sp is not None:
                self.ignored_disarmed += 1
            x[_T] = 0.0
        elif sp is not None:
            x[_Q] = rotmat_to_quat(sp.R_WB_d)
            x[_T] = min(max(sp.thrust, 0.0), self._tmax)
            x[_TLAST] = t
            x[_STILL] = -math.inf
            new = NodeMode.OFFBOARD
        else:
            age = t - x[_TLAST]
            if new == NodeMode.OFFBOARD and age > self.hold_after:
                new = NodeMode.HOLD
            if new in (NodeMode.OFFBOARD, NodeMode.HOLD) and age > self.failsafe_after:
                new = NodeMode.FAILSAFE
            if new != mode and new in (NodeMode.HOLD, NodeMode.FAILSAFE):
                # level at the current heading
                q = self._state_port.Eval(context)[0:4]
                yaw = rotmat_to_rpy(quat_to_rotmat(q))[2]
                x[_Q] = rotmat_to_quat(rpy_to_rotmat(np.array([0.0, 0.0, yaw])))
                x[_T] = self.hover * HOLD_THRUST_FRACTION
            if new == NodeMode.FAILSAFE:
                new = self._descend(context, t, x)
        if new != mode:
            self.mode_log.append((t, new))
        x[_MODE] = float(new)
        discrete_state.get_mutable_vector(self._xd).SetFromVector(x)

    def _descend(self, context, t: float, x: np.ndarray) -> NodeMode:
        """The failsafe descent's thrust into ``x``, and the mode after land detection (FAILSAFE or DISARMED)."""
        if not self._vz_port.HasValue(context):
            x[_T] = self.hover
            return NodeMode.FAILSAFE
        height, vz = self._vz_port.Eval(context).tolist()
        x[_T] = self.hover * float(descent_thrust_fraction(vz, self._g))
        if abs(vz) < LAND_DETECT_SPEED and height < LAND_DETECT_HEIGHT:
            if x[_STILL] == -math.inf:
                x[_STILL] = t
            if t - x[_STILL] >= LAND_DETECT_TIME:
                x[_T] = 0.0
                return NodeMode.DISARMED
        else:
            x[_STILL] = -math.inf
        return NodeMode.FAILSAFE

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
        uptime = int(max(0.0, context.get_time() - xd[_UP0]))
        try:
            self._send(self.codec.encode_heartbeat(self.node_id, uptime, 0, int(xd[_MODE])))
        except ProtocolError as e:
            self.rejects.record(e)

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
