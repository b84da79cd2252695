"""The sub-aircraft's motors: rotor speed lag, thrust curve, and the thrust and torque they produce."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..jit import jitable, kernel, readonly
from ..params import Assembly


class MotorDynamics(LeafSystem):
    """The four motors of each of the n sub-aircraft (one system for all, one update per rate-loop tick).

    .. pydrake_system::

        name: MotorDynamics
        input_ports:
        - motor_command
        output_ports:
        - thrust
        - torque
        - motor_thrust

    Each motor's rotor speed s (a fraction of full speed) follows a first-order lag towards the speed its ESC
    command x asks, ``s_ss = sqrt(curve(x))`` with the motor's true thrust curve ``curve(x) = f x² + (1 − f) x``
    (``motor_thrust_curve`` f), with time constant ``motor_time_constant_up`` while speeding up and
    ``motor_time_constant_down`` while slowing down (the MulticopterMotorModel of PX4's Gazebo models). The
    thrust is ``motor_thrust_max · s²``. The lag is discretised exactly at the rate-loop period for a command held
    over it, and updated on each tick from the command PX4 held since the previous one (so a command acts one rate
    period after the gyro sample it came from). The outputs are held between ticks. After its ``fail_time`` a
    sub-aircraft's motors are cut (command 0: they spin down with the down time constant).

    Input ports:
      - ``motor_command`` (4n): the ESC commands x in [0, 1] of every sub-aircraft (PX4's rotor order), required.

    Output ports (discrete state groups):
      - ``thrust`` (n): T_i, N, along each body's +z (FLU): the sum of its motors' thrusts.
      - ``torque`` (3n): tau_i, N·m, body frame FLU: what the motors' thrusts and drag torques make.
      - ``motor_thrust`` (4n): each motor's thrust, N.
    """

    def __init__(
        self,
        assembly: Assembly,
        initial_thrust: np.ndarray | None = None,
        fail_times: list[float | None] | None = None,
    ):
        super().__init__()
        n = assembly.n
        self._n = n
        dt = assembly.px4.rate_period
        fail = [math.inf if t is None else float(t) for t in (fail_times or [None] * n)]
        k = np.zeros((n, _K_SIZE))
        for i, s in enumerate(assembly.subs):
            k[i, _K_FMAX] = s.motors.motor_thrust_max  # N
            k[i, _K_CURVE] = s.motor_thrust_curve
            k[i, _K_UP] = 1.0 - math.exp(-dt / s.motor_time_constant_up)
            k[i, _K_DOWN] = 1.0 - math.exp(-dt / s.motor_time_constant_down)
            k[i, _K_FAIL] = fail[i]  # s
            # FRD effectiveness per newton of each motor, rows roll, pitch, yaw, thrust_z (ava_drake.mixer)
            k[i, _K_B:] = s.motors.B[[0, 1, 2, 5]].ravel()
        self._k = k
        t0 = np.zeros(n) if initial_thrust is None else np.asarray(initial_thrust, dtype=float)
        s0 = [math.sqrt(min(max(t0[i] / (4.0 * k[i, _K_FMAX]), 0.0), 1.0)) for i in range(n)]
        speeds0 = np.repeat(s0, 4)
        out0 = motor_outputs(speeds0, k)  # thrusts (n), torques (3n), motor thrusts (4n) of the start speeds
        self._speed = self.DeclareDiscreteState(BasicVector(speeds0))
        self._thrust = self.DeclareDiscreteState(BasicVector(out0[0:n]))
        self._torque = self.DeclareDiscreteState(BasicVector(out0[n : 4 * n]))
        self._motor = self.DeclareDiscreteState(BasicVector(out0[4 * n :]))
        self._cmd_port = self.DeclareVectorInputPort("motor_command", 4 * n)
        self.DeclarePeriodicDiscreteUpdateEvent(dt, 0.0, self._update)
        motor_tick(readonly(speeds0), np.zeros(4 * n), 0.0, k)  # load the kernel at build time (_update's types)
        self.DeclareStateOutputPort("thrust", self._thrust)
        self.DeclareStateOutputPort("torque", self._torque)
        self.DeclareStateOutputPort("motor_thrust", self._motor)

    def _update(self, context, discrete_state):
        out = motor_tick(
            context.get_discrete_state(self._speed).get_value(), self._cmd_port.Eval(context), context.get_time(),
            self._k,
        )  # fmt: skip
        n = self._n
        discrete_state.set_value(self._speed, out[0 : 4 * n])
        discrete_state.set_value(self._thrust, out[4 * n : 5 * n])
        discrete_state.set_value(self._torque, out[5 * n : 8 * n])
        discrete_state.set_value(self._motor, out[8 * n :])


# the motors' parameters, a row per sub-aircraft (MotorDynamics._k): one motor's full thrust (N), the thrust curve
# factor, the lag's step fractions up and down, the failure time (s, inf: none), then the FRD effectiveness rows
# roll, pitch, yaw, thrust_z per newton of each motor (4 x 4, row after row)
_K_FMAX, _K_CURVE, _K_UP, _K_DOWN, _K_FAIL, _K_B = 0, 1, 2, 3, 4, 5
_K_SIZE = 21


@jitable
def _write_outputs(speeds: np.ndarray, k: np.ndarray, out: np.ndarray, at: int) -> None:
    """Thrusts (n, N), body torques (3n, N·m, FLU) and motor thrusts (4n, N) of the rotor speeds, into ``out[at:]``."""
    n = k.shape[0]
    b = _K_B
    for i in range(n):
        fm = k[i, _K_FMAX]
        s0, s1, s2, s3 = speeds[4 * i], speeds[4 * i + 1], speeds[4 * i + 2], speeds[4 * i + 3]
        f0, f1, f2, f3 = fm * s0 * s0, fm * s1 * s1, fm * s2 * s2, fm * s3 * s3
        out[at + i] = -(k[i, b + 12] * f0 + k[i, b + 13] * f1 + k[i, b + 14] * f2 + k[i, b + 15] * f3)
        # FRD to FLU: (x, −y, −z)
        t = at + n + 3 * i
        out[t] = k[i, b] * f0 + k[i, b + 1] * f1 + k[i, b + 2] * f2 + k[i, b + 3] * f3
        out[t + 1] = -(k[i, b + 4] * f0 + k[i, b + 5] * f1 + k[i, b + 6] * f2 + k[i, b + 7] * f3)
        out[t + 2] = -(k[i, b + 8] * f0 + k[i, b + 9] * f1 + k[i, b + 10] * f2 + k[i, b + 11] * f3)
        m = at + 4 * n + 4 * i
        out[m], out[m + 1], out[m + 2], out[m + 3] = f0, f1, f2, f3


@kernel
def motor_outputs(speeds: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Thrusts (n), torques (3n) and motor thrusts (4n) of the rotor speeds (4n), concatenated (compiled)."""
    out = np.empty(8 * k.shape[0])
    _write_outputs(speeds, k, out, 0)
    return out


@kernel
def motor_tick(s: np.ndarray, x: np.ndarray, t: float, k: np.ndarray) -> np.ndarray:
    """One rate-loop tick of :class:`MotorDynamics` (compiled): the rotor speeds ``s`` (4n) after the ESC commands
    ``x`` (4n) held over the tick, at time ``t`` (s), for the parameters ``k`` [n, _K_SIZE]; returns the new
    speeds (4n) and their :func:`motor_outputs` (8n), concatenated."""
    n = k.shape[0]
    out = np.empty(12 * n)
    for i in range(n):
        fac, up, down = k[i, _K_CURVE], k[i, _K_UP], k[i, _K_DOWN]
        failed = t >= k[i, _K_FAIL]
        for j in range(4 * i, 4 * i + 4):
            xj = x[j]
            xk = 0.0 if failed or not math.isfinite(xj) else min(max(xj, 0.0), 1.0)
            target = math.sqrt(fac * xk * xk + (1.0 - fac) * xk)  # thrust_curve, on floats
            out[j] = s[j] + (up if target > s[j] else down) * (target - s[j])
    _write_outputs(out[0 : 4 * n], k, out, 4 * n)
    return out
