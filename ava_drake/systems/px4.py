"""Sub-aircraft attitude controller: PX4's attitude and rate law (``DESIGN.md`` §5)."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..mixer import allocate, allocation_scale, thrust_curve_inverse
from ..params import Assembly
from ..rotations import as_floats, quat_from_two_vectors_f, quat_multiply_f, quat_normalize_f
from ..state import SUB_STATE_SIZE

# discrete state: groups, so that the outputs are Drake's own state output ports (no Python callback):
#   motor command (4), rate setpoint (3, rad/s), torque setpoint (3, normalised, FLU), allocation saturated (1),
#   and the loop's memory:
#   integral [0:3], previous raw rate [3:6], gyro filter delays [6:12], D-term filter delays [12:18] (d1, d2 per
#   axis), saturation flags positive [18:21] and negative [21:24], tick, and 1 after the first tick:
_TICK, _INIT = 24, 25
_MEMORY_SIZE = 26
_FLT_EPSILON = float(np.finfo(np.float32).eps)  # PX4's saturation threshold on the unallocated torque


def butterworth2(sample_hz: float, cutoff_hz: float) -> tuple[float, float, float, float, float]:
    """PX4's ``math::LowPassFilter2p`` coefficients (b0, b1, b2, a1, a2): 2nd-order Butterworth, bilinear, prewarped."""
    ohm = math.tan(math.pi * cutoff_hz / sample_hz)
    c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
    b0 = ohm * ohm / c
    return b0, 2.0 * b0, b0, 2.0 * (ohm * ohm - 1.0) / c, (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c


def _lpf2(coef, x: float, d1: float, d2: float) -> tuple[float, float, float]:
    """One step of the Direct Form II filter: (output, new d1, new d2)."""
    b0, b1, b2, a1, a2 = coef
    d0 = x - d1 * a1 - d2 * a2
    return d0 * b0 + d1 * b1 + d2 * b2, d0, d1


def px4_attitude_rate_setpoint(
    q: np.ndarray, q_d: np.ndarray, attitude_p: np.ndarray, yaw_weight: float, rate_limit: np.ndarray
) -> np.ndarray:
    """PX4 ``AttitudeControl::update``: body rate setpoint (rad/s) from q_WB and q_WB_d.

    Reduced attitude first (shortest arc taking the current thrust axis to the desired
    one), then the yaw about the desired thrust axis mixed in with weight
    ``yaw_weight``; error ``e = 2·vec(q⁻¹ ⊗ q_d)`` with w >= 0; ``rate = P ∘ e`` clamped.
    ``attitude_p`` are MC_ROLL_P, MC_PITCH_P, MC_YAW_P; as ``AttitudeControl::setProportionalGain`` does, the yaw
    gain is divided by the yaw weight ("compensate for the effect of the yaw weight rescaling the output"), so a
    10° yaw error at MC_YAW_P 2.8 and weight 0.4 asks 2.8/0.4 · 2 sin(0.4 · 5°) = 0.489 rad/s.
    The thrust axis is body +z (FLU); PX4's −z of FRD is the same vector.
    """
    return np.array(
        _rate_setpoint_f(
            as_floats(q), as_floats(q_d), yaw_compensated_gains(attitude_p, yaw_weight), float(yaw_weight),
            as_floats(rate_limit),
        )
    )  # fmt: skip


def yaw_compensated_gains(attitude_p, yaw_weight: float) -> tuple[float, float, float]:
    """``AttitudeControl::setProportionalGain``: the yaw P divided by the yaw weight (when the weight > 1e-4)."""
    p = as_floats(attitude_p)
    w = min(max(float(yaw_weight), 0.0), 1.0)
    return (p[0], p[1], p[2] / w if w > 1e-4 else p[2])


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
    """PX4 of sub-aircraft i: attitude and rate control and the control allocation (PX4 v1.14 defaults).

    .. pydrake_system::

        name: Px4AttitudeController
        input_ports:
        - attitude_setpoint
        - thrust_setpoint
        - sub_state
        output_ports:
        - motor_command
        - rate_setpoint
        - torque_setpoint
        - allocation_saturated

    Discrete, one periodic update every ``rate_period`` (the rate loop, on each gyro sample); the attitude
    loop runs on every k-th tick, ``k = attitude_period / rate_period``. Outputs are held between updates; the
    motors (:class:`~ava_drake.systems.motors.MotorDynamics`) act on a command one rate period after the gyro
    sample it came from (the stated sensor-to-actuator delay, 1/512 s for the prototype).

    - Gyro: the measured rate through a 2nd-order Butterworth low-pass at ``gyro_cutoff_hz`` (IMU_GYRO_CUTOFF);
      the D term on the difference of the unfiltered rate through another at ``dterm_cutoff_hz`` (IMU_DGYRO_CUTOFF),
      as ``VehicleAngularVelocity`` does; both run here at the rate-loop rate and start at the first sample.
    - Attitude law: :func:`px4_attitude_rate_setpoint` (with PX4's yaw-gain compensation).
    - Rate law (``RateControl::update``): ``tau = P∘e + I − D∘ẇ_f + FF∘w_sp``, e = w_sp − w_f, unclamped; the
      integral (``updateIntegral``) is attenuated for large errors, clamped to ``integrator_limit`` and frozen in
      the direction in which the allocation saturated on the previous tick (the allocator status's unallocated
      torque, as ``MulticopterRateControl`` reads it).
    - Allocation (:mod:`ava_drake.mixer`): PX4's normalised quad-X mix with sequential desaturation at
      ``MC_AIRMODE``; the thrust setpoint in N is normalised by ``thrust_max``; the motor range is [idle, 1] of
      full thrust; the commands go out through PX4's inverse thrust curve (``THR_MDL_FAC``).

    Input ports:
      - ``attitude_setpoint`` (4): q_WB_d, desired attitude (w, x, y, z), world ENU / body FLU, required.
      - ``thrust_setpoint`` (1): desired thrust, N, required (non-finite: idle thrust).
      - ``sub_state`` (7): measured q_WB and w_WB_B (rad/s), required.

    Output ports (each a discrete state group, read by Drake without a Python callback):
      - ``motor_command`` (4): the ESC commands x in [0, 1], in PX4's rotor order
        (:func:`~ava_drake.mixer.quad_x_geometry`).
      - ``rate_setpoint`` (3): rad/s, body frame.
      - ``torque_setpoint`` (3): the rate loop's normalised torque, body FLU (before allocation).
      - ``allocation_saturated`` (1): 1 while the allocation could not achieve the torque setpoint (PX4's
        ``torque_setpoint_achieved`` false: |unallocated torque|² >= 1e-6), else 0.
    """

    def __init__(self, assembly: Assembly, index: int, initial_thrust: float | None = None):
        super().__init__()
        g = assembly.px4
        sub = assembly.subs[index]
        self.index = index
        self._dt = g.rate_period
        self._div = int(round(g.attitude_period / g.rate_period))
        # parameters as Python floats: the update is scalar code (3-vectors cost more in numpy calls than in math)
        self._P_att = yaw_compensated_gains(g.attitude_p, g.yaw_weight)
        self._yaw_w = float(g.yaw_weight)
        self._rate_lim = as_floats(g.rate_limit)
        self._kp, self._ki, self._kd, self._kff = (as_floats(v) for v in (g.rate_p, g.rate_i, g.rate_d, g.rate_ff))
        self._int_lim = as_floats(g.integrator_limit)
        self._tmax = float(sub.thrust_max)
        self._tidle = float(sub.thrust_min)
        self._gyro = butterworth2(1.0 / self._dt, g.gyro_cutoff_hz)
        self._dterm = butterworth2(1.0 / self._dt, g.dterm_cutoff_hz)
        self._i_err_scale = 1.0 / math.radians(400.0)  # PX4's I-term attenuation for large errors
        self._axes = tuple(zip(self._kp, self._ki, self._kd, self._kff, self._int_lim, strict=True))
        m = sub.motors
        self._mix = m.mix.tolist()
        self._B = m.B.tolist()
        # PX4's control_allocation_scale: the allocated control is (B · a) ∘ scale (getAllocatedControl)
        self._scale = allocation_scale(m.B)[0:3].tolist()
        self._lo = [m.lower] * 4
        self._hi = [1.0] * 4
        self._airmode = g.airmode
        self._thr_fac = float(g.thr_mdl_fac)
        t0 = self._tidle if initial_thrust is None else float(initial_thrust)
        x0 = float(thrust_curve_inverse(min(max(t0 / self._tmax, m.lower), 1.0), self._thr_fac))
        self._cmd = self.DeclareDiscreteState(BasicVector(np.full(4, x0)))
        self._rate_sp = self.DeclareDiscreteState(3)
        self._tau_sp = self.DeclareDiscreteState(3)
        self._sat = self.DeclareDiscreteState(1)
        self._mem = self.DeclareDiscreteState(BasicVector(np.zeros(_MEMORY_SIZE)))
        self._q_sp_port = self.DeclareVectorInputPort("attitude_setpoint", 4)
        self._t_sp_port = self.DeclareVectorInputPort("thrust_setpoint", 1)
        self._state_port = self.DeclareVectorInputPort("sub_state", SUB_STATE_SIZE)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareStateOutputPort("motor_command", self._cmd)
        self.DeclareStateOutputPort("rate_setpoint", self._rate_sp)
        self.DeclareStateOutputPort("torque_setpoint", self._tau_sp)
        self.DeclareStateOutputPort("allocation_saturated", self._sat)

    def _axis(self, w, wdot, w_sp, i_prev, sat_pos, sat_neg, kp, ki, kd, kff, lim):
        """One body axis of the rate law: (normalised torque, new integral)."""
        e = w_sp - w
        u = kp * e + i_prev - kd * wdot + kff * w_sp
        # RateControl::updateIntegral: no growth into the allocation's saturation, attenuated, clamped
        e_i = min(e, 0.0) if sat_pos else e
        e_i = max(e_i, 0.0) if sat_neg else e_i
        f = 1.0 - (e_i * self._i_err_scale) ** 2
        i = i_prev + (f if f > 0.0 else 0.0) * ki * e_i * self._dt
        return u, (lim if i > lim else -lim if i < -lim else i)

    def _update(self, context, discrete_state):
        m = context.get_discrete_state(self._mem).get_value().tolist()
        x = self._state_port.Eval(context).tolist()
        w_raw = x[4:7]
        tick = int(m[_TICK])
        first = m[_INIT] == 0.0
        # gyro and D-term filters (PX4 resets them to the first sample: rate as measured, derivative 0)
        w_f, wdot_f, gyro_d, dterm_d = [0.0] * 3, [0.0] * 3, [0.0] * 6, [0.0] * 6
        gs = sum(self._gyro[0:3])
        for k in range(3):
            if first:
                d1 = d2 = w_raw[k] / gs
                e1 = e2 = 0.0
            else:
                d1, d2 = m[6 + 2 * k], m[7 + 2 * k]
                e1, e2 = m[12 + 2 * k], m[13 + 2 * k]
            w_f[k], gyro_d[2 * k], gyro_d[2 * k + 1] = _lpf2(self._gyro, w_raw[k], d1, d2)
            acc = 0.0 if first else (w_raw[k] - m[3 + k]) / self._dt
            wdot_f[k], dterm_d[2 * k], dterm_d[2 * k + 1] = _lpf2(self._dterm, acc, e1, e2)
        if tick % self._div == 0:
            w_sp = _rate_setpoint_f(
                x[0:4], self._q_sp_port.Eval(context).tolist(), self._P_att, self._yaw_w, self._rate_lim
            )
            discrete_state.set_value(self._rate_sp, np.array(w_sp))
        else:
            w_sp = context.get_discrete_state(self._rate_sp).get_value().tolist()
        tau, integ = [0.0] * 3, [0.0] * 3
        for k in range(3):
            tau[k], integ[k] = self._axis(
                w_f[k], wdot_f[k], w_sp[k], m[k], m[18 + k] > 0.5, m[21 + k] > 0.5, *self._axes[k]
            )
        t_sp = float(self._t_sp_port.Eval(context)[0])
        if not math.isfinite(t_sp):
            t_sp = self._tidle
        # PX4's control setpoint, FRD: body torques (x, −y, −z), thrust along −z as a fraction of full thrust
        c = [tau[0], -tau[1], -tau[2], 0.0, 0.0, -max(t_sp, 0.0) / self._tmax]
        act, _ = allocate(self._mix, c, self._lo, self._hi, self._airmode)
        # the allocator status (ControlAllocator::publish_control_allocator_status), read by the next tick
        un = [c[j] - sum(b * a for b, a in zip(self._B[j], act, strict=True)) * self._scale[j] for j in range(3)]
        achieved = un[0] * un[0] + un[1] * un[1] + un[2] * un[2] < 1e-6
        # back to FLU: the y and z axes flip sign, and with them the direction of saturation
        un_flu = (un[0], -un[1], -un[2])
        sat_pos = [0.0 if achieved else float(v > _FLT_EPSILON) for v in un_flu]
        sat_neg = [0.0 if achieved else float(v < -_FLT_EPSILON) for v in un_flu]
        fac = self._thr_fac
        if fac > 0.0:  # FunctionMotors::updateValues, on floats (thrust_curve_inverse)
            b = 1.0 - fac
            t1, t2 = b / (2.0 * fac), b * b / (4.0 * fac * fac)
            cmd = [-t1 + math.sqrt(t2 + a / fac) if a > 0.0 else 0.0 for a in act]
        else:
            cmd = act
        # (DiscreteValues.set_value with an ndarray: the cheapest write from Python, about 1 µs)
        discrete_state.set_value(self._cmd, np.array(cmd))
        discrete_state.set_value(self._tau_sp, np.array(tau))
        discrete_state.set_value(self._sat, np.array([0.0 if achieved else 1.0]))
        discrete_state.set_value(
            self._mem,
            np.array([*integ, *w_raw, *gyro_d, *dterm_d, *sat_pos, *sat_neg, float((tick + 1) % self._div), 1.0]),
        )
