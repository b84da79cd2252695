"""The paper's geometric trajectory-linearization controller (TLC), eqs. (17)-(25)."""

from __future__ import annotations

import time

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..eom import mv9, rows9
from ..jit import kernel, readonly
from ..params import Assembly
from ..rotations import quat_to_rotmat_f
from ..state import PAYLOAD_STATE_SIZE, REF_A, REF_ALPHA, REF_P, REF_Q, REF_V, REF_W, REFERENCE_SIZE
from .statistics import declare_statistics, next_statistics

_WRENCH, _INT_R, _INT_P = slice(0, 6), slice(6, 9), slice(9, 12)
_STATE_SIZE = 12


# the reference's layout as integers for the kernel (ava_drake.state's slices start there)
_REF_P, _REF_V, _REF_A, _REF_Q, _REF_W, _REF_ALPHA = (s.start for s in (REF_P, REF_V, REF_A, REF_Q, REF_W, REF_ALPHA))
# the kernel's parameters (TlcController._k): m_t (kg), g (m/s²), K_P1, K_I1, K_3, K_4, K_i, the limits of ∫e_R
# (rad·s), ∫e_p (m·s) and w_0d (rad/s), then M_t and K_2 row-major (9 each)
_K_MT, _K_K2, _K_SIZE = 10, 19, 28


@kernel
def tlc_step(
    x: np.ndarray, ref: np.ndarray, int_R: np.ndarray, int_p: np.ndarray, dt: float, saturated: bool, k: np.ndarray
) -> np.ndarray:
    """One TLC step (compiled): (u_0d (6: F_0d N, τ_0d N·m, F1), w_0d (3, rad/s), new ∫e_R (3), new ∫e_p (3)).

    Names (``docs/glossary.md``): ``R_WP`` = R_0, ``w_WP_P`` = w_0 (rad/s, F1), ``R_WD`` = R_d,
    ``w_WD_D`` = w_d and ``alpha_WD_D`` = α_d (desired frame D), ``R_PD`` = R_0ᵀR_d,
    ``w_WD_P`` = w̄_0 (eq. 17), ``w_tilde`` = w̃_0 (eq. 19), ``w_WP_P_cmd`` = w_0d (eq. 20),
    ``alpha_WP_P_cmd`` = ẇ_0d, ``f_C_P`` = F_0d (N) and ``tau_C_P`` = τ_0d (N·m) on the AVA at
    its COM C, in F1; ``e_p``, ``e_v`` (world, m and m/s) and ``e_R`` as in the paper.
    """
    m_t, grav, kP1, kI1, k3, k4, ki = k[0], k[1], k[2], k[3], k[4], k[5], k[6]
    int_R_lim, int_p_lim, w_lim = k[7], k[8], k[9]
    out = np.empty(15)
    R = quat_to_rotmat_f((x[3], x[4], x[5], x[6]))  # R_WP, row-major
    D = quat_to_rotmat_f((ref[_REF_Q], ref[_REF_Q + 1], ref[_REF_Q + 2], ref[_REF_Q + 3]))
    w = (x[10], x[11], x[12])
    # --- position, eq. (25) in z-up
    a = np.empty(3)
    for j in range(3):
        e_p = x[j] - ref[_REF_P + j]  # p_WC_W − p_d
        e_v = x[7 + j] - ref[_REF_V + j]  # v_WC_W − v_d
        ip = int_p[j]
        if not saturated:
            ip = min(max(ip + e_p * dt, -int_p_lim), int_p_lim)
        out[12 + j] = ip
        a[j] = ref[_REF_A + j] - k3 * e_v - k4 * e_p - ki * ip
    a[2] += grav
    for j in range(3):  # F_0d = m_t R_WPᵀ a
        out[j] = m_t * (R[j] * a[0] + R[3 + j] * a[1] + R[6 + j] * a[2])
    # --- attitude outer loop, eqs. (17)-(20): R_PD = R_WPᵀ R_WD
    P = np.empty(9)
    for r in range(3):
        for c in range(3):
            P[3 * r + c] = R[r] * D[c] + R[3 + r] * D[3 + c] + R[6 + r] * D[6 + c]
    e_R = (0.5 * (P[5] - P[7]), 0.5 * (P[6] - P[2]), 0.5 * (P[1] - P[3]))  # ½ (R_DP − R_DPᵀ)^∨, R_DP = R_PDᵀ
    P9 = rows9(P)
    w_d = mv9(P9, (ref[_REF_W], ref[_REF_W + 1], ref[_REF_W + 2]))  # w̄_0
    # conditional integration: an axis whose w_0d (with the integral so far) is clipped holds its integral
    iR = np.empty(3)
    grow_any = False
    for j in range(3):
        iR[j] = int_R[j]
        grow_any = grow_any or abs(w_d[j] - kI1 * int_R[j] - kP1 * e_R[j]) < w_lim
    if not saturated and grow_any:
        for j in range(3):
            if abs(w_d[j] - kI1 * int_R[j] - kP1 * e_R[j]) < w_lim:
                iR[j] = min(max(int_R[j] + e_R[j] * dt, -int_R_lim), int_R_lim)
    out[9], out[10], out[11] = iR[0], iR[1], iR[2]
    # analytic derivative of w_0d (in F1)
    Pa = mv9(P9, (ref[_REF_ALPHA], ref[_REF_ALPHA + 1], ref[_REF_ALPHA + 2]))
    dw = (w[0] - w_d[0], w[1] - w_d[1], w[2] - w_d[2])
    tr = P[0] + P[4] + P[8]
    PE = mv9(P9, dw)
    wc = np.empty(3)
    ac = np.empty(3)
    for j in range(3):
        wt = -kI1 * iR[j] - kP1 * e_R[j]  # w̃_0
        wc[j] = min(max(w_d[j] + wt, -w_lim), w_lim)  # w_0d
        j1, j2 = (j + 1) % 3, (j + 2) % 3
        w_dot = -(w[j1] * w_d[j2] - w[j2] * w_d[j1]) + Pa[j]
        e_R_dot = 0.5 * (tr * dw[j] - PE[j])
        ac[j] = w_dot + (-kI1 * e_R[j] - kP1 * e_R_dot) if abs(w_d[j] + wt) < w_lim else 0.0
        out[6 + j] = wc[j]
    # --- inner loop, eqs. (21)-(23)
    M_t, K2 = rows9(k, _K_MT), rows9(k, _K_K2)
    Ma = mv9(M_t, (ac[0], ac[1], ac[2]))
    Mw = mv9(M_t, (wc[0], wc[1], wc[2]))
    Kd = mv9(K2, (w[0] - wc[0], w[1] - wc[1], w[2] - wc[2]))
    for j in range(3):
        j1, j2 = (j + 1) % 3, (j + 2) % 3
        out[3 + j] = Ma[j] + (wc[j1] * Mw[j2] - wc[j2] * Mw[j1]) - Kd[j]
    return out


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
        k = np.zeros(_K_SIZE)
        k[0:10] = (self._m_t, self._grav, self._K_P1, self._K_I1, self._K3, self._K4, self._Ki, self._int_R_lim,
                   self._int_p_lim, self._w_lim)  # fmt: skip
        k[_K_MT : _K_MT + 9] = self._M_t.ravel()
        k[_K_K2 : _K_K2 + 9] = np.asarray(self._K2, dtype=float).ravel()
        self._k = k
        self._xd = self.DeclareDiscreteState(BasicVector(np.zeros(_STATE_SIZE)))
        # load (or compile) the kernel now, at build time, with _step's argument types (get_value: read only)
        held = readonly(np.zeros(_STATE_SIZE))
        ref0 = np.zeros(REFERENCE_SIZE)
        ref0[_REF_Q] = 1.0
        tlc_step(np.array([0.0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0]), ref0, held[_INT_R], held[_INT_P], 0.0, False, k)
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
        """One control step; returns (wrench, w_0d, new ∫e_R, new ∫e_p). Pure function (:func:`tlc_step`, compiled).

        ``saturated``: the allocator could not meet the last wrench within the limits; no integral grows.
        """
        out = tlc_step(
            np.asarray(x, dtype=float), np.asarray(ref, dtype=float), np.asarray(int_R, dtype=float),
            np.asarray(int_p, dtype=float), float(dt), bool(saturated), self._k,
        )  # fmt: skip
        return out[0:6], out[6:9], out[9:12], out[12:15]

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
        s = context.get_discrete_state(self._xd).get_value()
        sat = self._sat_port.HasValue(context) and self._sat_port.Eval(context)[0] > 0.5
        out = tlc_step(
            self._state_port.Eval(context), self._ref_port.Eval(context), s[_INT_R], s[_INT_P], dt, sat, self._k
        )
        new = np.empty(_STATE_SIZE)
        new[_WRENCH] = out[0:6]
        new[_INT_R] = out[9:12]
        new[_INT_P] = out[12:15]
        discrete_state.get_mutable_vector(self._xd).SetFromVector(new)

    def _calc_wrench(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._xd).get_value()[_WRENCH])

    def _calc_w0d(self, context, output):
        s = context.get_discrete_state(self._xd).get_value()
        _, w_0d, _, _ = self.compute(
            self._state_port.Eval(context), self._ref_port.Eval(context), s[_INT_R], s[_INT_P], 0.0
        )
        output.SetFromVector(w_0d)
