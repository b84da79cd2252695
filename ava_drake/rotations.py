"""The project's one rotation helper module.

Every rotation the project computes goes through here: thin wrappers around
``pydrake.math`` (RotationMatrix, RollPitchYaw) for conversions, and a few
numpy kernels for the simulation hot path (quaternion products and the hat/vee
maps), where constructing pydrake objects per call would cost more than the math.
The frame change to PX4's NED/FRD happens only at the hardware boundary (the CAN wire,
``hardware_interface/codec.py``; the FMU's MAVLink link, ``hardware_interface/fmu/frames.py``); its two
matrices, :data:`R_NED_ENU` and :data:`R_FRD_FLU`, are defined once, here.

Conventions (``../shared/DESIGN.md`` §2): quaternions are (w, x, y, z) as in Drake;
``R_AB`` maps vectors expressed in B to vectors expressed in A; roll-pitch-yaw is
Drake's ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RollPitchYaw, RotationMatrix

from .jit import jitable

# ENU <-> NED swaps x and y and negates z; FLU <-> FRD negates y and z (DESIGN.md §2, as MAVROS). Each is
# a rotation (det +1) and its own inverse: R_NED_ENU = R_ENU_NED, R_FRD_FLU = R_FLU_FRD.
R_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
R_FRD_FLU = np.diag([1.0, -1.0, -1.0])

__all__ = [
    "hat",
    "vee",
    "quat_multiply",
    "as_floats",
    "quat_multiply_f",
    "quat_to_rotmat_f",
    "quat_normalize_f",
    "quat_from_two_vectors_f",
    "quat_derivative_f",
    "rotmat_to_quat_f",
    "quat_conjugate",
    "quat_normalize",
    "quat_to_rotmat",
    "rotmat_to_quat",
    "quat_from_two_vectors",
    "rpy_to_rotmat",
    "rotmat_to_rpy",
    "rpy_rates_to_body_rates",
    "rotation_angle",
    "quat_derivative",
    "quat_z_axes",
    "cross3",
    "so3_log",
    "so3_log_batch",
    "so3_right_jacobian_inv_batch",
    "rpy_to_quat_batch",
    "quat_to_rotmat_batch",
    "so3_right_jacobian_inv",
    "quaternion_object",
    "hat_casadi",
    "cayley_casadi",
]


def as_floats(a: Any) -> list[float]:
    """The entries of a small vector as Python floats: scalar math on them beats numpy's per-call
    overhead by 2-5x for 3- and 4-vectors (the simulation's hot path)."""
    return a.tolist() if isinstance(a, np.ndarray) else [float(v) for v in a]


def hat(a: np.ndarray) -> np.ndarray:
    """The hat map: ``hat(a) @ b == cross(a, b)``."""
    a0, a1, a2 = as_floats(a)
    return np.array([[0.0, -a2, a1], [a2, 0.0, -a0], [-a1, a0, 0.0]])


def vee(S: np.ndarray) -> np.ndarray:
    """The inverse of :func:`hat` (reads the skew part; no symmetry check)."""
    return np.array([S[2, 1], S[0, 2], S[1, 0]], dtype=float)


def quat_multiply(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Hamilton product ``q ⊗ r`` of (w, x, y, z) quaternions."""
    return np.array(quat_multiply_f(as_floats(q), as_floats(r)))


@jitable
def quat_multiply_f(q: Sequence[float], r: Sequence[float]) -> tuple[float, float, float, float]:
    """:func:`quat_multiply` on Python floats (a 4-tuple in, a 4-tuple out)."""
    w0, x0, y0, z0 = q
    w1, x1, y1, z1 = r
    return (
        w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1,
        w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
        w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1,
        w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1,
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion)."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


@jitable
def quat_normalize_f(q: Sequence[float]) -> tuple[float, float, float, float]:
    """:func:`quat_normalize` on Python floats."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-12:  # a constant message: the compiled kernels raise it too
        raise ValueError("a quaternion cannot be normalised: its norm is zero, below 1e-12 or not finite")
    return w / n, x / n, y / n, z / n


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """``q / |q|``; raises ValueError on a zero or non-finite quaternion (naming it and its norm)."""
    qf = as_floats(q)
    n = math.sqrt(sum(v * v for v in qf))
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {list(qf)} cannot be normalised (norm {n})")
    return np.array(quat_normalize_f(qf))


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a (w, x, y, z) quaternion (normalised first); raises ValueError naming a zero or
    non-finite quaternion and its norm."""
    qf = as_floats(q)
    n2 = sum(v * v for v in qf)
    if not (1e-24 <= n2 < math.inf):
        raise ValueError(f"quaternion {list(qf)} cannot be normalised (norm {math.sqrt(n2) if n2 >= 0 else n2})")
    return np.array(quat_to_rotmat_f(qf)).reshape(3, 3)


@jitable
def quat_to_rotmat_f(q: Sequence[float]) -> tuple[float, ...]:
    """:func:`quat_to_rotmat` on Python floats: the matrix row-major as a 9-tuple."""
    w, x, y, z = q
    n2 = w * w + x * x + y * y + z * z
    if not (1e-24 <= n2 < math.inf):  # a constant message: the compiled kernels raise it too
        raise ValueError("a quaternion cannot be normalised: its norm is zero, below 1e-12 or not finite")
    s = 2.0 / n2
    return (
        1.0 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y),
        s * (x * y + w * z), 1.0 - s * (x * x + z * z), s * (y * z - w * x),
        s * (x * z - w * y), s * (y * z + w * x), 1.0 - s * (x * x + y * y),
    )  # fmt: skip


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """(w, x, y, z) unit quaternion of a rotation matrix, with w >= 0 (as Drake's, to rounding; tested).

    Shepperd's method (:func:`rotmat_to_quat_f`), in scalar floats: about 2 µs instead of pydrake's 5 µs.
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(R, dtype=float).tolist()
    return np.array(rotmat_to_quat_f(m00, m01, m02, m10, m11, m12, m20, m21, m22))


@jitable
def rotmat_to_quat_f(
    m00: float, m01: float, m02: float, m10: float, m11: float, m12: float, m20: float, m21: float, m22: float
) -> tuple[float, float, float, float]:
    """:func:`rotmat_to_quat` of the matrix given row by row, on floats: the largest of w, x, y, z is taken from the
    diagonal (Shepperd), the result normalised with w >= 0."""
    tr = m00 + m11 + m22
    if tr >= m00 and tr >= m11 and tr >= m22:
        s = 2.0 * math.sqrt(1.0 + tr)
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 >= m11 and m00 >= m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 >= m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    k = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0:
        k = -k
    return w * k, x * k, y * k, z * k


def quat_from_two_vectors(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest-arc unit quaternion rotating direction ``a`` onto direction ``b``.

    Both are expressed in the same frame; for antiparallel vectors the rotation is
    by pi about an axis orthogonal to ``a`` (as PX4's ``Quatf(v1, v2)``).
    """
    return np.array(quat_from_two_vectors_f(as_floats(a), as_floats(b)))


@jitable
def quat_from_two_vectors_f(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    """:func:`quat_from_two_vectors` on Python floats."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    na = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    nb = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    a0, a1, a2 = a0 / na, a1 / na, a2 / na
    b0, b1, b2 = b0 / nb, b1 / nb, b2 / nb
    d = a0 * b0 + a1 * b1 + a2 * b2
    if d < -1.0 + 1e-9:
        c0, c1, c2 = 0.0, a2, -a1  # a × e_x
        if math.sqrt(c1 * c1 + c2 * c2) < 1e-6:
            c0, c1, c2 = -a2, 0.0, a0  # a × e_y
        nc = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        return 0.0, c0 / nc, c1 / nc, c2 / nc
    w, x, y, z = 1.0 + d, a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return w / n, x / n, y / n, z / n


def rpy_to_rotmat(rpy: np.ndarray) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` from [roll, pitch, yaw] in rad (equals Drake's RollPitchYaw; tested)."""
    r, p, y = as_floats(rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rotmat_to_rpy(R: np.ndarray) -> np.ndarray:
    """[roll, pitch, yaw] in rad of a rotation matrix (Drake's convention)."""
    return RollPitchYaw(RotationMatrix(np.asarray(R, dtype=float))).vector()


def rpy_rates_to_body_rates(rpy: np.ndarray, rpy_dt: np.ndarray, rpy_ddt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body-frame angular velocity and acceleration of ``R = Rz Ry Rx`` (rad/s, rad/s²).

    The velocity equals Drake's ``RollPitchYaw.CalcAngularVelocityInChildFromRpyDt``
    (tested); the acceleration is its exact time derivative.
    """
    r, p, _ = rpy
    dr, dp, dy = rpy_dt
    ddr, ddp, ddy = rpy_ddt
    sr, cr, sp, cp = np.sin(r), np.cos(r), np.sin(p), np.cos(p)
    w = np.array([dr - dy * sp, dp * cr + dy * cp * sr, -dp * sr + dy * cp * cr])
    a = np.array(
        [
            ddr - ddy * sp - dy * dp * cp,
            ddp * cr - dp * dr * sr + ddy * cp * sr - dy * dp * sp * sr + dy * dr * cp * cr,
            -ddp * sr - dp * dr * cr + ddy * cp * cr - dy * dp * sp * cr - dy * dr * cp * sr,
        ]
    )
    return w, a


def rotation_angle(R_AB: np.ndarray) -> float:
    """Angle in rad (0..pi) of the rotation ``R_AB``."""
    c = 0.5 * (float(R_AB[0, 0] + R_AB[1, 1] + R_AB[2, 2]) - 1.0)
    return math.acos(min(max(c, -1.0), 1.0)) if c == c else math.nan


def quat_derivative(q: np.ndarray, w_B: np.ndarray) -> np.ndarray:
    """``q̇ = ½ q ⊗ (0, w_B)`` for body-frame angular velocity ``w_B`` (rad/s)."""
    return np.array(quat_derivative_f(as_floats(q), as_floats(w_B)))


@jitable
def quat_derivative_f(q: Sequence[float], w_B: Sequence[float]) -> tuple[float, float, float, float]:
    """:func:`quat_derivative` on Python floats."""
    w, x, y, z = q
    p, qq, r = w_B
    return (
        0.5 * (-x * p - y * qq - z * r),
        0.5 * (w * p + y * r - z * qq),
        0.5 * (w * qq + z * p - x * r),
        0.5 * (w * r + x * qq - y * p),
    )


def quaternion_object(q: np.ndarray) -> Quaternion:
    """A pydrake ``Quaternion`` (normalised) for APIs that want one."""
    return Quaternion(quat_normalize(np.asarray(q, dtype=float)))


@jitable
def quat_z_axis_f(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """``R e3`` of the (w, x, y, z) quaternion (normalised first), on Python floats."""
    s = 2.0 / (w * w + x * x + y * y + z * z)
    return s * (x * z + w * y), s * (y * z - w * x), 1.0 - s * (x * x + y * y)


def quat_z_axes(Q: np.ndarray) -> np.ndarray:
    """Third columns ``R e3`` of the rotations of an [n, 4] array of quaternions (normalised first)."""
    rows = np.asarray(Q, dtype=float).tolist()
    # scalar code: faster than numpy's vectorised ops for the n <= 100 of an assembly
    return np.array([quat_z_axis_f(*q) for q in rows]).reshape(len(rows), 3)


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a × b`` for 3-vectors (numpy's ``cross`` costs ~20 µs of axis handling per call)."""
    a0, a1, a2 = as_floats(a)
    b0, b1, b2 = as_floats(b)
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def rpy_to_quat_batch(rpy: np.ndarray) -> np.ndarray:
    """[K, 4] quaternions (w >= 0) of ``Rz(y) Ry(p) Rx(r)`` for [K, 3] roll-pitch-yaw (rad)."""
    h = 0.5 * np.asarray(rpy, dtype=float)
    cr, sr = np.cos(h[:, 0]), np.sin(h[:, 0])
    cp, sp = np.cos(h[:, 1]), np.sin(h[:, 1])
    cy, sy = np.cos(h[:, 2]), np.sin(h[:, 2])
    q = np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=1,
    )
    return np.where(q[:, :1] < 0, -q, q)


def quat_to_rotmat_batch(Q: np.ndarray) -> np.ndarray:
    """[K, 3, 3] rotation matrices of [K, 4] quaternions (normalised first)."""
    Q = np.asarray(Q, dtype=float)
    Q = Q / np.linalg.norm(Q, axis=1, keepdims=True)
    w, x, y, z = Q.T
    R = np.empty((Q.shape[0], 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def so3_log_batch(R: np.ndarray) -> np.ndarray:
    """[K, 3] rotation vectors of [K, 3, 3] rotations (see :func:`so3_log`): vectorised for the small and
    general angles (the MPC's horizon, every step), :func:`so3_log` itself for those within 1e-4 rad of pi."""
    R = np.asarray(R, dtype=float)
    if not len(R):
        return np.zeros((0, 3))
    c = np.clip(0.5 * (R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1.0), -1.0, 1.0)
    th = np.arccos(c)
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    small = th < 1e-6
    scale = np.where(small, 0.5, th / (2.0 * np.sin(np.where(small, 1.0, th))))
    out = scale[:, None] * w
    for k in np.flatnonzero(th > math.pi - 1e-4):
        out[k] = so3_log(R[k])
    return out


def so3_right_jacobian_inv_batch(phi: np.ndarray) -> np.ndarray:
    """[K, 3, 3] inverse right Jacobians of [K, 3] rotation vectors."""
    phi = np.asarray(phi, dtype=float)
    th = np.linalg.norm(phi, axis=1)
    P = np.zeros((len(phi), 3, 3))
    P[:, 0, 1], P[:, 0, 2], P[:, 1, 2] = -phi[:, 2], phi[:, 1], -phi[:, 0]
    P[:, 1, 0], P[:, 2, 0], P[:, 2, 1] = phi[:, 2], -phi[:, 1], phi[:, 0]
    safe = np.where(th < 1e-5, 1.0, th)
    coef = np.where(
        th < 1e-5,
        1.0 / 12.0,
        np.where(
            th < math.pi - 1e-9, 1.0 / safe**2 - (1.0 + np.cos(safe)) / (2.0 * safe * np.sin(safe)), 1.0 / safe**2
        ),
    )
    return np.eye(3)[None] + 0.5 * P + coef[:, None, None] * (P @ P)


def so3_log(R: np.ndarray) -> np.ndarray:
    """The rotation vector φ (rad) with ``exp(φ^) = R``, |φ| <= pi."""
    c = 0.5 * (float(np.trace(R)) - 1.0)
    c = min(1.0, max(-1.0, c))
    th = math.acos(c)
    w = vee(R - R.T)  # = 2 sin(th) axis
    if th < 1e-6:
        return 0.5 * w
    if th > math.pi - 1e-4:
        # near pi: axis from the symmetric part, sign from the skew part
        B = 0.5 * (R + np.eye(3))
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / math.sqrt(max(B[k, k], 1e-300))
        if axis @ w < 0:
            axis = -axis
        return th * axis / np.linalg.norm(axis)
    return th / (2.0 * math.sin(th)) * w


def so3_right_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """Inverse right Jacobian of SO(3): ``log(exp(φ^) exp(δ^)) ≈ φ + J_r⁻¹(φ) δ``."""
    th = float(np.linalg.norm(phi))
    P = hat(phi)
    if th < 1e-5:
        return np.eye(3) + 0.5 * P + (1.0 / 12.0) * P @ P
    coef = 1.0 / th**2 - (1.0 + math.cos(th)) / (2.0 * th * math.sin(th)) if th < math.pi - 1e-9 else 1.0 / th**2
    return np.eye(3) + 0.5 * P + coef * P @ P


# --------------------------------------------------------------------------- CasADi forms (the MPC's model)


def hat_casadi(w):  # noqa: ANN001, ANN201  (CasADi SX/MX in, out)
    """:func:`hat` for a CasADi 3-vector."""
    import casadi as ca  # CasADi (65 ms to import, measured): only the MPC's model calls these variants

    return ca.vertcat(ca.horzcat(0, -w[2], w[1]), ca.horzcat(w[2], 0, -w[0]), ca.horzcat(-w[1], w[0], 0))


def cayley_casadi(w):  # noqa: ANN001, ANN201
    """The Cayley map ``I + 4/(4 + |w|²)(ŵ + ŵ²/2)``: a rotation by ≈ |w| about w, exactly orthogonal and
    smooth at w = 0 (so CasADi's derivatives exist everywhere), for a CasADi 3-vector."""
    import casadi as ca  # CasADi (65 ms to import, measured): only the MPC's model calls these variants

    W = hat_casadi(w)
    return ca.DM.eye(3) + (4.0 / (4.0 + ca.dot(w, w))) * (W + 0.5 * ca.mtimes(W, W))
