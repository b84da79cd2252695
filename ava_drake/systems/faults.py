"""Which sub-aircraft are available, and the safe mode when the rest cannot control all 6 DoF."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..params import Assembly
from ..rotations import quat_to_rotmat, rotmat_to_quat, rotmat_to_rpy, rpy_to_rotmat
from ..state import PAYLOAD_STATE_SIZE, REFERENCE_SIZE, P, Q, V

# What a PX4 node does when its setpoints stop (offboard loss, DESIGN.md §5; the SIL's NodeEmulator does the same):
HOLD_THRUST_FRACTION = 1.0  # of its hover share m_t g / n, level, until COM_OF_LOSS_T
# after COM_OF_LOSS_T: a controlled descent at MPC_LAND_SPEED on the node's own vertical-speed estimate, whose
# steady thrust is the hover share again (hardware_interface.node: the thrust around it follows the speed error)
FAILSAFE_THRUST_FRACTION = 1.0
COM_OF_LOSS_T = 1.0  # s, PX4's offboard-loss timeout before the failsafe action
MPC_LAND_SPEED = 0.7  # m/s, PX4's landing descent speed
LAND_DETECT_SPEED = 0.1  # m/s: |v_z| below this, below LAND_DETECT_HEIGHT, ...
LAND_DETECT_HEIGHT = 0.3  # m above home (the node's own altitude estimate)
LAND_DETECT_TIME = 1.0  # s: ... for this long, after descending, is a landing (then the node disarms)
DESCENT_GAIN = 2.0  # 1/s: the failsafe descent's vertical-speed loop


def descent_thrust_fraction(vz: float | np.ndarray, gravity: float = 9.81) -> float | np.ndarray:
    """The failsafe descent's thrust, as a fraction of the hover share, at vertical speed ``vz`` (m/s, up):
    ``1 + K (−MPC_LAND_SPEED − v_z) / g`` within [0.5, 1.5], K = ``DESCENT_GAIN``. The node flies it on its own
    vertical-speed estimate; the central's :class:`FailureMonitor` predicts it from the measured state."""
    return np.clip(1.0 + DESCENT_GAIN * (-MPC_LAND_SPEED - np.asarray(vz, dtype=float)) / gravity, 0.5, 1.5)


class FailureMonitor(LeafSystem):
    """Availability of each sub-aircraft as the controller side learns it: the scenario's failure
    times plus their detection delays (simulation), and, when connected, the CAN bridge's
    ``link_health`` (a node whose telemetry has gone stale is lost).

    .. pydrake_system::

        name: FailureMonitor
        input_ports:
        - link_health (optional)
        output_ports:
        - sub_available
        - held_thrust

    A node not heard from yet is given ``link_grace`` seconds from the start before it counts as
    lost (the bridge reports 0 until its first telemetry frame arrives). The output follows the
    link: a node whose telemetry comes back is used again.

    A node that lost its link still flies: PX4 holds it level at its hover share of the thrust,
    then after ``COM_OF_LOSS_T`` descends at ``MPC_LAND_SPEED``, at about the same thrust. ``held_thrust``
    reports that expected thrust
    (the allocators command the same to the node, in case it still hears them, and take its
    wrench off the others' task); a motor failure holds nothing.

    Input ports:
      - ``link_health`` (n): 1 while a node's telemetry is fresh, 0 once stale; optional (all 1).
      - ``payload_state`` (13): the measured payload state, optional: with it, a node in its failsafe descent
        is predicted to hold :func:`descent_thrust_fraction` of its share at the measured v_z (else the share).

    Output ports:
      - ``sub_available`` (n): 1 while a sub-aircraft is believed to work, 0 once its loss is detected.
      - ``held_thrust`` (n): N, the thrust a link-lost node is expected to hold (level, world), else 0.
    """

    def __init__(self, assembly: Assembly, failures: tuple = (), link_grace: float = 0.5, link_timeout: float = 0.1):
        super().__init__()
        n = assembly.n
        ids = [s.node_id for s in assembly.subs]
        self._detect = np.full(n, np.inf)
        for f in failures:
            self._detect[ids.index(f.node_id)] = f.time + f.detection_delay
        self._grace = float(link_grace)  # s
        self._timeout = float(link_timeout)  # s, the bridge's telemetry timeout (a loss is seen this late)
        self._hover = assembly.m_t * assembly.gravity / n  # N
        self._g = assembly.gravity
        self._link = self.DeclareVectorInputPort("link_health", n)
        self._x = self.DeclareVectorInputPort("payload_state", PAYLOAD_STATE_SIZE)
        self._lost_since = self.DeclareDiscreteState(BasicVector(np.full(n, np.inf)))  # s, link loss seen
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / 256.0, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "sub_available", n, self._calc, prerequisites_of_calc={self.time_ticket(), self.all_input_ports_ticket()}
        )
        self.DeclareVectorOutputPort(
            "held_thrust", n, self._calc_held, prerequisites_of_calc={self.time_ticket(), self.all_input_ports_ticket()}
        )

    def _link_lost(self, context) -> np.ndarray:
        if not self._link.HasValue(context) or context.get_time() < self._grace:
            return np.zeros(self._detect.shape, dtype=bool)
        return self._link.Eval(context) <= 0.5

    def _update(self, context, discrete_state) -> None:
        since = context.get_discrete_state(self._lost_since).get_value().copy()
        lost = self._link_lost(context)
        since[~lost] = np.inf
        since[lost & ~np.isfinite(since)] = context.get_time()
        discrete_state.get_mutable_vector(self._lost_since).SetFromVector(since)

    def _calc(self, context, output) -> None:
        output.SetFromVector(((context.get_time() < self._detect) & ~self._link_lost(context)).astype(float))

    def _calc_held(self, context, output) -> None:
        t = context.get_time()
        since = context.get_discrete_state(self._lost_since).get_value()
        # PX4 counts COM_OF_LOSS_T from its last setpoint, about one bridge timeout before the loss was seen
        descent = (
            descent_thrust_fraction(self._x.Eval(context)[V][2], self._g)
            if self._x.HasValue(context)
            else FAILSAFE_THRUST_FRACTION
        )
        fraction = np.where(t - since > COM_OF_LOSS_T - self._timeout, descent, HOLD_THRUST_FRACTION)
        holding = self._link_lost(context) & (t < self._detect)  # a motor failure holds nothing
        output.SetFromVector(np.where(holding, fraction * self._hover, 0.0))


def full_rank(assembly: Assembly, available: np.ndarray) -> bool:
    """Whether the available sub-aircraft still give rank(N) = 6 (full 6-DoF control)."""
    mask = np.repeat(np.asarray(available) > 0.5, 3)
    return bool(np.linalg.matrix_rank(assembly.N[:, mask], tol=1e-9) == 6) if mask.any() else False


class SafeModeReference(LeafSystem):
    """Passes the reference through while 6-DoF control remains; otherwise a controlled descent.

    .. pydrake_system::

        name: SafeModeReference
        input_ports:
        - reference
        - sub_available
        - payload_state
        output_ports:
        - reference
        - safe_mode

    Once the available sub-aircraft leave rank(N) < 6, the reference latches the measured position
    and heading and descends at ``descent_rate`` (m/s) to ``floor`` (m), level; the allocator gives
    the least-squares wrench. The mode is latched (no return once engaged).

    What it can and cannot do: with n = 3 and one lost, the torque about the line through the two
    remaining joints (at h from the COM) is h·F·n, and any thrust inside the joint cones has
    F·n > 0, so no allocation can stop the platform rotating about that line while it carries any
    weight (measured on the prototype: the rate grows monotonically and the run stops with
    ``ANGULAR_RATE_RUNAWAY`` about 1 s after the loss). The mode matters where rank drops but a
    slow descent is still within reach; tolerating a loss needs a margin after it
    (:func:`ava_drake.limits.control_margin`).

    Input ports:
      - ``reference`` (19): the mission reference, required.
      - ``sub_available`` (n): from :class:`FailureMonitor`, required.
      - ``payload_state`` (13): measured, required.

    Output ports:
      - ``reference`` (19): the reference the controller follows.
      - ``safe_mode`` (1): 1 once engaged.
    """

    def __init__(self, assembly: Assembly, descent_rate: float = 0.3, floor: float = 0.3):
        super().__init__()
        self.assembly = assembly
        self.rate, self.floor = descent_rate, floor
        # [engaged, t0, x0, y0, z0, yaw0]
        self._xd = self.DeclareDiscreteState(BasicVector(np.zeros(6)))
        self._ref = self.DeclareVectorInputPort("reference", REFERENCE_SIZE)
        self._avail = self.DeclareVectorInputPort("sub_available", assembly.n)
        self._state = self.DeclareVectorInputPort("payload_state", PAYLOAD_STATE_SIZE)
        self.DeclarePeriodicDiscreteUpdateEvent(assembly.tlc.period, 0.0, self._update)
        self.DeclareVectorOutputPort("reference", REFERENCE_SIZE, self._calc_ref)
        self.DeclareVectorOutputPort("safe_mode", 1, lambda c, o: o.SetAtIndex(0, c.get_discrete_state(self._xd)[0]))
        self.engaged_at: float | None = None

    def _update(self, context, discrete_state) -> None:
        x = context.get_discrete_state(self._xd).get_value()
        if x[0] > 0.5 or full_rank(self.assembly, self._avail.Eval(context)):
            return
        s = self._state.Eval(context)
        yaw = rotmat_to_rpy(quat_to_rotmat(s[Q]))[2]
        self.engaged_at = context.get_time()
        discrete_state.get_mutable_vector(self._xd).SetFromVector([1.0, context.get_time(), *s[P], yaw])

    def _calc_ref(self, context, output) -> None:
        x = context.get_discrete_state(self._xd).get_value()
        if x[0] < 0.5:
            output.SetFromVector(self._ref.Eval(context))
            return
        t = context.get_time() - x[1]
        z = max(self.floor, x[4] - self.rate * t)
        vz = -self.rate if z > self.floor else 0.0
        ref = np.zeros(REFERENCE_SIZE)
        ref[0:3] = [x[2], x[3], z]
        ref[5] = vz
        ref[9:13] = rotmat_to_quat(rpy_to_rotmat(np.array([0.0, 0.0, x[5]])))
        output.SetFromVector(ref)
