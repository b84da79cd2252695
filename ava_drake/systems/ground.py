"""The floor under the landing gear: penalty contact of the platform's feet (``payload.landing_gear``)."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from ..errors import AvaInputError
from ..params import Assembly
from ..rotations import quat_to_rotmat, quat_to_rotmat_f
from ..state import PAYLOAD_STATE_SIZE

CONTACT_STATUS_SIZE = 2  # feet in contact, deepest penetration (m)


def lowest_foot_height(assembly: Assembly, x: np.ndarray) -> float:
    """World z (m) of the landing gear's lowest foot for ``payload_state`` x; inf without a gear."""
    if assembly.landing_gear is None:
        return math.inf
    R = quat_to_rotmat(np.asarray(x[3:7], dtype=float))
    return float(x[2] + ((assembly.landing_gear.feet_P - assembly.h_c) @ R[2]).min())


class GroundContact(LeafSystem):
    """A flat, level floor at world height ``ground_height`` pushing on the landing gear's feet.

    .. pydrake_system::

        name: GroundContact
        input_ports:
        - payload_state
        output_ports:
        - ground_wrench
        - contact_status

    Each foot k is a point of the platform at ``r_k = foot_k − h_c`` (F1, from the AVA COM; the feet are given in
    F2 from the payload COM). At world position ``p_k = p_WC + R_WP r_k`` and velocity ``v_k = v_WC + R_WP (w × r_k)``,
    with penetration ``d = ground_height − p_k,z`` > 0 it feels

    - a normal force ``N = k d − c v_k,z`` along +z, clamped at >= 0 (a Kelvin-Voigt penalty spring-damper: the
      floor pushes, never pulls), k and c per foot from the gear;
    - a friction force ``−μ N v_t / max(|v_t|, v_s)`` against its horizontal velocity v_t: Coulomb's ``μ N`` while
      sliding faster than the slip speed v_s, growing linearly below it (regularised, so a foot at rest feels
      none and no stick state is needed).

    Assumed: the floor is rigid, flat and level; each foot is a point (no rolling or spin friction); the
    quadrotors never touch the floor (only the feet do). A penalty model sinks the feet by ``m g / (k · feet)`` at
    rest; the assembly file chooses k so that this is millimetres.

    Input ports:
      - ``payload_state`` (13): the AVA (``ava_drake.state``), required.

    Output ports:
      - ``ground_wrench`` (6): f_W (N, world) and tau_P (N·m, F1, about the AVA COM), the sum over the feet: the
        convention of :class:`~ava_drake.systems.plant.PayloadDynamics`'s ``disturbance_wrench`` input.
      - ``contact_status`` (2): [0] the number of feet in contact (penetration > 0), [1] the deepest penetration
        (m; negative: the lowest foot's clearance above the floor).
    """

    def __init__(self, assembly: Assembly, ground_height: float = 0.0):
        super().__init__()
        gear = assembly.landing_gear
        if gear is None:
            raise AvaInputError(
                f"assembly '{assembly.name}' has no landing gear: ground contact needs payload.landing_gear in the "
                "assembly file (feet, stiffness, damping, friction, slip_speed), or set envelope.ground_contact false"
            )
        self.gear = gear
        self.ground_height = float(ground_height)
        self.r_P = gear.feet_P - assembly.h_c  # m, [k, 3] feet from the AVA COM, F1
        self._r_f = tuple(tuple(r) for r in self.r_P.tolist())
        self._k, self._c, self._mu, self._vs = gear.stiffness, gear.damping, gear.friction, gear.slip_speed
        self._x_port = self.DeclareVectorInputPort("payload_state", PAYLOAD_STATE_SIZE)
        inputs = {self._x_port.ticket()}
        self.DeclareVectorOutputPort("ground_wrench", 6, self._calc_wrench, prerequisites_of_calc=inputs)
        self.DeclareVectorOutputPort(
            "contact_status", CONTACT_STATUS_SIZE, self._calc_status, prerequisites_of_calc=inputs
        )

    def foot_heights(self, x: np.ndarray | list[float]) -> list[float]:
        """World z of each foot (m) for ``payload_state`` x (scalar code: the monitor calls it every step)."""
        xl = x.tolist() if isinstance(x, np.ndarray) else x
        w, qx, qy, qz = xl[3:7]
        s = 1.0 / (w * w + qx * qx + qy * qy + qz * qz)
        # third row of R_WP
        r20, r21, r22 = 2 * s * (qx * qz - w * qy), 2 * s * (qy * qz + w * qx), 1 - 2 * s * (qx * qx + qy * qy)
        pz = xl[2]
        return [pz + r20 * a + r21 * b + r22 * c for a, b, c in self._r_f]

    def foot_positions(self, x: np.ndarray) -> np.ndarray:
        """[k, 3] world positions of the feet (m)."""
        R = quat_to_rotmat(x[3:7])
        return x[0:3] + self.r_P @ R.T

    def wrench(self, x: np.ndarray | list[float]) -> tuple[np.ndarray, int, float]:
        """(f_W, tau_P) as a 6-vector (N, N·m), the feet in contact and the deepest penetration (m) for state x.

        Scalar code (three derivative evaluations per integration step call it)."""
        xl = x.tolist() if isinstance(x, np.ndarray) else list(x)
        z = self.foot_heights(xl)
        depth = self.ground_height - min(z)
        if depth <= 0.0:  # airborne: the common case in flight
            return np.zeros(6), 0, depth
        R = quat_to_rotmat_f(xl[3:7])
        w0, w1, w2 = xl[10:13]
        vx, vy, vz = xl[7:10]
        f = [0.0, 0.0, 0.0]
        tau = [0.0, 0.0, 0.0]
        feet = 0
        k, c, mu, vs = self._k, self._c, self._mu, self._vs
        for (r0, r1, r2), zk in zip(self._r_f, z, strict=True):
            d = self.ground_height - zk
            if d <= 0.0:
                continue
            feet += 1
            # foot velocity: v + R (w x r)
            c0, c1, c2 = w1 * r2 - w2 * r1, w2 * r0 - w0 * r2, w0 * r1 - w1 * r0
            ux = vx + R[0] * c0 + R[1] * c1 + R[2] * c2
            uy = vy + R[3] * c0 + R[4] * c1 + R[5] * c2
            uz = vz + R[6] * c0 + R[7] * c1 + R[8] * c2
            N = k * d - c * uz
            if N <= 0.0:  # separating faster than the spring pushes: the floor does not pull
                continue
            g = -mu * N / max(math.hypot(ux, uy), vs)
            Fx, Fy, Fz = g * ux, g * uy, N
            f[0] += Fx
            f[1] += Fy
            f[2] += Fz
            # the force in F1 (R^T F), then r x F
            P0 = R[0] * Fx + R[3] * Fy + R[6] * Fz
            P1 = R[1] * Fx + R[4] * Fy + R[7] * Fz
            P2 = R[2] * Fx + R[5] * Fy + R[8] * Fz
            tau[0] += r1 * P2 - r2 * P1
            tau[1] += r2 * P0 - r0 * P2
            tau[2] += r0 * P1 - r1 * P0
        return np.array([*f, *tau]), feet, depth

    def _calc_wrench(self, context, output):
        output.SetFromVector(self.wrench(self._x_port.Eval(context))[0])

    def _calc_status(self, context, output):
        _, feet, depth = self.wrench(self._x_port.Eval(context))
        output.SetFromVector(np.array([float(feet), depth]))
