"""The plant: payload dynamics (eqs. 1-2, 4-5) and sub-aircraft attitude dynamics (eq. 3)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, ContinuousStateIndex, LeafSystem

from .. import eom
from ..jit import kernel
from ..params import Assembly
from ..rotations import quat_derivative_f, quat_to_rotmat, quat_to_rotmat_f, quat_z_axes
from ..state import PAYLOAD_STATE_SIZE, SUB_STATE_SIZE, Q

# Hot path (three derivative evaluations per integration step): the state output ports are Drake's
# own (DeclareStateOutputPort: no Python callback), and each derivative is one compiled kernel (below) over
# eom's scalar specialisations, the same functions Python calls: one Python callback, its port reads and
# one kernel call per evaluation. An optional input that is not connected enters as zeros (x + 0.0 == x).


@kernel
def payload_derivatives(
    x: np.ndarray,
    subs: np.ndarray,
    thrust: np.ndarray,
    d: np.ndarray,
    ts: np.ndarray,
    m_t: float,
    M_t: np.ndarray,
    M_t_inv: np.ndarray,
    g: float,
    l_P: np.ndarray,
) -> np.ndarray:
    """ẋ (13) of :class:`PayloadDynamics` (compiled): eqs. (4)-(5) from the sub-aircraft states (7n) and thrusts
    (n, N), the disturbance d_0 (6) and the stops' couple on the platform (3, F1) added to τ_0, then eq. (1).
    ``M_t``, ``M_t_inv`` row-major (9); ``l_P`` [n, 3], m."""
    q = (x[3], x[4], x[5], x[6])
    w = (x[10], x[11], x[12])
    R9 = quat_to_rotmat_f(q)
    F0, tau0 = eom.wrench_from_sub_attitudes_f(R9, subs, thrust, l_P)
    tau0 = (tau0[0] + ts[0], tau0[1] + ts[1], tau0[2] + ts[2])
    a_W, alpha_P = eom.payload_accelerations_f(
        m_t, eom.rows9(M_t), eom.rows9(M_t_inv), g, R9, w, F0, tau0, (d[0], d[1], d[2]), (d[3], d[4], d[5])
    )
    qd = quat_derivative_f(q, w)
    out = np.empty(13)
    out[0], out[1], out[2] = x[7], x[8], x[9]
    out[3], out[4], out[5], out[6] = qd
    out[7], out[8], out[9] = a_W
    out[10], out[11], out[12] = alpha_P
    return out


@kernel
def sub_attitude_derivatives(x: np.ndarray, tau: np.ndarray, ts: np.ndarray, d: np.ndarray, J: np.ndarray,
                             J_inv: np.ndarray) -> np.ndarray:  # fmt: skip
    """ẋ (7) of :class:`SubAircraftAttitudeDynamics` (compiled): eq. (3) with the body torque ``tau`` (3, N·m),
    the stop's couple ``ts`` (3, N·m, world: R_WBᵀ ts is added) and the disturbance ``d`` (3, rad/s²);
    ``J``, ``J_inv`` row-major (9)."""
    q = (x[0], x[1], x[2], x[3])
    w = (x[4], x[5], x[6])
    t = (tau[0], tau[1], tau[2])
    if ts[0] != 0.0 or ts[1] != 0.0 or ts[2] != 0.0:  # world frame to body: R_WBᵀ τ
        r = quat_to_rotmat_f(q)
        t = (
            t[0] + (r[0] * ts[0] + r[3] * ts[1] + r[6] * ts[2]),
            t[1] + (r[1] * ts[0] + r[4] * ts[1] + r[7] * ts[2]),
            t[2] + (r[2] * ts[0] + r[5] * ts[1] + r[8] * ts[2]),
        )
    alpha = eom.sub_aircraft_angular_acceleration_f(eom.rows9(J), eom.rows9(J_inv), w, t, (d[0], d[1], d[2]))
    qd = quat_derivative_f(q, w)
    out = np.empty(7)
    out[0], out[1], out[2], out[3] = qd
    out[4], out[5], out[6] = alpha
    return out


class PayloadDynamics(LeafSystem):
    """Rigid-body dynamics of the AVA's slowly varying part, eqs. (1)-(2) with (4)-(5).

    .. pydrake_system::

        name: PayloadDynamics
        input_ports:
        - sub_states
        - thrust
        - disturbance_wrench (optional)
        - platform_stop_torque (optional)
        output_ports:
        - payload_state
        - applied_wrench
        - joint_tilt
        - joint_at_limit

    Continuous state (13): ``payload_state`` (see ``ava_drake.state``): the AVA COM
    position and velocity in world ENU, the payload attitude R_WP as a quaternion,
    and w_WP_P. The sub-aircraft push through their joints: each thrust T_i acts along
    its own current body z-axis R_i e3 (eq. 4), summed by N into u_0 (eq. 5).

    Input ports:
      - ``sub_states`` (7n): each sub-aircraft's ``sub_state`` (only q_WB is read), required.
      - ``thrust`` (n): T_i, N, the thrust each sub-aircraft applies, >= 0, required.
      - ``disturbance_wrench`` (6): d_0 = (f_W in N, world; tau_P in N·m, F1), optional
        (zero when unconnected).
      - ``platform_stop_torque`` (3): the joint stops' couple on the platform, −Σ τ_i, N·m, F1
        (:class:`~ava_drake.systems.joint_stops.JointStops`), optional (zero when unconnected).

    Output ports:
      - ``payload_state`` (13): the continuous state.
      - ``applied_wrench`` (6): u_0 = N Y (F_0 in N, tau_0 in N·m, F1), eq. (5).
      - ``joint_tilt`` (n): rad, each sub-aircraft's thrust axis from the platform normal.
      - ``joint_at_limit`` (n): 1 where that tilt is past the joint's cone (the stop is hit), else 0.
    """

    def __init__(self, assembly: Assembly, initial_state: np.ndarray | None = None):
        super().__init__()
        self.assembly = assembly
        self._cos_cone = np.cos([sb.cone_half_angle for sb in assembly.subs])
        n = assembly.n
        self._n = n
        self._N = assembly.N.copy()
        self._m_t = assembly.m_t
        self._M_t = assembly.M_t.copy()
        self._M_t_inv = assembly.M_t_inv.copy()
        self._l_P = np.ascontiguousarray(assembly.l_P, dtype=float)  # m, [n, 3]
        self._M_t_rows = np.ascontiguousarray(self._M_t.ravel())  # kg·m², row-major
        self._M_t_inv_rows = np.ascontiguousarray(self._M_t_inv.ravel())
        self._g = float(assembly.gravity)  # m/s²
        self._zeros6, self._zeros3 = np.zeros(6), np.zeros(3)  # an unconnected optional input (never written)
        x0 = np.zeros(PAYLOAD_STATE_SIZE)
        x0[3] = 1.0
        if initial_state is not None:
            x0 = np.asarray(initial_state, dtype=float)
        self.DeclareContinuousState(BasicVector(x0))
        # load (or compile) the kernel now, at build time, not inside the first simulated step
        payload_derivatives(x0.copy(), np.tile([1.0, 0, 0, 0, 0, 0, 0], n), np.zeros(n), self._zeros6, self._zeros3,
                            self._m_t, self._M_t_rows, self._M_t_inv_rows, self._g, self._l_P)  # fmt: skip
        self._sub_port = self.DeclareVectorInputPort("sub_states", SUB_STATE_SIZE * n)
        self._thrust_port = self.DeclareVectorInputPort("thrust", n)
        self._dist_port = self.DeclareVectorInputPort("disturbance_wrench", 6)
        self._stop_port = self.DeclareVectorInputPort("platform_stop_torque", 3)
        self.DeclareStateOutputPort("payload_state", ContinuousStateIndex(0))
        self.DeclareVectorOutputPort("applied_wrench", 6, self._calc_wrench)
        self.DeclareVectorOutputPort("joint_tilt", n, lambda c, o: o.SetFromVector(np.arccos(self._cos_tilt(c))))
        self.DeclareVectorOutputPort(
            "joint_at_limit", n, lambda c, o: o.SetFromVector((self._cos_tilt(c) < self._cos_cone).astype(float))
        )

    def _cos_tilt(self, context) -> np.ndarray:
        """cos of each thrust axis' angle from the platform normal (n)."""
        subs = self._sub_port.Eval(context).reshape(self._n, SUB_STATE_SIZE)
        n_W = quat_to_rotmat(context.get_continuous_state_vector().CopyToVector()[Q])[:, 2]
        return np.clip(quat_z_axes(subs[:, 0:4]) @ n_W, -1.0, 1.0)

    def _wrench(self, context, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        subs = self._sub_port.Eval(context).reshape(self._n, SUB_STATE_SIZE)
        thrust = self._thrust_port.Eval(context)
        R_WP = quat_to_rotmat(x[Q])
        Y = eom.thrust_vectors_P(R_WP, quat_z_axes(subs[:, 0:4]), thrust)
        F0, tau0 = eom.wrench_from_thrust_vectors(self._N, Y)
        return R_WP, np.concatenate([F0, tau0])

    def DoCalcTimeDerivatives(self, context, derivatives):
        d = self._dist_port.Eval(context) if self._dist_port.HasValue(context) else self._zeros6
        # the stops' couple: an internal torque on the platform
        ts = self._stop_port.Eval(context) if self._stop_port.HasValue(context) else self._zeros3
        derivatives.SetFromVector(
            payload_derivatives(
                context.get_continuous_state_vector().CopyToVector(), self._sub_port.Eval(context),
                self._thrust_port.Eval(context), d, ts, self._m_t, self._M_t_rows, self._M_t_inv_rows, self._g,
                self._l_P,
            )
        )  # fmt: skip

    def _calc_wrench(self, context, output):
        x = context.get_continuous_state_vector().CopyToVector()
        output.SetFromVector(self._wrench(context, x)[1])


class SubAircraftAttitudeDynamics(LeafSystem):
    """Attitude dynamics of sub-aircraft i about its joint (its COM), eq. (3).

    .. pydrake_system::

        name: SubAircraftAttitudeDynamics
        input_ports:
        - torque
        - disturbance (optional)
        - stop_torque (optional)
        output_ports:
        - sub_state

    Continuous state (7): ``sub_state``: q_WB (w, x, y, z) and w_WB_B (rad/s). Inside its cone the
    joint transmits no torque, so the payload's motion does not enter (Remark 1); at the cone the
    stop's couple does (``stop_torque``).

    Input ports:
      - ``torque`` (3): tau_i, N·m, body frame FLU, required.
      - ``disturbance`` (3): d_i, rad/s², body frame, optional (zero when unconnected).
      - ``stop_torque`` (3): the joint stop's couple on this quadrotor, N·m, world frame
        (:class:`~ava_drake.systems.joint_stops.JointStops`), optional (zero when unconnected).

    Output ports:
      - ``sub_state`` (7): the continuous state.
    """

    def __init__(self, assembly: Assembly, index: int, initial_state: np.ndarray | None = None):
        super().__init__()
        sub = assembly.subs[index]
        self.index = index
        self._J = sub.inertia.copy()
        self._J_inv = np.linalg.inv(self._J)
        self._J_rows = np.ascontiguousarray(self._J.ravel())  # kg·m², row-major
        self._J_inv_rows = np.ascontiguousarray(self._J_inv.ravel())
        self._zeros3 = np.zeros(3)  # an unconnected optional input (never written)
        x0 = np.array([1.0, 0, 0, 0, 0, 0, 0]) if initial_state is None else np.asarray(initial_state, float)
        self.DeclareContinuousState(BasicVector(x0))
        # load (or compile) the kernel now, at build time, not inside the first simulated step
        sub_attitude_derivatives(x0.copy(), self._zeros3, self._zeros3, self._zeros3, self._J_rows, self._J_inv_rows)
        self._torque_port = self.DeclareVectorInputPort("torque", 3)
        self._dist_port = self.DeclareVectorInputPort("disturbance", 3)
        self._stop_port = self.DeclareVectorInputPort("stop_torque", 3)
        self.DeclareStateOutputPort("sub_state", ContinuousStateIndex(0))

    def DoCalcTimeDerivatives(self, context, derivatives):
        ts = self._stop_port.Eval(context) if self._stop_port.HasValue(context) else self._zeros3
        d = self._dist_port.Eval(context) if self._dist_port.HasValue(context) else self._zeros3
        derivatives.SetFromVector(
            sub_attitude_derivatives(
                context.get_continuous_state_vector().CopyToVector(),
                self._torque_port.Eval(context),
                ts,
                d,
                self._J_rows,
                self._J_inv_rows,
            )
        )
