"""Sub-aircraft attitude controller: PX4's attitude and rate law (``DESIGN.md`` §5)."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..params import Assembly
from ..rotations import as_floats, quat_from_two_vectors_f, quat_multiply_f, quat_normalize_f
from ..state import SUB_STATE_SIZE

# discrete state: four groups, so that the outputs are Drake's own state output ports (no Python callback)
#   torque (3, N·m), thrust (1, N), rate setpoint (3, rad/s), and the loop's memory:
_INT, _W_PREV, _WDOT_F, _TICK, _INIT = slice(0, 3), slice(3, 6), slice(6, 9), 9, 10  # _INIT: 1 after the 1st tick
_MEMORY_SIZE = 11


def px4_attitude_rate_setpoint(
    q: np.ndarray, q_d: np.ndarray, attitude_p: np.ndarray, yaw_weight: float, rate_limit: np.ndarray
) -> np.ndarray:
    """PX4 ``AttitudeControl::update``: body rate setpoint (rad/s) from q_WB and q_WB_d.

    Reduced attitude first (shortest arc taking the current thrust axis to the desired
    one), then the yaw about the desired thrust axis mixed in with weight
    ``yaw_weight``; error ``e = 2·vec(q⁻¹ ⊗ q_d)`` with w >= 0; ``rate = P ∘ e`` clamped.
    The thrust axis is body +z (FLU); PX4's −z of FRD is the same vector.
    """
    return np.array(
        _rate_setpoint_f(as_floats(q), as_floats(q_d), as_floats(attitude_p), float(yaw_weight), as_floats(rate_limit))
    )


def _z_axis(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    w, x, y, z = q
    return 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)


def _rate_setpoint_f(q, q_d, attitude_p, yaw_weight: float, rate_limit) -> list[float]:
    """:func:`px4_attitude_rate_setpoint` on Python floats (the controller's hot path)."""
    q = quat_normalize_f(q)
    q_d = quat_normalize_f(q_d)
    qd_red = quat_from_two_vectors_f(_z_axis(q), _z_axis(q_d))
    if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
        # the thrust axes are (nearly) opposite: the reduced attitude is undefined, use the full one
        qd_red = q_d
    else:
        qd_red = quat_multiply_f(qd_red, q)
    q_mix = quat_multiply_f((qd_red[0], -qd_red[1], -qd_red[2], -qd_red[3]), q_d)
    if q_mix[0] < 0:
        q_mix = (-q_mix[0], -q_mix[1], -q_mix[2], -q_mix[3])
    w_mix = min(max(q_mix[0], -1.0), 1.0)
    z_mix = min(max(q_mix[3], -1.0), 1.0)
    qd = quat_multiply_f(
        qd_red, (math.cos(yaw_weight * math.acos(w_mix)), 0.0, 0.0, math.sin(yaw_weight * math.asin(z_mix)))
    )
    qe = quat_multiply_f((q[0], -q[1], -q[2], -q[3]), qd)
    sign = 2.0 if qe[0] >= 0 else -2.0
    return [min(max(P * sign * e, -lim), lim) for P, e, lim in zip(attitude_p, qe[1:4], rate_limit, strict=True)]


class Px4AttitudeController(LeafSystem):
    """PX4-like attitude + rate controller of sub-aircraft i (mc_att_control, mc_rate_control).

    .. pydrake_system::

        name: Px4AttitudeController
        input_ports:
        - attitude_setpoint
        - thrust_setpoint
        - sub_state
        output_ports:
        - torque
        - thrust
        - rate_setpoint

    Discrete, one periodic update every ``rate_period`` (the rate loop); the attitude
    loop runs on every k-th tick, ``k = attitude_period / rate_period``. Outputs are held
    between updates (zero-order hold): the values the plant receives over [t_k, t_k+1).

    Rate law: ``tau = P∘e + I∫e − D∘ẇ_f + FF∘w_sp`` with e = w_sp − w, the D term on the
    low-passed derivative of the *measured* rate, PX4's I-term attenuation for large
    errors, the integral clamped to ``integrator_limit`` and frozen in the direction of
    saturation. Torques are PX4-normalised (clamped to [−1, 1]) and scaled to N·m by the
    sub-aircraft's ``torque_scale`` (assembly file).

    Input ports:
      - ``attitude_setpoint`` (4): q_WB_d, desired attitude (w, x, y, z), world ENU / body FLU, required.
      - ``thrust_setpoint`` (1): desired thrust, N, required.
      - ``sub_state`` (7): measured q_WB and w_WB_B (rad/s), required.

    Output ports (each a discrete state group, read by Drake without a Python callback):
      - ``torque`` (3): tau_i, N·m, body frame.
      - ``thrust`` (1): T_i, N, clamped to [thrust_min, thrust_max] (0 after ``fail_time``, a motor failure).
      - ``rate_setpoint`` (3): rad/s, body frame.
    """

    def __init__(self, assembly: Assembly, index: int, fail_time: float | None = None):
        super().__init__()
        self._fail_time = math.inf if fail_time is None else float(fail_time)  # s: motors stop (scenario failure)
        g = assembly.px4
        sub = assembly.subs[index]
        self.index = index
        self._dt = g.rate_period
        self._div = int(round(g.attitude_period / g.rate_period))
        # parameters as Python floats: the update is scalar code (3-vectors cost more in numpy calls than in math)
        self._P_att = as_floats(g.attitude_p)
        self._yaw_w = float(g.yaw_weight)
        self._rate_lim = as_floats(g.rate_limit)
        self._kp, self._ki, self._kd, self._kff = (as_floats(v) for v in (g.rate_p, g.rate_i, g.rate_d, g.rate_ff))
        self._int_lim = as_floats(g.integrator_limit)
        self._scale = as_floats(sub.torque_scale)
        self._tmin, self._tmax = float(sub.thrust_min), float(sub.thrust_max)
        rc = 1.0 / (2.0 * math.pi * g.dterm_cutoff_hz)
        self._alpha = self._dt / (rc + self._dt)  # first-order low-pass on the rate derivative
        self._i_err_scale = 1.0 / math.radians(400.0)  # PX4's I-term attenuation for large errors
        self._axes = tuple(
            zip(self._kp, self._ki, self._kd, self._kff, self._int_lim, self._scale, strict=True)
        )  # per body axis: (P, I, D, FF, integral limit, N·m per unit torque)
        self._tau = self.DeclareDiscreteState(3)
        self._thrust = self.DeclareDiscreteState(1)
        self._rate_sp = self.DeclareDiscreteState(3)
        self._mem = self.DeclareDiscreteState(BasicVector(np.zeros(_MEMORY_SIZE)))
        self._q_sp_port = self.DeclareVectorInputPort("attitude_setpoint", 4)
        self._t_sp_port = self.DeclareVectorInputPort("thrust_setpoint", 1)
        self._state_port = self.DeclareVectorInputPort("sub_state", SUB_STATE_SIZE)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareStateOutputPort("torque", self._tau)
        self.DeclareStateOutputPort("thrust", self._thrust)
        self.DeclareStateOutputPort("rate_setpoint", self._rate_sp)

    def _axis(self, w, w_sp, i_prev, w_prev, wf_prev, kp, ki, kd, kff, lim, scale):
        """One body axis of the rate law: (torque N·m, new integral, new filtered rate derivative)."""
        wf = wf_prev + self._alpha * ((w - w_prev) / self._dt - wf_prev)
        e = w_sp - w
        u = kp * e + i_prev - kd * wf + kff * w_sp
        # integral update (RateControl::updateIntegral): no growth into the saturation, attenuated
        # for large errors, clamped
        if u >= 1.0:
            e_i, u = (e if e < 0.0 else 0.0), 1.0
        elif u <= -1.0:
            e_i, u = (e if e > 0.0 else 0.0), -1.0
        else:
            e_i = e
        f = 1.0 - (e_i * self._i_err_scale) ** 2
        i = i_prev + (f if f > 0.0 else 0.0) * ki * e_i * self._dt
        return u * scale, (lim if i > lim else -lim if i < -lim else i), wf

    def _update(self, context, discrete_state):
        m = context.get_discrete_state(self._mem).get_value().tolist()
        x = self._state_port.Eval(context).tolist()
        w = x[4:7]
        tick = int(m[_TICK])
        first = m[_INIT] == 0.0
        if tick % self._div == 0:
            w_sp = _rate_setpoint_f(
                x[0:4], self._q_sp_port.Eval(context).tolist(), self._P_att, self._yaw_w, self._rate_lim
            )
            discrete_state.set_value(self._rate_sp, np.array(w_sp))
        else:
            w_sp = context.get_discrete_state(self._rate_sp).get_value().tolist()
        # derivative of the measured rate low-passed (PX4: D on the measurement); at the first tick it is 0
        w_prev = w if first else m[3:6]
        ax = self._axis
        tau0, int0, wf0 = ax(w[0], w_sp[0], m[0], w_prev[0], m[6], *self._axes[0])
        tau1, int1, wf1 = ax(w[1], w_sp[1], m[1], w_prev[1], m[7], *self._axes[1])
        tau2, int2, wf2 = ax(w[2], w_sp[2], m[2], w_prev[2], m[8], *self._axes[2])
        tau, integ, wdot_f = [tau0, tau1, tau2], [int0, int1, int2], [wf0, wf1, wf2]
        t_sp = float(self._t_sp_port.Eval(context)[0])
        if not math.isfinite(t_sp):
            t_sp = self._tmin
        thrust = min(max(t_sp, self._tmin), self._tmax)
        if self._fail_time < math.inf and context.get_time() >= self._fail_time:  # motor failure: no thrust/torque
            tau, thrust = [0.0, 0.0, 0.0], 0.0
        # (DiscreteValues.set_value with an ndarray: the cheapest write from Python, about 1 µs)
        discrete_state.set_value(self._tau, np.array(tau))
        discrete_state.set_value(self._thrust, np.array([thrust]))
        discrete_state.set_value(self._mem, np.array([*integ, *w, *wdot_f, float((tick + 1) % self._div), 1.0]))
