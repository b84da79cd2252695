"""The ball joints' stops: a one-sided spring-damper couple between a quadrotor and the platform."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from ..jit import kernel
from ..params import Assembly
from ..rotations import quat_to_rotmat, quat_to_rotmat_batch, quat_z_axis_f
from ..state import PAYLOAD_STATE_SIZE, SUB_STATE_SIZE


def stop_couples(
    R_WP: np.ndarray,
    w_WP_P: np.ndarray,
    R_WB: np.ndarray,
    w_WB_B: np.ndarray,
    cone: np.ndarray,
    stiffness: np.ndarray,
    damping: np.ndarray,
) -> np.ndarray:
    """The stop couple on each quadrotor [n, 3], N·m, world frame (the platform receives the negative sum).

    ``R_WP`` (3, 3) and ``w_WP_P`` (3, rad/s, F1): the platform; ``R_WB`` [n, 3, 3] and ``w_WB_B`` [n, 3]
    (rad/s, body): the quadrotors; ``cone`` (n, rad), ``stiffness`` (n, N·m/rad), ``damping`` (n, N·m·s/rad).

    With z_i = R_WB_i e3 the thrust axis, n = R_WP e3 the platform normal and θ_i = acos(z_i · n):
    past the cone (θ_i > cone_i) the couple is ``m_i a_i`` about a_i = (z_i × n)/|z_i × n|, the axis
    about which a positive rotation of the quadrotor returns z_i towards n, with
    m_i = max(0, k_i (θ_i − cone_i) + c_i θ̇_i) and θ̇_i = −(ω_i − ω_0) · a_i (ω in world): a contact that
    pushes and never pulls. Inside the cone it is exactly zero.
    """
    n_W = R_WP[:, 2]
    z_W = R_WB[:, :, 2]
    cos_t = np.clip(z_W @ n_W, -1.0, 1.0)
    theta = np.arccos(cos_t)
    out = np.zeros((len(cone), 3))
    hit = theta > cone
    if not hit.any():
        return out
    w0_W = R_WP @ w_WP_P
    for i in np.flatnonzero(hit):
        a = np.cross(z_W[i], n_W)
        s = float(np.linalg.norm(a))
        if s < 1e-12:  # upside down (θ = π): any axis in the platform plane returns it
            a = R_WP[:, 0]
        else:
            a = a / s
        wi_W = R_WB[i] @ w_WB_B[i]
        theta_dot = -float((wi_W - w0_W) @ a)
        m = stiffness[i] * (theta[i] - cone[i]) + damping[i] * theta_dot
        if m > 0.0:
            out[i] = m * a
    return out


@kernel
def every_axis_inside(x: np.ndarray, subs: np.ndarray, cos_cone: np.ndarray) -> bool:
    """Whether every quadrotor's thrust axis z_i is inside its cone about the platform normal n (z_i · n >=
    cos cone_i), for ``payload_state`` x (13) and ``sub_states`` (7n): the stops' common case, compiled."""
    n0, n1, n2 = quat_z_axis_f(x[3], x[4], x[5], x[6])
    for i in range(cos_cone.shape[0]):
        z0, z1, z2 = quat_z_axis_f(subs[7 * i], subs[7 * i + 1], subs[7 * i + 2], subs[7 * i + 3])
        if z0 * n0 + z1 * n1 + z2 * n2 < cos_cone[i]:
            return False
    return True


class JointStops(LeafSystem):
    """The cone of each ball joint as a hard stop: a one-sided spring-damper couple (DESIGN.md §8).

    .. pydrake_system::

        name: JointStops
        input_ports:
        - payload_state
        - sub_states
        output_ports:
        - stop_torque
        - platform_stop_torque

    When quadrotor i's thrust axis leaves its cone about the platform normal, a couple acts on the
    quadrotor (+τ_i) and on the platform (−τ_i) about the axis that returns it (:func:`stop_couples`).
    Equal and opposite, so the assembly's angular momentum is conserved; inside the cone it is zero,
    so a run that never reaches a stop is unchanged. Stiffness k_i and damping c_i per sub-aircraft
    from the assembly file (``joint_stop_stiffness``, ``joint_stop_damping``).

    Input ports (both required):
      - ``payload_state`` (13): the platform (only R_WP and w_WP_P are read).
      - ``sub_states`` (7n): the quadrotors' ``sub_state`` (q_WB, w_WB_B).

    Output ports:
      - ``stop_torque`` (3n): τ_i on each quadrotor, N·m, world frame.
      - ``platform_stop_torque`` (3): −Σ τ_i on the platform, N·m, in F1.
    """

    def __init__(self, assembly: Assembly):
        super().__init__()
        self._n = n = assembly.n
        self._cone = np.array([s.cone_half_angle for s in assembly.subs])
        self._k = np.array([s.stop_stiffness for s in assembly.subs])
        self._c = np.array([s.stop_damping for s in assembly.subs])
        self._cos_cone = np.cos(self._cone)
        every_axis_inside(np.array([0.0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0]), np.tile([1.0, 0, 0, 0, 0, 0, 0], n),
                          self._cos_cone)  # load the kernel at build time  # fmt: skip
        self._zeros = np.zeros((n, 3))
        self._zeros.flags.writeable = False
        self._x_port = self.DeclareVectorInputPort("payload_state", PAYLOAD_STATE_SIZE)
        self._subs_port = self.DeclareVectorInputPort("sub_states", SUB_STATE_SIZE * n)
        self._memo: tuple[bytes, np.ndarray] | None = None
        inputs = {self._x_port.ticket(), self._subs_port.ticket()}
        self.DeclareVectorOutputPort("stop_torque", 3 * n, self._calc_subs, prerequisites_of_calc=inputs)
        self.DeclareVectorOutputPort("platform_stop_torque", 3, self._calc_platform, prerequisites_of_calc=inputs)

    def couples(self, x: np.ndarray, subs: np.ndarray) -> np.ndarray:
        """[n, 3] N·m, world: the couple on each quadrotor for ``payload_state`` x and ``sub_states`` subs."""
        if self._inside(x, subs):  # the common case, in scalar code: every thrust axis inside its cone
            return self._zeros
        key = x.tobytes() + subs.tobytes()
        if self._memo is not None and self._memo[0] == key:
            return self._memo[1]
        s = subs.reshape(self._n, SUB_STATE_SIZE)
        R_WP = quat_to_rotmat(x[3:7])
        R_WB = quat_to_rotmat_batch(s[:, 0:4])
        out = stop_couples(R_WP, x[10:13], R_WB, s[:, 4:7], self._cone, self._k, self._c)
        self._memo = (key, out)
        return out

    def _inside(self, x: np.ndarray, subs: np.ndarray) -> bool:
        """Whether z_i · n >= cos(cone_i) for every quadrotor (:func:`every_axis_inside`, compiled)."""
        return every_axis_inside(x, subs, self._cos_cone)

    def _calc_subs(self, context, output):
        x = self._x_port.Eval(context)
        output.SetFromVector(self.couples(x, self._subs_port.Eval(context)).reshape(-1))

    def _calc_platform(self, context, output):
        x = self._x_port.Eval(context)
        tau = self.couples(x, self._subs_port.Eval(context))
        if tau is self._zeros:
            output.SetFromVector(self._zeros[0])
            return
        output.SetFromVector(quat_to_rotmat(x[3:7]).T @ -tau.sum(axis=0))
