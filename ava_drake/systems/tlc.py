"""The paper's geometric trajectory-linearization controller (TLC), eqs. (17)-(25)."""

from __future__ import annotations

import time

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..params import Assembly
from ..rotations import cross3, quat_to_rotmat, vee
from ..state import PAYLOAD_STATE_SIZE, REF_A, REF_ALPHA, REF_P, REF_Q, REF_V, REF_W, REFERENCE_SIZE, P, Q, V, W
from .statistics import declare_statistics, next_statistics

_WRENCH, _INT_R, _INT_P = slice(0, 6), slice(6, 9), slice(9, 12)
_STATE_SIZE = 12


class TlcController(LeafSystem):
    """Payload controller: geometric TLC on SO(3) plus the position law, discrete.

    .. pydrake_system::

        name: TlcController
        input_ports:
        - payload_state
        - reference
        - allocation_saturated (optional)
        output_ports:
        - wrench_command
        - angular_velocity_command
        - controller_statistics

    At each period (``tlc.period`` of the assembly), from the measured payload state and
    the reference:

    - outer attitude loop: ``w̄_0 = R_0ᵀ R_d w_d`` (eq. 17), ``e_R = ½(R_dᵀR_0 − R_0ᵀR_d)^∨``,
      ``w̃_0 = −K_I1 ∫e_R − K_P1 e_R`` (eq. 19), ``w_0d = w̄_0 + w̃_0`` (eq. 20, DESIGN §3);
    - inner loop: ``τ_0d = M_t ẇ_0d + ŵ_0d M_t w_0d − K_2 (w_0 − w_0d)`` (eqs. 21-23), with
      ``ẇ_0d`` differentiated analytically: d/dt(R_0ᵀR_d w_d) = −w_0 × w̄_0 + R_0ᵀR_d α_d, and
      ė_R = ½(tr(R_0ᵀR_d) I − R_0ᵀR_d)(w_0 − w̄_0) (no pseudo-differentiator needed);
    - position (eq. 25 in z-up): ``F_0d = m_t R_0ᵀ(p̈_d − K_3 ė_p − K_4 e_p − K_i ∫e_p + g e3)``.

    Gains are "PD-spectral" (DESIGN §4): K_P1 = 2ζ₁ω₁, K_I1 = ω₁², K_2 = M_t ω₂; the
    position poles are (s + ω_i)(s² + 2ζ₃ω₃ s + ω₃²). ``w_0d`` is limited per axis to
    ``angular_rate_limit``. Anti-windup: both integrals are clamped (limits sized in the assembly file); an axis of
    ∫e_R stops integrating while its w_0d is clipped, and both integrals stop while the allocator reports that
    the limits keep the wrench from being met (``allocation_saturated``). The model (m_t, M_t) is the
    controller's own copy of the assembly, which may differ from the plant's.

    Input ports:
      - ``payload_state`` (13): measured payload state (``ava_drake.state``), required.
      - ``reference`` (19): desired motion (``ava_drake.state``), required.
      - ``allocation_saturated`` (1): 1 while the allocator cannot meet the wrench within the limits (read at each
        update, for the held wrench), optional (0).

    Output ports:
      - ``wrench_command`` (6): u_0d = (F_0d in N, tau_0d in N·m), both in F1, held between updates.
      - ``angular_velocity_command`` (3): w_0d, rad/s, F1 (computed from the held state and inputs).
      - ``controller_statistics`` (10): periodic updates so far and the wall time (s) of the latest
        (``ava_drake.systems.statistics``; no QP, so its QP fields are 0).

    State (discrete, in the Context): the held wrench, ∫e_R (rad·s), ∫e_p (m·s); the statistics.
    """

    def __init__(self, assembly: Assembly):
        super().__init__()
        g = assembly.tlc
        self.assembly = assembly
        self._dt = g.period
        self.period = g.period  # s, of the periodic update
        self._m_t = assembly.m_t
        self._M_t = assembly.M_t.copy()
        self._grav = assembly.gravity
        self._K_P1, self._K_I1 = g.K_P1, g.K_I1
        self._K2 = assembly.M_t * g.omega_att_inner
        a, w3, z3 = g.omega_pos_integral, g.omega_pos, g.zeta_pos
        self._K3 = 2 * z3 * w3 + a
        self._K4 = w3 * w3 + 2 * z3 * w3 * a
        self._Ki = a * w3 * w3
        self._int_R_lim = g.attitude_integral_limit
        self._int_p_lim = g.position_integral_limit
        self._w_lim = g.angular_rate_limit
        self._xd = self.DeclareDiscreteState(BasicVector(np.zeros(_STATE_SIZE)))
        self._stats = declare_statistics(self)  # steps and wall time per update, in the Context
        self._state_port = self.DeclareVectorInputPort("payload_state", PAYLOAD_STATE_SIZE)
        self._ref_port = self.DeclareVectorInputPort("reference", REFERENCE_SIZE)
        self._sat_port = self.DeclareVectorInputPort("allocation_saturated", 1)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        # At initialization, hold the first command (integrals untouched) so that nothing
        # downstream ever sees an all-zero wrench before the first periodic update.
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclareVectorOutputPort(
            "wrench_command", 6, self._calc_wrench, prerequisites_of_calc={self.discrete_state_ticket(self._xd)}
        )
        self.DeclareVectorOutputPort("angular_velocity_command", 3, self._calc_w0d)

    def compute(
        self, x: np.ndarray, ref: np.ndarray, int_R: np.ndarray, int_p: np.ndarray, dt: float, saturated: bool = False
    ):
        """One control step; returns (wrench, w_0d, new ∫e_R, new ∫e_p). Pure function.

        ``saturated``: the allocator could not meet the last wrench within the limits; no integral grows.

        Names (``docs/glossary.md``): ``R_WP`` = R_0, ``w_WP_P`` = w_0 (rad/s, F1), ``R_WD`` = R_d,
        ``w_WD_D`` = w_d and ``alpha_WD_D`` = α_d (desired frame D), ``R_PD`` = R_0ᵀR_d,
        ``w_WD_P`` = w̄_0 (eq. 17), ``w_tilde`` = w̃_0 (eq. 19), ``w_WP_P_cmd`` = w_0d (eq. 20),
        ``alpha_WP_P_cmd`` = ẇ_0d, ``f_C_P`` = F_0d (N) and ``tau_C_P`` = τ_0d (N·m) on the AVA at
        its COM C, in F1; ``e_p``, ``e_v`` (world, m and m/s) and ``e_R`` as in the paper.
        """
        R_WP = quat_to_rotmat(x[Q])
        w_WP_P = x[W]
        R_WD = quat_to_rotmat(ref[REF_Q])
        w_WD_D, alpha_WD_D = ref[REF_W], ref[REF_ALPHA]
        # --- position, eq. (25) in z-up
        e_p = x[P] - ref[REF_P]  # p_WC_W − p_d
        e_v = x[V] - ref[REF_V]  # v_WC_W − v_d
        if not saturated:
            int_p = np.clip(int_p + e_p * dt, -self._int_p_lim, self._int_p_lim)
        a_WC_W_cmd = ref[REF_A] - self._K3 * e_v - self._K4 * e_p - self._Ki * int_p
        a_WC_W_cmd[2] += self._grav
        f_C_P = self._m_t * (R_WP.T @ a_WC_W_cmd)
        # --- attitude outer loop, eqs. (17)-(20)
        R_PD = R_WP.T @ R_WD  # R_0ᵀ R_d
        R_DP = R_PD.T
        e_R = 0.5 * vee(R_DP - R_DP.T)
        w_WD_P = R_PD @ w_WD_D  # w̄_0
        # conditional integration: an axis whose w_0d (with the integral so far) is clipped holds its integral
        grow = np.abs(w_WD_P - self._K_I1 * int_R - self._K_P1 * e_R) < self._w_lim
        if not saturated and grow.any():
            int_R = np.where(grow, np.clip(int_R + e_R * dt, -self._int_R_lim, self._int_R_lim), int_R)
        w_tilde = -self._K_I1 * int_R - self._K_P1 * e_R
        w_WP_P_cmd = np.clip(w_WD_P + w_tilde, -self._w_lim, self._w_lim)  # w_0d
        # analytic derivative of w_0d (in F1)
        w_WD_P_dot = -cross3(w_WP_P, w_WD_P) + R_PD @ alpha_WD_D
        e_R_dot = 0.5 * (np.trace(R_PD) * np.eye(3) - R_PD) @ (w_WP_P - w_WD_P)
        w_tilde_dot = -self._K_I1 * e_R - self._K_P1 * e_R_dot
        alpha_WP_P_cmd = np.where(np.abs(w_WD_P + w_tilde) < self._w_lim, w_WD_P_dot + w_tilde_dot, 0.0)
        # --- inner loop, eqs. (21)-(23)
        tau_C_P = (
            self._M_t @ alpha_WP_P_cmd + cross3(w_WP_P_cmd, self._M_t @ w_WP_P_cmd) - self._K2 @ (w_WP_P - w_WP_P_cmd)
        )
        return np.concatenate([f_C_P, tau_C_P]), w_WP_P_cmd, int_R, int_p

    def _initialize(self, context, discrete_state):
        self._step(context, discrete_state, 0.0)

    def _update(self, context, discrete_state):
        tic = time.perf_counter()
        self._step(context, discrete_state, self._dt)
        previous = context.get_discrete_state(self._stats).get_value()
        discrete_state.get_mutable_vector(self._stats).SetFromVector(
            next_statistics(previous, time.perf_counter() - tic)
        )

    def _step(self, context, discrete_state, dt: float):
        s = context.get_discrete_state(self._xd).get_value().copy()
        sat = self._sat_port.HasValue(context) and self._sat_port.Eval(context)[0] > 0.5
        wrench, _, int_R, int_p = self.compute(
            self._state_port.Eval(context), self._ref_port.Eval(context), s[_INT_R], s[_INT_P], dt, sat
        )
        s[_WRENCH] = wrench
        s[_INT_R] = int_R
        s[_INT_P] = int_p
        discrete_state.get_mutable_vector(self._xd).SetFromVector(s)

    def _calc_wrench(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._xd).get_value()[_WRENCH])

    def _calc_w0d(self, context, output):
        s = context.get_discrete_state(self._xd).get_value()
        _, w_0d, _, _ = self.compute(
            self._state_port.Eval(context), self._ref_port.Eval(context), s[_INT_R], s[_INT_P], 0.0
        )
        output.SetFromVector(w_0d)
