"""The sub-aircraft's motors: rotor speed lag, thrust curve, and the thrust and torque they produce."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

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
        self._f_max = [s.motors.motor_thrust_max for s in assembly.subs]
        self._curve = [s.motor_thrust_curve for s in assembly.subs]
        self._a_up = [1.0 - math.exp(-dt / s.motor_time_constant_up) for s in assembly.subs]
        self._a_down = [1.0 - math.exp(-dt / s.motor_time_constant_down) for s in assembly.subs]
        self._fail = [math.inf if t is None else float(t) for t in (fail_times or [None] * n)]
        # FRD effectiveness per newton of each motor, rows roll, pitch, yaw, thrust_z (ava_drake.mixer)
        self._B = [tuple(tuple(r) for r in s.motors.B[[0, 1, 2, 5]].tolist()) for s in assembly.subs]
        t0 = np.zeros(n) if initial_thrust is None else np.asarray(initial_thrust, dtype=float)
        s0 = [math.sqrt(min(max(t0[i] / (4.0 * self._f_max[i]), 0.0), 1.0)) for i in range(n)]
        speeds0 = np.repeat(s0, 4)
        thrust0, torque0, motor0 = self._outputs(speeds0.tolist())
        self._speed = self.DeclareDiscreteState(BasicVector(speeds0))
        self._thrust = self.DeclareDiscreteState(BasicVector(np.array(thrust0)))
        self._torque = self.DeclareDiscreteState(BasicVector(np.array(torque0)))
        self._motor = self.DeclareDiscreteState(BasicVector(np.array(motor0)))
        self._cmd_port = self.DeclareVectorInputPort("motor_command", 4 * n)
        self.DeclarePeriodicDiscreteUpdateEvent(dt, 0.0, self._update)
        self.DeclareStateOutputPort("thrust", self._thrust)
        self.DeclareStateOutputPort("torque", self._torque)
        self.DeclareStateOutputPort("motor_thrust", self._motor)

    def _outputs(self, speeds: list[float]) -> tuple[list[float], list[float], list[float]]:
        thrust, torque, motor = [], [], []
        for i in range(self._n):
            fm = self._f_max[i]
            s0, s1, s2, s3 = speeds[4 * i : 4 * i + 4]
            f = (fm * s0 * s0, fm * s1 * s1, fm * s2 * s2, fm * s3 * s3)
            (a0, a1, a2, a3), (b0, b1, b2, b3), (c0, c1, c2, c3), (d0, d1, d2, d3) = self._B[i]
            thrust.append(-(d0 * f[0] + d1 * f[1] + d2 * f[2] + d3 * f[3]))
            # FRD to FLU: (x, −y, −z)
            torque.extend(
                (
                    a0 * f[0] + a1 * f[1] + a2 * f[2] + a3 * f[3],
                    -(b0 * f[0] + b1 * f[1] + b2 * f[2] + b3 * f[3]),
                    -(c0 * f[0] + c1 * f[1] + c2 * f[2] + c3 * f[3]),
                )
            )
            motor.extend(f)
        return thrust, torque, motor

    def _update(self, context, discrete_state):
        s = context.get_discrete_state(self._speed).get_value().tolist()
        x = self._cmd_port.Eval(context).tolist()
        t = context.get_time()
        out = []
        for i in range(self._n):
            fac, up, down = self._curve[i], self._a_up[i], self._a_down[i]
            failed = t >= self._fail[i]
            for k in range(4 * i, 4 * i + 4):
                xk = 0.0 if failed or not math.isfinite(x[k]) else min(max(x[k], 0.0), 1.0)
                target = math.sqrt(fac * xk * xk + (1.0 - fac) * xk)  # thrust_curve, on floats
                out.append(s[k] + (up if target > s[k] else down) * (target - s[k]))
        thrust, torque, motor = self._outputs(out)
        discrete_state.set_value(self._speed, np.array(out))
        discrete_state.set_value(self._thrust, np.array(thrust))
        discrete_state.set_value(self._torque, np.array(torque))
        discrete_state.set_value(self._motor, np.array(motor))
