"""Sub-aircraft attitude controller: PX4's attitude and rate law (``DESIGN.md`` §5)."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..jit import jitable, kernel, readonly
from ..mixer import allocate_arrays, allocation_scale, thrust_curve_inverse
from ..params import Assembly
from ..rotations import as_floats, quat_from_two_vectors_f, quat_multiply_f, quat_normalize_f
from ..state import SUB_STATE_SIZE

# discrete state: groups, so that the outputs are Drake's own state output ports (no Python callback):
#   motor command (4), rate setpoint (3, rad/s), torque setpoint (3, normalised, FLU), allocation saturated (1),
#   and the loop's memory:
#   integral [0:3], previous raw rate [3:6], gyro filter delays [6:12], D-term filter delays [12:18] (d1, d2 per
#   axis), saturation flags positive [18:21] and negative [21:24], tick, 1 after the first tick, and the rate
#   setpoint held between attitude ticks [26:29] (a copy of the rate_setpoint group, read with the rest):
_TICK, _INIT, _HELD_RATE = 24, 25, 26
_MEMORY_SIZE = 29
_FLT_EPSILON = float(np.finfo(np.float32).eps)  # PX4's saturation threshold on the unallocated torque


def butterworth2(sample_hz: float, cutoff_hz: float) -> tuple[float, float, float, float, float]:
    """PX4's ``math::LowPassFilter2p`` coefficients (b0, b1, b2, a1, a2): 2nd-order Butterworth, bilinear, prewarped."""
    ohm = math.tan(math.pi * cutoff_hz / sample_hz)
    c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
    b0 = ohm * ohm / c
    return b0, 2.0 * b0, b0, 2.0 * (ohm * ohm - 1.0) / c, (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c


@jitable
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


@jitable
def _z_axis(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    w, x, y, z = q
    return 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)


@jitable
def _rate_setpoint_f(q, q_d, attitude_p, yaw_weight: float, rate_limit) -> tuple[float, float, float]:
    """:func:`px4_attitude_rate_setpoint` on Python floats (4-, 4-, 3-, 3-tuples); compiled into the rate tick."""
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
    return (
        min(max(attitude_p[0] * sign * qe[1], -rate_limit[0]), rate_limit[0]),
        min(max(attitude_p[1] * sign * qe[2], -rate_limit[1]), rate_limit[1]),
        min(max(attitude_p[2] * sign * qe[3], -rate_limit[2]), rate_limit[2]),
    )


# the rate tick's parameters, one float64 vector (Px4AttitudeController._params):
_K_DT, _K_DIV, _K_YAW_W, _K_TMAX, _K_TIDLE, _K_IERR, _K_THR_FAC, _K_AIRMODE = range(8)
_K_ATT_P, _K_RATE_LIM, _K_P, _K_I, _K_D, _K_FF, _K_INT_LIM = (8 + 3 * j for j in range(7))
_K_GYRO, _K_DTERM = 29, 34  # 5 coefficients each (butterworth2)
# PX4's allocation: the normalised mix [4, 6] and the effectiveness [6, 4] row-major, the allocation scale (3), the
# motor range's lower and upper ends (4 each)
_K_MIX, _K_B, _K_SCALE, _K_LO, _K_HI = 39, 63, 87, 90, 94
_K_SIZE = 98
# the tick's output vector: motor command 4, rate setpoint 3, torque setpoint 3, saturated 1, memory
_O_CMD, _O_RATE, _O_TAU, _O_SAT, _O_MEM = 0, 4, 7, 10, 11
_O_SIZE = 11 + _MEMORY_SIZE


@jitable
def _rate_axis(w, wdot, w_sp, i_prev, sat_pos, sat_neg, kp, ki, kd, kff, lim, i_err_scale, dt):
    """One body axis of the rate law: (normalised torque, new integral)."""
    e = w_sp - w
    u = kp * e + i_prev - kd * wdot + kff * w_sp
    # RateControl::updateIntegral: no growth into the allocation's saturation, attenuated, clamped
    e_i = min(e, 0.0) if sat_pos else e
    e_i = max(e_i, 0.0) if sat_neg else e_i
    f = 1.0 - (e_i * i_err_scale) ** 2
    i = i_prev + (f if f > 0.0 else 0.0) * ki * e_i * dt
    return u, (lim if i > lim else -lim if i < -lim else i)


@kernel
def px4_rate_tick(m: np.ndarray, x: np.ndarray, q_sp: np.ndarray, t_sp: float, k: np.ndarray) -> np.ndarray:
    """One rate-loop tick of :class:`Px4AttitudeController` (compiled): the loop's memory ``m`` (_MEMORY_SIZE),
    the measured ``sub_state`` x (7), the attitude setpoint (4, read on attitude ticks only), the thrust setpoint (N)
    and the parameters ``k`` (``_K_*``); returns the ``_O_*`` vector: the new discrete state, every group."""
    mix = k[_K_MIX : _K_MIX + 24].reshape((4, 6))
    B = k[_K_B : _K_B + 24].reshape((6, 4))
    scale, lo, hi = k[_K_SCALE : _K_SCALE + 3], k[_K_LO : _K_LO + 4], k[_K_HI : _K_HI + 4]
    out = np.empty(_O_SIZE)
    dt = k[_K_DT]
    tick = int(m[_TICK])
    first = m[_INIT] == 0.0
    gyro = (k[_K_GYRO], k[_K_GYRO + 1], k[_K_GYRO + 2], k[_K_GYRO + 3], k[_K_GYRO + 4])
    dterm = (k[_K_DTERM], k[_K_DTERM + 1], k[_K_DTERM + 2], k[_K_DTERM + 3], k[_K_DTERM + 4])
    mem = out[_O_MEM:]
    # gyro and D-term filters (PX4 resets them to the first sample: rate as measured, derivative 0)
    w_f = np.empty(3)
    wdot_f = np.empty(3)
    gs = gyro[0] + gyro[1] + gyro[2]
    for j in range(3):
        w_raw = x[4 + j]
        if first:
            d1 = d2 = w_raw / gs
            e1 = e2 = 0.0
        else:
            d1, d2 = m[6 + 2 * j], m[7 + 2 * j]
            e1, e2 = m[12 + 2 * j], m[13 + 2 * j]
        w_f[j], mem[6 + 2 * j], mem[7 + 2 * j] = _lpf2(gyro, w_raw, d1, d2)
        acc = 0.0 if first else (w_raw - m[3 + j]) / dt
        wdot_f[j], mem[12 + 2 * j], mem[13 + 2 * j] = _lpf2(dterm, acc, e1, e2)
        mem[3 + j] = w_raw
    div = int(k[_K_DIV])
    if tick % div == 0:
        a, r = _K_ATT_P, _K_RATE_LIM
        w_sp = _rate_setpoint_f(
            (x[0], x[1], x[2], x[3]), (q_sp[0], q_sp[1], q_sp[2], q_sp[3]), (k[a], k[a + 1], k[a + 2]),
            k[_K_YAW_W], (k[r], k[r + 1], k[r + 2]),
        )  # fmt: skip
    else:
        w_sp = (m[_HELD_RATE], m[_HELD_RATE + 1], m[_HELD_RATE + 2])
    c = np.zeros(6)
    for j in range(3):
        out[_O_RATE + j] = mem[_HELD_RATE + j] = w_sp[j]
        tau, mem[j] = _rate_axis(
            w_f[j], wdot_f[j], w_sp[j], m[j], m[18 + j] > 0.5, m[21 + j] > 0.5, k[_K_P + j], k[_K_I + j],
            k[_K_D + j], k[_K_FF + j], k[_K_INT_LIM + j], k[_K_IERR], dt,
        )  # fmt: skip
        out[_O_TAU + j] = tau
    if not math.isfinite(t_sp):
        t_sp = k[_K_TIDLE]
    # PX4's control setpoint, FRD: body torques (x, −y, −z), thrust along −z as a fraction of full thrust
    c[0], c[1], c[2] = out[_O_TAU], -out[_O_TAU + 1], -out[_O_TAU + 2]
    c[5] = -max(t_sp, 0.0) / k[_K_TMAX]
    act, _ = allocate_arrays(mix, c, lo, hi, int(k[_K_AIRMODE]))
    # the allocator status (ControlAllocator::publish_control_allocator_status), read by the next tick
    un = np.empty(3)
    for j in range(3):
        acc = 0.0
        for i in range(act.shape[0]):
            acc += B[j, i] * act[i]
        un[j] = c[j] - acc * scale[j]
    achieved = un[0] * un[0] + un[1] * un[1] + un[2] * un[2] < 1e-6
    # back to FLU: the y and z axes flip sign, and with them the direction of saturation
    for j in range(3):
        v = un[j] if j == 0 else -un[j]
        mem[18 + j] = 1.0 if not achieved and v > _FLT_EPSILON else 0.0
        mem[21 + j] = 1.0 if not achieved and v < -_FLT_EPSILON else 0.0
    out[_O_SAT] = 0.0 if achieved else 1.0
    fac = k[_K_THR_FAC]
    if fac > 0.0:  # FunctionMotors::updateValues, on floats (thrust_curve_inverse)
        b = 1.0 - fac
        t1, t2 = b / (2.0 * fac), b * b / (4.0 * fac * fac)
        for i in range(4):
            out[_O_CMD + i] = -t1 + math.sqrt(t2 + act[i] / fac) if act[i] > 0.0 else 0.0
    else:
        out[_O_CMD : _O_CMD + 4] = act
    mem[_TICK] = float((tick + 1) % div)
    mem[_INIT] = 1.0
    return out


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
        self._tmax = float(sub.thrust_max)
        self._tidle = float(sub.thrust_min)
        m = sub.motors
        # the rate tick's parameters (px4_rate_tick): PX4's gains, filters, limits and motor model as one vector
        k = np.zeros(_K_SIZE)
        k[_K_DT], k[_K_DIV], k[_K_YAW_W] = self._dt, self._div, float(g.yaw_weight)
        k[_K_TMAX], k[_K_TIDLE], k[_K_THR_FAC], k[_K_AIRMODE] = self._tmax, self._tidle, float(g.thr_mdl_fac), g.airmode
        k[_K_IERR] = 1.0 / math.radians(400.0)  # PX4's I-term attenuation for large errors
        k[_K_ATT_P : _K_ATT_P + 3] = yaw_compensated_gains(g.attitude_p, g.yaw_weight)
        for at, v in ((_K_RATE_LIM, g.rate_limit), (_K_P, g.rate_p), (_K_I, g.rate_i), (_K_D, g.rate_d),
                      (_K_FF, g.rate_ff), (_K_INT_LIM, g.integrator_limit)):  # fmt: skip
            k[at : at + 3] = as_floats(v)
        k[_K_GYRO : _K_GYRO + 5] = butterworth2(1.0 / self._dt, g.gyro_cutoff_hz)
        k[_K_DTERM : _K_DTERM + 5] = butterworth2(1.0 / self._dt, g.dterm_cutoff_hz)
        k[_K_MIX : _K_MIX + 24] = np.asarray(m.mix, dtype=float).ravel()
        k[_K_B : _K_B + 24] = np.asarray(m.B, dtype=float).ravel()
        # PX4's control_allocation_scale: the allocated control is (B · a) ∘ scale (getAllocatedControl)
        k[_K_SCALE : _K_SCALE + 3] = allocation_scale(m.B)[0:3]
        k[_K_LO : _K_LO + 4] = m.lower
        k[_K_HI : _K_HI + 4] = 1.0
        self._params = k
        self._no_setpoint = np.full(4, math.nan)  # the attitude setpoint passed on ticks that do not read it
        t0 = self._tidle if initial_thrust is None else float(initial_thrust)
        x0 = float(thrust_curve_inverse(min(max(t0 / self._tmax, m.lower), 1.0), float(g.thr_mdl_fac)))
        self._cmd = self.DeclareDiscreteState(BasicVector(np.full(4, x0)))
        self._rate_sp = self.DeclareDiscreteState(3)
        self._tau_sp = self.DeclareDiscreteState(3)
        self._sat = self.DeclareDiscreteState(1)
        self._mem = self.DeclareDiscreteState(BasicVector(np.zeros(_MEMORY_SIZE)))
        self._q_sp_port = self.DeclareVectorInputPort("attitude_setpoint", 4)
        self._t_sp_port = self.DeclareVectorInputPort("thrust_setpoint", 1)
        self._state_port = self.DeclareVectorInputPort("sub_state", SUB_STATE_SIZE)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        # load (or compile) the kernel now, at build time, with the argument types of _update (get_value: read only)
        x_level, q_level = np.array([1.0, 0, 0, 0, 0, 0, 0]), np.array([1.0, 0, 0, 0])
        px4_rate_tick(readonly(np.zeros(_MEMORY_SIZE)), x_level, q_level, t0, self._params)
        self.DeclareStateOutputPort("motor_command", self._cmd)
        self.DeclareStateOutputPort("rate_setpoint", self._rate_sp)
        self.DeclareStateOutputPort("torque_setpoint", self._tau_sp)
        self.DeclareStateOutputPort("allocation_saturated", self._sat)

    def _update(self, context, discrete_state):
        m = context.get_discrete_state(self._mem).get_value()
        x = self._state_port.Eval(context)
        # the attitude loop's ticks read the attitude setpoint; the others hold the rate setpoint
        q_sp = self._q_sp_port.Eval(context) if int(m[_TICK]) % self._div == 0 else self._no_setpoint
        out = px4_rate_tick(m, x, q_sp, float(self._t_sp_port.Eval(context)[0]), self._params)
        # (DiscreteValues.set_value with an ndarray: the cheapest write from Python, about 1 µs)
        discrete_state.set_value(self._cmd, out[_O_CMD:_O_RATE])
        discrete_state.set_value(self._rate_sp, out[_O_RATE:_O_TAU])
        discrete_state.set_value(self._tau_sp, out[_O_TAU:_O_SAT])
        discrete_state.set_value(self._sat, out[_O_SAT:_O_MEM])
        discrete_state.set_value(self._mem, out[_O_MEM:])
