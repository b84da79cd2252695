"""The equations of motion: the project's one source of truth for the physics.

Eqs. (1)-(5) of the paper, written once over a small array "backend" so that the
same functions evaluate with numpy (the Drake plant, ``ava_drake.systems``) and
build CasADi expressions (the MPC's prediction model, ``mpc/``). No other module
writes these equations again.

Symbols (``../shared/DESIGN.md`` §2): world E is ENU (z up); F1 is parallel to the
payload frame F2 with its origin at the AVA's COM. ``R_WP`` (the paper's R_0) maps F1
vectors to world; ``w_WP_P`` (ω_0) is the payload's angular velocity in F1;
``Y_i`` are the thrust vectors in F1 (eq. 4); ``u_0 = N Y = (F_0, τ_0)`` (eq. 5).
The disturbance ``d_0 = (f_W, τ_P)`` enters eq. (1) as a force in world (N) and a
torque in F1 (N·m); the sub-aircraft disturbance ``d_i`` enters eq. (3) as an
angular acceleration in the body frame (rad/s²), as the paper writes it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .jit import jitable
from .rotations import cross3

__all__ = [
    "NumpyOps",
    "CasadiOps",
    "thrust_vectors_P",
    "wrench_from_thrust_vectors",
    "payload_accelerations",
    "sub_aircraft_angular_acceleration",
    "payload_accelerations_f",
    "sub_aircraft_angular_acceleration_f",
    "wrench_from_sub_attitudes_f",
    "mv9",
    "rows9",
]


class NumpyOps:
    """Array backend for numeric evaluation (the Drake plant)."""

    @staticmethod
    def mv(M: Any, v: Any) -> Any:
        return M @ v

    @staticmethod
    def cross(a: Any, b: Any) -> Any:
        return cross3(a, b)

    @staticmethod
    def vec(*xs: Any) -> Any:
        return np.array(xs, dtype=float)

    @staticmethod
    def zeros3() -> Any:
        return np.zeros(3)


class CasadiOps:
    """Array backend that builds CasADi SX/MX expressions (the MPC's model)."""

    def __init__(self) -> None:
        import casadi as ca  # CasADi (65 ms to import, measured): only the MPC's symbolic model needs it

        self.ca = ca

    def mv(self, M: Any, v: Any) -> Any:
        return self.ca.mtimes(M, v)

    def cross(self, a: Any, b: Any) -> Any:
        return self.ca.cross(a, b)

    def vec(self, *xs: Any) -> Any:
        return self.ca.vertcat(*xs)

    def zeros3(self) -> Any:
        return self.ca.DM.zeros(3, 1)


def thrust_vectors_P(R_WP: Any, z_W: Any, thrust: Any, ops: Any = NumpyOps) -> Any:
    """Eq. (4): ``Y_i = R_0ᵀ R_i e3 T_i``, stacked as a 3n vector (N, in F1).

    ``z_W`` holds each sub-aircraft's thrust axis ``R_i e3`` in world: an [n, 3] array
    (numpy) or a list of 3-vectors (CasADi); ``thrust`` the n magnitudes (N).
    """
    if ops is NumpyOps:
        return ((np.asarray(z_W) * np.asarray(thrust)[:, None]) @ R_WP).reshape(-1)
    R_PW = R_WP.T
    return ops.vec(*[ops.mv(R_PW, z_W[i]) * thrust[i] for i in range(len(z_W))])


def wrench_from_thrust_vectors(N: np.ndarray, Y_P: Any, ops: Any = NumpyOps) -> tuple[Any, Any]:
    """Eq. (5): ``u_0 = N Y``, returned as (F_0, τ_0) in F1 (N, N·m)."""
    u = ops.mv(N, Y_P)
    return u[0:3], u[3:6]


def payload_accelerations(
    m_t: float,
    M_t: np.ndarray,
    M_t_inv: np.ndarray,
    gravity: float,
    R_WP: Any,
    w_WP_P: Any,
    F0_P: Any,
    tau0_P: Any,
    d_f_W: Any = None,
    d_tau_P: Any = None,
    ops: Any = NumpyOps,
) -> tuple[Any, Any]:
    """Eq. (1): the AVA COM's acceleration (world, m/s²) and ω̇_0 (F1, rad/s²).

    ``m_t v̇ + m_t g e3 = R_0 F_0 + d_f`` and ``M_t ω̇ − (M_t ω)^ ω = τ_0 + d_τ``.
    """
    a_W = ops.mv(R_WP, F0_P) * (1.0 / m_t) + ops.vec(0.0, 0.0, -gravity)
    if d_f_W is not None:
        a_W = a_W + d_f_W * (1.0 / m_t)
    h = ops.mv(M_t, w_WP_P)
    rhs = tau0_P + ops.cross(h, w_WP_P)
    if d_tau_P is not None:
        rhs = rhs + d_tau_P
    alpha_P = ops.mv(M_t_inv, rhs)
    return a_W, alpha_P


def sub_aircraft_angular_acceleration(
    J: np.ndarray, J_inv: np.ndarray, w_B: Any, tau_B: Any, d_B: Any = None, ops: Any = NumpyOps
) -> Any:
    """Eq. (3): ``ω̇_i = M_i⁻¹ (τ_i − ω_i × M_i ω_i) + d_i`` (rad/s², body frame)."""
    alpha = ops.mv(J_inv, tau_B - ops.cross(w_B, ops.mv(J, w_B)))
    if d_B is not None:
        alpha = alpha + d_B
    return alpha


# ------------------------------------------------------------- scalar specialisations (the plant's hot path)
#
# The same equations as above, for the numpy backend only, on Python floats (and, through ``jitable``, compiled
# into the plant's kernels, ``ava_drake.systems.plant``): a 3x3 matrix is a
# row-major 9-sequence, a vector a 3-sequence. For 3-vectors, scalar arithmetic costs a few hundred
# ns where each numpy call costs about 1 µs, and the plant evaluates these three times per
# integration step per system. ``tests/test_rotations_eom.py`` checks them against the generic
# functions to 1e-12.


@jitable
def rows9(a: Any, at: int = 0) -> tuple[float, float, float, float, float, float, float, float, float]:
    """The 3x3 matrix stored row-major in ``a[at:at + 9]`` as the 9-tuple :func:`mv9` takes (a kernel's arrays)."""
    return a[at], a[at + 1], a[at + 2], a[at + 3], a[at + 4], a[at + 5], a[at + 6], a[at + 7], a[at + 8]


@jitable
def mv9(M: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    m0, m1, m2, m3, m4, m5, m6, m7, m8 = M
    v0, v1, v2 = v
    return m0 * v0 + m1 * v1 + m2 * v2, m3 * v0 + m4 * v1 + m5 * v2, m6 * v0 + m7 * v1 + m8 * v2


@jitable
def sub_aircraft_angular_acceleration_f(
    J: Sequence[float], J_inv: Sequence[float], w_B: Sequence[float], tau_B: Sequence[float], d_B: Any = None
) -> tuple[float, float, float]:
    """:func:`sub_aircraft_angular_acceleration` on floats: ``J_inv (tau - w × J w) + d`` (rad/s²)."""
    w0, w1, w2 = w_B
    h0, h1, h2 = mv9(J, w_B)
    t0, t1, t2 = tau_B
    a = mv9(J_inv, (t0 - (w1 * h2 - w2 * h1), t1 - (w2 * h0 - w0 * h2), t2 - (w0 * h1 - w1 * h0)))
    if d_B is None:
        return a
    d0, d1, d2 = d_B
    return a[0] + d0, a[1] + d1, a[2] + d2


@jitable
def payload_accelerations_f(
    m_t: float,
    M_t: Sequence[float],
    M_t_inv: Sequence[float],
    gravity: float,
    R_WP: Sequence[float],
    w_WP_P: Sequence[float],
    F0_P: Sequence[float],
    tau0_P: Sequence[float],
    d_f_W: Any = None,
    d_tau_P: Any = None,
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """:func:`payload_accelerations` on floats (``R_WP``, ``M_t``, ``M_t_inv`` row-major 9-sequences)."""
    f0, f1, f2 = mv9(R_WP, F0_P)
    if d_f_W is not None:
        f0, f1, f2 = f0 + d_f_W[0], f1 + d_f_W[1], f2 + d_f_W[2]
    k = 1.0 / m_t
    a_W = (f0 * k, f1 * k, f2 * k - gravity)
    w0, w1, w2 = w_WP_P
    h0, h1, h2 = mv9(M_t, w_WP_P)
    r0 = tau0_P[0] + (h1 * w2 - h2 * w1)
    r1 = tau0_P[1] + (h2 * w0 - h0 * w2)
    r2 = tau0_P[2] + (h0 * w1 - h1 * w0)
    if d_tau_P is not None:
        r0, r1, r2 = r0 + d_tau_P[0], r1 + d_tau_P[1], r2 + d_tau_P[2]
    return a_W, mv9(M_t_inv, (r0, r1, r2))


@jitable
def wrench_from_sub_attitudes_f(
    R_WP: Sequence[float], q_subs: Sequence[float], thrust: Sequence[float], l_P: Sequence[Sequence[float]]
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Eqs. (4)-(5) on floats: ``Y_i = R_0ᵀ R_i e3 T_i`` and ``u_0 = N Y = (Σ Y_i, Σ l_i × Y_i)`` in F1.

    ``R_WP`` row-major (9), ``q_subs`` the concatenated sub-aircraft states (7 per sub-aircraft, q_WB
    first; or 4 per sub-aircraft if only quaternions), ``thrust`` T_i (N), ``l_P`` the joints from the
    AVA COM (m). Equals ``wrench_from_thrust_vectors(N, thrust_vectors_P(...))`` (tested).
    """
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = R_WP
    stride = len(q_subs) // len(thrust)
    F0 = F1 = F2 = t0 = t1 = t2 = 0.0
    for i in range(len(thrust)):
        T = thrust[i]
        k = stride * i
        w, x, y, z = q_subs[k], q_subs[k + 1], q_subs[k + 2], q_subs[k + 3]
        s = 2.0 * T / (w * w + x * x + y * y + z * z)
        z0, z1, z2 = s * (x * z + w * y), s * (y * z - w * x), T - s * (x * x + y * y)  # R_i e3 T_i, world
        Y0 = r0 * z0 + r3 * z1 + r6 * z2  # R_0ᵀ (R_i e3 T_i)
        Y1 = r1 * z0 + r4 * z1 + r7 * z2
        Y2 = r2 * z0 + r5 * z1 + r8 * z2
        l0, l1, l2 = l_P[i][0], l_P[i][1], l_P[i][2]
        F0, F1, F2 = F0 + Y0, F1 + Y1, F2 + Y2
        t0, t1, t2 = t0 + (l1 * Y2 - l2 * Y1), t1 + (l2 * Y0 - l0 * Y2), t2 + (l0 * Y1 - l1 * Y0)
    return (F0, F1, F2), (t0, t1, t2)
