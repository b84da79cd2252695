"""The plant: payload dynamics (eqs. 1-2, 4-5) and sub-aircraft attitude dynamics (eq. 3)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, ContinuousStateIndex, LeafSystem

from .. import eom
from ..params import Assembly
from ..rotations import quat_derivative_f, quat_to_rotmat, quat_to_rotmat_f, quat_z_axes
from ..state import PAYLOAD_STATE_SIZE, SUB_STATE_SIZE, Q

# Hot path (three derivative evaluations per integration step): the state output ports are Drake's
# own (DeclareStateOutputPort: no Python callback), parameters are cached as floats, and the
# 3-vector math runs on Python floats (eom's scalar specialisations); the n-vector parts stay numpy.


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
        self._l_f = tuple(tuple(r) for r in assembly.l_P.tolist())
        self._M_t_f = tuple(self._M_t.ravel().tolist())
        self._M_t_inv_f = tuple(self._M_t_inv.ravel().tolist())
        self._g = assembly.gravity
        x0 = np.zeros(PAYLOAD_STATE_SIZE)
        x0[3] = 1.0
        if initial_state is not None:
            x0 = np.asarray(initial_state, dtype=float)
        self.DeclareContinuousState(BasicVector(x0))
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
        x = context.get_continuous_state_vector().CopyToVector()
        xl = x.tolist()
        # eqs. (4)-(5) in scalar code
        R9 = quat_to_rotmat_f(xl[3:7])
        subs = self._sub_port.Eval(context).tolist()
        F0, tau0 = eom.wrench_from_sub_attitudes_f(R9, subs, self._thrust_port.Eval(context).tolist(), self._l_f)
        if self._dist_port.HasValue(context):
            d = self._dist_port.Eval(context).tolist()
            d_f, d_tau = d[0:3], d[3:6]
        else:
            d_f = d_tau = None
        if self._stop_port.HasValue(context):  # the stops' couple: an internal torque on the platform
            ts = self._stop_port.Eval(context).tolist()
            tau0 = [tau0[0] + ts[0], tau0[1] + ts[1], tau0[2] + ts[2]]
        w = xl[10:13]
        a_W, alpha_P = eom.payload_accelerations_f(
            self._m_t, self._M_t_f, self._M_t_inv_f, self._g, R9, w, F0, tau0, d_f, d_tau
        )
        derivatives.SetFromVector(np.array([*xl[7:10], *quat_derivative_f(xl[3:7], w), *a_W, *alpha_P]))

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
        self._J_f = tuple(self._J.ravel().tolist())
        self._J_inv_f = tuple(self._J_inv.ravel().tolist())
        x0 = np.array([1.0, 0, 0, 0, 0, 0, 0]) if initial_state is None else np.asarray(initial_state, float)
        self.DeclareContinuousState(BasicVector(x0))
        self._torque_port = self.DeclareVectorInputPort("torque", 3)
        self._dist_port = self.DeclareVectorInputPort("disturbance", 3)
        self._stop_port = self.DeclareVectorInputPort("stop_torque", 3)
        self.DeclareStateOutputPort("sub_state", ContinuousStateIndex(0))

    def DoCalcTimeDerivatives(self, context, derivatives):
        x = context.get_continuous_state_vector().CopyToVector().tolist()
        tau = self._torque_port.Eval(context).tolist()
        if self._stop_port.HasValue(context):
            ts = self._stop_port.Eval(context)
            if ts.any():  # world frame to body: R_WBᵀ τ
                tb = (quat_to_rotmat(np.array(x[0:4])).T @ ts).tolist()
                tau = [tau[0] + tb[0], tau[1] + tb[1], tau[2] + tb[2]]
        d = self._dist_port.Eval(context).tolist() if self._dist_port.HasValue(context) else None
        w = x[4:7]
        alpha = eom.sub_aircraft_angular_acceleration_f(self._J_f, self._J_inv_f, w, tau, d)
        derivatives.SetFromVector(np.array([*quat_derivative_f(x[0:4], w), *alpha]))
