"""The rotation helpers (``ava_drake.rotations``) against pydrake and hand derivations, and the equations of
motion (``ava_drake.eom``, eqs. 1-5) against hand derivations, and their numpy, scalar and CasADi forms against
each other. The one home of these tests (the kernels once had a second copy in ``test_kernels.py``)."""

from __future__ import annotations

import math
import warnings

import casadi as ca
import numpy as np
import pytest
from pydrake.common.eigen_geometry import AngleAxis, Quaternion
from pydrake.math import RollPitchYaw, RotationMatrix

from ava_drake import eom
from ava_drake.params import load_assembly
from ava_drake.rotations import (
    as_floats,
    cayley_casadi,
    cross3,
    hat,
    hat_casadi,
    quat_conjugate,
    quat_derivative,
    quat_derivative_f,
    quat_from_two_vectors,
    quat_multiply,
    quat_normalize,
    quat_to_rotmat,
    quat_to_rotmat_batch,
    quat_z_axes,
    quaternion_object,
    rotation_angle,
    rotmat_to_quat,
    rotmat_to_rpy,
    rpy_rates_to_body_rates,
    rpy_to_quat_batch,
    rpy_to_rotmat,
    so3_log,
    so3_log_batch,
    so3_right_jacobian_inv,
    so3_right_jacobian_inv_batch,
    vee,
)
from ava_drake.trajectories import SinusoidAxes, Trajectory
from diagrams.bench import ring_assembly

rng = np.random.default_rng(3)


def random_quat() -> np.ndarray:
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _quats(k: int) -> np.ndarray:
    """k unit quaternions; a quarter with w = 0 (rotations by pi) and a quarter with w = 1e-3, which reach the
    branches of Shepperd's method other than the trace's."""
    q = rng.normal(size=(k, 4))
    q[: k // 4, 0] = 0.0
    q[k // 4 : k // 2, 0] = 1e-3
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _drake_R(q: np.ndarray) -> np.ndarray:
    return RotationMatrix(Quaternion(q / np.linalg.norm(q))).matrix()


def _exp(phi: np.ndarray) -> np.ndarray:
    """exp(phî) by pydrake's AngleAxis (identity for phi = 0)."""
    th = float(np.linalg.norm(phi))
    return np.eye(3) if th == 0 else RotationMatrix(AngleAxis(th, phi / th)).matrix()


def _log(R: np.ndarray) -> np.ndarray:
    """The rotation vector of R by pydrake's AngleAxis."""
    aa = RotationMatrix(R).ToAngleAxis()
    return aa.angle() * aa.axis()


def _Rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _Ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def _Rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


# --------------------------------------------------------------------------- rotations


def test_quaternion_kernels_match_pydrake():
    for q in _quats(500):
        R_q = _drake_R(q)
        np.testing.assert_allclose(quat_to_rotmat(q), R_q, atol=1e-14)
        np.testing.assert_allclose(quat_to_rotmat(2.5 * q), R_q, atol=1e-14)  # normalised first
        np.testing.assert_allclose(quat_z_axes(q[None, :])[0], R_q[:, 2], atol=1e-14)
        np.testing.assert_allclose(quat_to_rotmat(rotmat_to_quat(R_q)), R_q, atol=1e-14)
    Q = _quats(50)
    np.testing.assert_allclose(quat_z_axes(3.0 * Q), np.array([_drake_R(q)[:, 2] for q in Q]), atol=1e-14)
    assert quat_z_axes(np.zeros((0, 4))).shape == (0, 3)
    np.testing.assert_allclose(quat_to_rotmat_batch(2.0 * Q), np.array([_drake_R(q) for q in Q]), atol=1e-14)
    for _ in range(50):
        q, r = random_quat(), random_quat()
        np.testing.assert_allclose(quat_to_rotmat(quat_multiply(q, r)), _drake_R(q) @ _drake_R(r), atol=1e-14)
        # the conjugate is the inverse: q ⊗ q* = (1, 0, 0, 0)
        np.testing.assert_allclose(quat_multiply(q, quat_conjugate(q)), [1.0, 0, 0, 0], atol=1e-15)
        a, b = rng.normal(size=3), rng.normal(size=3)
        np.testing.assert_allclose(cross3(a, b), np.cross(a, b), atol=1e-14)
        np.testing.assert_allclose(hat(a) @ b, np.cross(a, b), atol=1e-14)
        np.testing.assert_allclose(hat(a), -hat(a).T, atol=0)
        np.testing.assert_allclose(vee(hat(a)), a, atol=0)
    # Hamilton's rules by hand: i j = k, j i = -k, i i = -1
    i, j, k = np.eye(4)[1], np.eye(4)[2], np.eye(4)[3]
    np.testing.assert_array_equal(quat_multiply(i, j), k)
    np.testing.assert_array_equal(quat_multiply(j, i), -k)
    np.testing.assert_array_equal(quat_multiply(i, i), [-1.0, 0, 0, 0])
    np.testing.assert_array_equal(quat_multiply(j, k), i)
    np.testing.assert_array_equal(quat_multiply(k, i), j)


def test_rotmat_to_quat_matches_drake_in_every_branch():
    for q in _quats(2000):
        R = quat_to_rotmat(q)
        ref = RotationMatrix(R).ToQuaternion().wxyz()
        ref = ref if ref[0] >= 0 else -ref
        got = rotmat_to_quat(R)
        if abs(ref[0]) < 1e-12:  # w = 0: q and -q are both canonical; compare the rotation
            np.testing.assert_allclose(quat_to_rotmat(got), R, atol=1e-14)
        else:
            np.testing.assert_allclose(got, ref, atol=1e-14)
        assert got[0] >= 0 and abs(np.linalg.norm(got) - 1) < 1e-15
        if abs(q[0]) > 1e-12:
            np.testing.assert_allclose(got, q * np.sign(q[0]), atol=1e-12)  # back to the quaternion it came from
    # by hand, one per branch: Rz(90°) (trace), and pi about x, y, z (the largest diagonal entry)
    h = math.sqrt(0.5)
    np.testing.assert_allclose(rotmat_to_quat(_Rz(math.pi / 2)), [h, 0, 0, h], atol=1e-15)
    np.testing.assert_allclose(rotmat_to_quat(np.diag([1.0, -1, -1])), [0, 1.0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(rotmat_to_quat(np.diag([-1.0, 1, -1])), [0, 0, 1.0, 0], atol=1e-15)
    np.testing.assert_allclose(rotmat_to_quat(np.diag([-1.0, -1, 1])), [0, 0, 0, 1.0], atol=1e-15)
    # a matrix that drifted off SO(3) by a scale (1.01 R) still gives a unit quaternion near R's: Shepperd's
    # raw (w, x, y, z) has norm ≈ sqrt(1.01) there, so the final renormalisation is what makes it unit
    for q in _quats(40):
        got = rotmat_to_quat(1.01 * quat_to_rotmat(q))
        assert abs(np.linalg.norm(got) - 1) < 1e-15 and got[0] >= 0
        np.testing.assert_allclose(quat_to_rotmat(got), quat_to_rotmat(q), atol=2e-2)


def test_quaternion_normalisation_and_its_errors():
    np.testing.assert_allclose(quat_normalize(np.array([2.0, 0, 0, 0])), [1.0, 0, 0, 0], atol=0)
    np.testing.assert_allclose(quat_normalize(np.array([3.0, 0, 4.0, 0])), [0.6, 0, 0.8, 0], atol=1e-16)
    qo = quaternion_object(np.array([0.0, 0, 0, 5.0]))
    np.testing.assert_allclose(qo.wxyz(), [0, 0, 0, 1.0], atol=0)
    for bad in (np.zeros(4), np.array([np.nan, 0, 0, 1.0]), np.array([np.inf, 0, 0, 0]), np.full(4, 1e-13)):
        with pytest.raises(ValueError, match="cannot be normalised"):
            quat_to_rotmat(bad)
        with pytest.raises(ValueError, match="cannot be normalised"):
            quat_normalize(bad)
    # the message reports the norm, |(3, 0, 0, 4)·1e-13| = 5e-13
    with pytest.raises(ValueError, match=r"\(norm 5(\.0+\d?)?e-13\)"):
        quat_to_rotmat(np.array([3e-13, 0, 0, 4e-13]))
    with pytest.raises(ValueError, match=r"\(norm 5(\.0+\d?)?e-13\)"):
        quat_normalize(np.array([3e-13, 0, 0, 4e-13]))
    # just above the thresholds: still normalised (|q| = 2e-12 > 1e-12)
    np.testing.assert_allclose(quat_to_rotmat(np.array([2e-12, 0, 0, 0])), np.eye(3), atol=1e-15)
    np.testing.assert_allclose(quat_normalize(np.array([0, 2e-12, 0, 0])), [0, 1.0, 0, 0], atol=1e-15)
    assert as_floats((1, 2.5, np.float32(3))) == [1.0, 2.5, 3.0]
    assert all(type(v) is float for v in as_floats(np.array([1.0, 2.0, 3.0])))
    np.testing.assert_array_equal(hat([1.0, 2.0, 3.0]), [[0, -3.0, 2.0], [3.0, 0, -1.0], [-2.0, 1.0, 0]])
    v = vee(np.array([[0, -3, 2], [3, 0, -1], [-2, 1, 0]]))  # an integer matrix in, floats out
    assert v.dtype == np.float64 and v.tolist() == [1.0, 2.0, 3.0]


def test_rpy_conversions_match_drake():
    for rpy in rng.uniform(-3.2, 3.2, size=(500, 3)):
        np.testing.assert_allclose(rpy_to_rotmat(rpy), RotationMatrix(RollPitchYaw(rpy)).matrix(), atol=1e-15)
    RPY = rng.uniform(-3.2, 3.2, size=(300, 3))
    RPY[0] = [0.0, 0.0, 3.5]  # w = cos(1.75) < 0 before the sign flip
    Qb = rpy_to_quat_batch(RPY)
    assert (Qb[:, 0] >= 0).all()
    for rpy, q in zip(RPY, Qb, strict=True):
        ref = RollPitchYaw(rpy).ToQuaternion().wxyz()
        np.testing.assert_allclose(q, ref * np.sign(ref[0]), atol=1e-15)
    for rpy in rng.uniform([-3.1, -1.5, -3.1], [3.1, 1.5, 3.1], size=(50, 3)):
        np.testing.assert_allclose(rotmat_to_rpy(rpy_to_rotmat(rpy)), rpy, atol=1e-12)


def test_shortest_arc_and_antiparallel():
    for _ in range(20):
        a, b = rng.normal(size=3), rng.normal(size=3)
        R = quat_to_rotmat(quat_from_two_vectors(a, b))
        np.testing.assert_allclose(R @ (a / np.linalg.norm(a)), b / np.linalg.norm(b), atol=1e-14)
        # shortest arc: the rotation angle equals the angle between the vectors, about a × b
        ang = np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b))
        assert rotation_angle(R) == pytest.approx(ang, abs=1e-12)
        np.testing.assert_allclose(_log(R), ang * np.cross(a, b) / np.linalg.norm(np.cross(a, b)), atol=1e-12)
    # antiparallel: a rotation by pi about an axis orthogonal to a (both fallback axes: a × e_x, then a × e_y)
    near_x = np.array([1.0, 1e-7, 3e-7])  # a × e_x has norm 3.2e-7 < 1e-6: the a × e_y fallback, with a_z ≠ 0
    for a in (np.array([0, 0, 1.0]), np.array([2.0, 0, 0]), np.array([-1.0, 1e-8, 0]), near_x, rng.normal(size=3)):
        q = quat_from_two_vectors(a, -3.0 * a)
        R = quat_to_rotmat(q)
        np.testing.assert_allclose(R @ a, -a, atol=1e-12)
        assert q[0] == 0.0 and abs(np.linalg.norm(q) - 1) < 1e-15 and abs(q[1:] @ a) < 1e-12
    np.testing.assert_allclose(quat_from_two_vectors(np.array([0, 0, 1.0]), np.array([0, 0, -1.0])), [0, 0, 1.0, 0])
    np.testing.assert_allclose(quat_from_two_vectors(np.array([1.0, 0, 0]), np.array([-1.0, 0, 0])), [0, 0, 0, 1.0])
    # by hand: e_x onto e_y is +90° about z
    h = math.sqrt(0.5)
    np.testing.assert_allclose(quat_from_two_vectors(np.array([3.0, 0, 0]), np.array([0, 2.0, 0])), [h, 0, 0, h])


def test_rotation_angle_clamps_and_propagates_nan():
    assert rotation_angle(_Rx(0.7)) == pytest.approx(0.7, abs=1e-15)
    assert rotation_angle(_Rz(-2.5)) == pytest.approx(2.5, abs=1e-14)
    assert rotation_angle(np.eye(3) * (1 + 1e-12)) == 0.0  # trace just above 3: clamped, not a ValueError
    assert rotation_angle(np.diag([-1.0, -1, 1]) * (1 + 1e-12)) == math.pi  # just below -1
    assert math.isnan(rotation_angle(np.full((3, 3), np.nan)))


def test_quaternion_derivative_is_body_rate():
    for _ in range(10):
        q, w = random_quat(), rng.normal(size=3)
        h = 1e-6
        qd = quat_derivative(q, w)
        Rdot = (quat_to_rotmat(q + h * qd) - quat_to_rotmat(q - h * qd)) / (2 * h)
        np.testing.assert_allclose(quat_to_rotmat(q).T @ Rdot, hat(w), atol=1e-8)
        np.testing.assert_allclose(qd, 0.5 * quat_multiply(q, np.array([0.0, *w])), atol=1e-15)
        np.testing.assert_allclose(quat_derivative_f(q.tolist(), w.tolist()), qd, atol=0)
        assert abs(q @ qd) < 1e-15  # tangent to the unit sphere


def test_so3_log_matches_pydrake_in_every_branch():
    axes = rng.normal(size=(40, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(1e-3, 3.1, 25), [0.0, 1e-8, 3e-7, 2e-6]])
    for th, u in zip(angles, axes, strict=False):
        R = _exp(th * u)
        phi = so3_log(R)
        np.testing.assert_allclose(phi, th * u, atol=1e-12)  # pydrake built R from th*u, th < pi
        np.testing.assert_allclose(_exp(phi), R, atol=1e-12)
    # within 1e-4 of pi (the branch reading the axis from R + I): accurate only to O(pi - th), since the column
    # of (R + I)/2 it normalises carries sin(th)/2 of the skew part (measured worst 2.17 (pi - th) over 2000
    # draws; an inaccuracy, reported, not a wanted value)
    for e, u in zip([2e-5, 3e-5, 9e-5, 1e-8], axes[25:], strict=False):
        phi = so3_log(_exp((math.pi - e) * u))
        assert np.linalg.norm(phi - (math.pi - e) * u) <= 4 * e
        assert np.linalg.norm(phi) == pytest.approx(math.pi - e, abs=1e-15 / e)  # acos near -1: δθ ≈ δc / sin θ
    # pi to rounding: either sign is the same rotation (acos at -1 turns a rounding δc into sqrt(2 δc) ~ 1.5e-8)
    for u in axes[:5]:
        R = _exp(math.pi * u)
        phi = so3_log(R)
        assert np.linalg.norm(phi) == pytest.approx(math.pi, abs=1e-7)
        np.testing.assert_allclose(_exp(phi), R, atol=1e-7)
        assert abs(abs(phi @ u) - math.pi) < 1e-7
    np.testing.assert_allclose(so3_log(np.diag([1.0, -1, -1])), [math.pi, 0, 0], atol=1e-15)
    np.testing.assert_allclose(so3_log(np.diag([-1.0, -1, 1])), [0, 0, math.pi], atol=1e-15)
    # a trace a rounding outside [-1, 3] is clamped, not a math domain error
    np.testing.assert_allclose(so3_log(np.eye(3) * (1 + 1e-12)), 0, atol=0)
    np.testing.assert_allclose(so3_log(np.diag([-1.0, -1, 1]) * (1 + 1e-12)), [0, 0, math.pi], atol=1e-15)
    # batch (vectorised, with so3_log's own branch near pi): the same rows; and an empty batch
    near_pi = [math.pi - 1e-5, math.pi - 2e-4, math.pi]
    Rs = np.array([_exp(th * u) for th, u in zip([*angles, *near_pi], axes, strict=False)])
    np.testing.assert_allclose(so3_log_batch(Rs), np.array([so3_log(R) for R in Rs]), atol=0)
    assert so3_log_batch(np.zeros((0, 3, 3))).shape == (0, 3)


def test_so3_right_jacobian_inv_is_the_derivative_of_log():
    """log(exp(φ^) exp(δ^)) ≈ φ + J_r⁻¹(φ) δ: each column by central difference (pydrake's exp and log)."""
    h = 1e-6
    u = rng.normal(size=(3, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    phis = [*(u * [[0.3], [1.0], [2.9]]), np.array([1e-6, -2e-6, 3e-6]), np.zeros(3)]  # |φ| < pi: log is smooth
    for phi in phis:
        J = so3_right_jacobian_inv(phi)
        Jfd = np.column_stack(
            [(_log(_exp(phi) @ _exp(h * e)) - _log(_exp(phi) @ _exp(-h * e))) / (2 * h) for e in np.eye(3)]
        )
        np.testing.assert_allclose(J, Jfd, atol=1e-7)
    # at |φ| = pi by hand: P = pi ê, P² = pi² (e eᵀ - I), coefficient 1/pi², so J = (pi/2) ê + e eᵀ
    e = np.array([0, 0, 1.0])
    np.testing.assert_allclose(so3_right_jacobian_inv(math.pi * e), 0.5 * math.pi * hat(e) + np.outer(e, e), atol=1e-15)
    # below |φ| = 1e-5 the coefficient is the series 1/θ² − (1 + cos θ)/(2θ sin θ) = 1/12 + θ²/720 + …
    # (expand cos and sin to θ⁴): read it off J − I − P/2 = c P², whose entries are ~θ² = 1e-10
    small = np.array([4e-6, -5e-6, 6e-6])
    P = hat(small)
    for J in (so3_right_jacobian_inv(small), so3_right_jacobian_inv_batch(small[None])[0]):
        np.testing.assert_allclose(J - np.eye(3) - 0.5 * P, P @ P / 12, rtol=1e-4, atol=0)
    batch = np.array([*phis, math.pi * e, np.array([3e-6, 0, 0])])  # every branch
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no division by zero for φ = 0 (the series rows are masked)
        Jb = so3_right_jacobian_inv_batch(batch)
    np.testing.assert_allclose(Jb, np.array([so3_right_jacobian_inv(p) for p in batch]), atol=1e-15)


def test_casadi_hat_and_cayley():
    """Cayley: R = I + 4/(4+|w|²)(ŵ + ŵ²/2) is Rodrigues' formula with tan(θ/2) = |w|/2 (sin θ = 4|w|/(4+|w|²),
    1 - cos θ = 2|w|²/(4+|w|²)), so a rotation by 2 atan(|w|/2) about w."""
    for w in (rng.normal(size=3), 3.0 * rng.normal(size=3), np.array([0.0, 0.0, 0.01])):
        np.testing.assert_allclose(np.array(ca.DM(hat_casadi(ca.DM(w)))), hat(w), atol=0)
        R = np.array(ca.DM(cayley_casadi(ca.DM(w))))
        th = 2 * math.atan(np.linalg.norm(w) / 2)
        np.testing.assert_allclose(R, _exp(th * w / np.linalg.norm(w)), atol=1e-14)
    np.testing.assert_allclose(np.array(ca.DM(cayley_casadi(ca.DM.zeros(3)))), np.eye(3), atol=0)


def test_rpy_rates_match_drake_and_their_derivative():
    for _ in range(20):
        rpy = rng.uniform(-1.2, 1.2, size=3)
        drpy, ddrpy = rng.normal(size=3), rng.normal(size=3)
        w, alpha = rpy_rates_to_body_rates(rpy, drpy, ddrpy)
        np.testing.assert_allclose(w, RollPitchYaw(rpy).CalcAngularVelocityInChildFromRpyDt(drpy), atol=1e-13)
        # alpha is d/dt of w along rpy(t) = rpy + drpy t + ddrpy t^2 / 2
        h = 1e-5
        wp, _ = rpy_rates_to_body_rates(rpy + drpy * h + ddrpy * h * h / 2, drpy + ddrpy * h, ddrpy)
        wm, _ = rpy_rates_to_body_rates(rpy - drpy * h + ddrpy * h * h / 2, drpy - ddrpy * h, ddrpy)
        np.testing.assert_allclose(alpha, (wp - wm) / (2 * h), atol=1e-8)


def test_reference_trajectory_derivatives_are_consistent():
    traj = Trajectory(
        SinusoidAxes(
            np.array([0, 0, 1.0]), np.array([1.0, 0.5, 0.2]), np.array([0.4, 0.8, 1.1]), np.array([0.3, 0, 1])
        ),
        SinusoidAxes(np.zeros(3), np.radians([20, 15, 30]), np.array([0.7, 0.57, 0.48]), np.zeros(3)),
        ramp_time=4.0,
    )
    h = 1e-5
    for t in [0.5, 2.0, 3.9, 6.0, 11.0]:
        r, rp, rm = traj.eval(t), traj.eval(t + h), traj.eval(t - h)
        np.testing.assert_allclose(r[3:6], (rp[0:3] - rm[0:3]) / (2 * h), atol=1e-8)
        np.testing.assert_allclose(r[6:9], (rp[3:6] - rm[3:6]) / (2 * h), atol=1e-7)
        R, Rp, Rm = quat_to_rotmat(r[9:13]), quat_to_rotmat(rp[9:13]), quat_to_rotmat(rm[9:13])
        np.testing.assert_allclose(vee(R.T @ (Rp - Rm) / (2 * h)), r[13:16], atol=1e-8)
        np.testing.assert_allclose(r[16:19], (rp[13:16] - rm[13:16]) / (2 * h), atol=1e-7)


# --------------------------------------------------------------------------- equations of motion, by hand

M_T = 6.24  # kg
G = 9.81  # m/s²
D_PRINCIPAL = np.array([0.55, 0.62, 1.1])  # kg m², a platform's principal inertia (made up, distinct)


def _euler_rhs(D: np.ndarray, w: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Euler's equations in principal axes, written out per component:
    I1 ω̇1 = τ1 + (I2 − I3) ω2 ω3, I2 ω̇2 = τ2 + (I3 − I1) ω3 ω1, I3 ω̇3 = τ3 + (I1 − I2) ω1 ω2."""
    I1, I2, I3 = D
    w1, w2, w3 = w
    return np.array(
        [(tau[0] + (I2 - I3) * w2 * w3) / I1, (tau[1] + (I3 - I1) * w3 * w1) / I2, (tau[2] + (I1 - I2) * w1 * w2) / I3]
    )


def _payload_forms(M: np.ndarray) -> list:
    """payload_accelerations in its numpy, scalar-float and CasADi forms, each returning two numpy 3-vectors."""
    Mi = np.linalg.inv(M)

    def generic(R, w, F, tau, df=None, dt=None):
        a, al = eom.payload_accelerations(M_T, M, Mi, G, R, w, F, tau, df, dt)
        return np.asarray(a), np.asarray(al)

    def scalar(R, w, F, tau, df=None, dt=None):
        a, al = eom.payload_accelerations_f(M_T, M.ravel(), Mi.ravel(), G, R.ravel(), w, F, tau, df, dt)
        return np.array(a), np.array(al)

    def casadi(R, w, F, tau, df=None, dt=None):
        ops = eom.CasadiOps()
        args = [ca.DM(R), ca.DM(w), ca.DM(F), ca.DM(tau)] + [None if v is None else ca.DM(v) for v in (df, dt)]
        a, al = eom.payload_accelerations(M_T, M, Mi, G, *args, ops=ops)
        return np.array(ca.DM(a)).ravel(), np.array(ca.DM(al)).ravel()

    return [generic, scalar, casadi]


@pytest.mark.parametrize("form", range(3), ids=["numpy", "scalar", "casadi"])
def test_payload_translation_by_hand(form):
    """Eq. (1), translation: m_t v̇ = R_0 F_0 − m_t g e3 + d_f. With R_0 = Rx(30°) and F_0 = (0, 0, 80) N in F1,
    R_0 F_0 = 80 (0, −sin 30°, cos 30°) N; the torque side is untouched (zero rate, zero torque)."""
    f = _payload_forms(np.diag(D_PRINCIPAL))[form]
    R = _Rx(math.radians(30))
    a, al = f(R, np.zeros(3), np.array([0, 0, 80.0]), np.zeros(3))
    np.testing.assert_allclose(a, [0, -40.0 / M_T, 80 * math.sqrt(3) / 2 / M_T - G], atol=1e-14)
    np.testing.assert_allclose(al, 0, atol=0)
    # a world-frame force disturbance adds d_f / m_t, not rotated (d_f is in world); the torque side stays 0
    a, al = f(R, np.zeros(3), np.array([0, 0, 80.0]), np.zeros(3), np.array([3.0, -1.0, 2.0]), np.zeros(3))
    np.testing.assert_allclose(a, [3.0 / M_T, -41.0 / M_T, (80 * math.sqrt(3) / 2 + 2.0) / M_T - G], atol=1e-14)
    np.testing.assert_allclose(al, 0, atol=0)
    # free fall: no force, any attitude
    a, _ = f(quat_to_rotmat(random_quat()), rng.normal(size=3), np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(a, [0, 0, -G], atol=1e-15)


@pytest.mark.parametrize("form", range(3), ids=["numpy", "scalar", "casadi"])
def test_payload_rotation_by_hand(form):
    """Eq. (1), rotation: M_t ω̇ = τ_0 − ω × M_t ω + d_τ, against Euler's equations written per component. First in
    principal axes; then for M_t = Q D Qᵀ (Q a rotation), whose ω̇ is Q times Euler's in the principal frame."""
    D = D_PRINCIPAL
    f = _payload_forms(np.diag(D))[form]
    R = quat_to_rotmat(random_quat())  # the attitude does not enter the rotational equation
    tau = np.array([0.3, -0.2, 0.5])
    _, al = f(R, np.zeros(3), np.zeros(3), tau)
    np.testing.assert_allclose(al, tau / D, atol=1e-15)  # a pure torque at rest: τ_k / I_k
    w = np.array([1.0, -2.0, 0.5])
    _, al = f(R, w, np.zeros(3), tau)
    np.testing.assert_allclose(al, _euler_rhs(D, w, tau), atol=1e-14)
    # by hand for this w: (I2 - I3) ω2 ω3 = (0.62 - 1.1)(-2)(0.5) = 0.48 -> ω̇1 = (0.3 + 0.48) / 0.55
    assert al[0] == pytest.approx(0.78 / 0.55, abs=1e-14)
    d_tau = np.array([0.1, 0.0, -0.4])
    a, al = f(R, w, np.zeros(3), tau, np.zeros(3), d_tau)
    np.testing.assert_allclose(al, _euler_rhs(D, w, tau + d_tau), atol=1e-14)
    np.testing.assert_allclose(a, [0, 0, -G], atol=1e-15)  # the torque disturbance does not push
    Q = RotationMatrix(RollPitchYaw([0.4, -0.3, 1.2])).matrix()
    f = _payload_forms(Q @ np.diag(D) @ Q.T)[form]
    _, al = f(R, w, np.zeros(3), tau, np.zeros(3), d_tau)
    np.testing.assert_allclose(al, Q @ _euler_rhs(D, Q.T @ w, Q.T @ (tau + d_tau)), atol=1e-13)


def _sub_forms() -> list:
    def generic(J, w, tau, d=None):
        return np.asarray(eom.sub_aircraft_angular_acceleration(J, np.linalg.inv(J), w, tau, d))

    def scalar(J, w, tau, d=None):
        return np.array(eom.sub_aircraft_angular_acceleration_f(J.ravel(), np.linalg.inv(J).ravel(), w, tau, d))

    def casadi(J, w, tau, d=None):
        dd = None if d is None else ca.DM(d)
        al = eom.sub_aircraft_angular_acceleration(J, np.linalg.inv(J), ca.DM(w), ca.DM(tau), dd, ops=eom.CasadiOps())
        return np.array(ca.DM(al)).ravel()

    return [generic, scalar, casadi]


@pytest.mark.parametrize("form", range(3), ids=["numpy", "scalar", "casadi"])
def test_sub_aircraft_rotation_by_hand(form):
    """Eq. (3): ω̇_i = M_i⁻¹ (τ_i − ω_i × M_i ω_i) + d_i. For the F450 inertia diag(0.017, 0.017, 0.03) kg m²,
    ω = (1, 2, 3) rad/s, τ = (0.1, −0.2, 0.3) N m: ω̇1 = (0.1 + (0.017 − 0.03)·2·3)/0.017 = 0.022/0.017,
    ω̇2 = (−0.2 + (0.03 − 0.017)·3·1)/0.017 = −0.161/0.017, ω̇3 = (0.3 + 0)/0.03 = 10; d_i adds as it is."""
    f = _sub_forms()[form]
    J = np.diag([0.017, 0.017, 0.03])
    w, tau = np.array([1.0, 2.0, 3.0]), np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(f(J, w, tau), [0.022 / 0.017, -0.161 / 0.017, 10.0], rtol=1e-13)
    np.testing.assert_allclose(f(J, w, tau, np.array([0.5, 0, -1.0])), [0.022 / 0.017 + 0.5, -0.161 / 0.017, 9.0])
    J = np.diag([0.02, 0.03, 0.045])
    np.testing.assert_allclose(f(J, w, tau), _euler_rhs(np.diag(J), w, tau), rtol=1e-13)
    Q = RotationMatrix(RollPitchYaw([-0.7, 0.2, 2.0])).matrix()
    np.testing.assert_allclose(f(Q @ J @ Q.T, w, tau), Q @ _euler_rhs(np.diag(J), Q.T @ w, Q.T @ tau), atol=1e-12)


def test_thrust_vectors_and_wrench_by_hand():
    """Eqs. (4)-(5) for three thrust axes chosen in world: up, east, north, with T = (10, 20, 30) N, and the
    payload yawed +90° (R_0 = Rz(90°), so R_0ᵀ maps world east to −y of F1 and north to +x):
    Y_1 = (0, 0, 10), Y_2 = (0, −20, 0), Y_3 = (30, 0, 0). With joints l_1 = e_x, l_2 = e_y, l_3 = e_z (m):
    F_0 = ΣY = (30, −20, 10) N; τ_0 = Σ l × Y = (0, −10, 0) + 0 + (0, 30, 0) = (0, 20, 0) N m."""
    R_WP = _Rz(math.pi / 2)
    z_W = np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]])
    T = np.array([10.0, 20.0, 30.0])
    Y = eom.thrust_vectors_P(R_WP, z_W, T)
    np.testing.assert_allclose(Y, [0, 0, 10, 0, -20, 0, 30, 0, 0], atol=1e-14)
    l = np.eye(3)
    N = np.vstack([np.hstack([np.eye(3)] * 3), np.hstack([hat(li) for li in l])])
    F, tau = eom.wrench_from_thrust_vectors(N, Y)
    np.testing.assert_allclose(F, [30, -20, 10], atol=1e-13)
    np.testing.assert_allclose(tau, [0, 20, 0], atol=1e-13)
    # the scalar path from quaternions: identity (z up), +90° about y (z to east), −90° about x (z to north);
    # given unnormalised and with the 3 rate entries of a sub-aircraft state after each
    h = math.sqrt(0.5)
    qs = [[1.0, 0, 0, 0], [h, 0, h, 0], [h, -h, 0, 0]]
    for scale, tail in ((1.0, []), (2.0, [9.0, 9.0, 9.0])):
        q_subs = [v for q in qs for v in [*(scale * np.array(q)).tolist(), *tail]]
        F, tau = eom.wrench_from_sub_attitudes_f(R_WP.ravel().tolist(), q_subs, T.tolist(), l.tolist())
        np.testing.assert_allclose(F, [30, -20, 10], atol=1e-13)
        np.testing.assert_allclose(tau, [0, 20, 0], atol=1e-13)
    # joints permuted, l = (e_x, e_z, e_y): τ_0 = e_x × Y_1 + e_z × Y_2 + e_y × Y_3 = (0, −10, 0) + (20, 0, 0)
    # + (0, 0, −30) = (20, −10, −30) N m (every term of the cross product now carries a non-zero product)
    l = np.eye(3)[[0, 2, 1]]
    N = np.vstack([np.hstack([np.eye(3)] * 3), np.hstack([hat(li) for li in l])])
    np.testing.assert_allclose(eom.wrench_from_thrust_vectors(N, Y)[1], [20, -10, -30], atol=1e-13)
    q_subs = [v for q in qs for v in q]
    _, tau = eom.wrench_from_sub_attitudes_f(R_WP.ravel().tolist(), q_subs, T.tolist(), l.tolist())
    np.testing.assert_allclose(tau, [20, -10, -30], atol=1e-13)


def test_hover_thrust_cancels_gravity_and_balances_the_prototype():
    """The prototype's joints: l_1 = (0.45, 0, 0), l_2,3 = (−0.225, ±0.3897, 0) m about the AVA COM. Equal thrusts
    along the platform normal give F_0 = 3T e3 and τ_0 = Σ l_i × T e3 = T (Σ l_iy, −Σ l_ix, 0) = 0; the thrust of
    sub-aircraft 1 alone gives τ_0 = T (0, −0.45, 0)."""
    asm = load_assembly("prototype")
    R_WP = quat_to_rotmat(random_quat())
    Zup = np.tile(R_WP[:, 2], (asm.n, 1))
    Thov = np.full(asm.n, M_T * G / 3)
    F, tau = eom.wrench_from_thrust_vectors(asm.N, eom.thrust_vectors_P(R_WP, Zup, Thov))
    np.testing.assert_allclose(F, [0, 0, M_T * G], atol=1e-12)
    np.testing.assert_allclose(tau, 0, atol=1e-12)
    a, alpha = eom.payload_accelerations(asm.m_t, asm.M_t, asm.M_t_inv, G, R_WP, np.zeros(3), F, tau)
    np.testing.assert_allclose(a, R_WP[:, 2] * G - [0, 0, G], atol=1e-12)
    np.testing.assert_allclose(alpha, 0, atol=1e-12)
    F, tau = eom.wrench_from_thrust_vectors(asm.N, eom.thrust_vectors_P(R_WP, Zup, np.array([10.0, 0, 0])))
    np.testing.assert_allclose(F, [0, 0, 10.0], atol=1e-12)
    np.testing.assert_allclose(tau, [0, -4.5, 0], atol=1e-12)


# --------------------------------------------------------------------------- the forms agree with each other


def test_scalar_equations_of_motion_match_the_generic_ones():
    for _ in range(200):
        A = rng.normal(size=(3, 3))
        J = A @ A.T + 0.1 * np.eye(3)
        Ji = np.linalg.inv(J)
        w, tau, d = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        for dd in (None, d):
            ref = eom.sub_aircraft_angular_acceleration(J, Ji, w, tau, dd)
            got = eom.sub_aircraft_angular_acceleration_f(J.ravel(), Ji.ravel(), w.tolist(), tau.tolist(), dd)
            np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
        R = quat_to_rotmat(_quats(1)[0])
        F, t0, df, dt = (rng.normal(size=3) for _ in range(4))
        for dfx, dtx in ((None, None), (df, dt)):
            a_ref, al_ref = eom.payload_accelerations(6.24, J, Ji, 9.81, R, w, F, t0, dfx, dtx)
            a, al = eom.payload_accelerations_f(6.24, J.ravel(), Ji.ravel(), 9.81, R.ravel(), w, F, t0, dfx, dtx)
            np.testing.assert_allclose(a, a_ref, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(al, al_ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("n", [3, 7])
def test_scalar_wrench_matches_eqs_4_5(n):

    asm = ring_assembly(n)
    R = quat_to_rotmat(_quats(1)[0])
    Q = _quats(n) * rng.uniform(0.5, 2.0, size=(n, 1))  # not normalised: the kernel normalises
    T = rng.uniform(1.0, 40.0, size=n)
    states = np.concatenate([Q, rng.normal(size=(n, 3))], axis=1).ravel()  # 7 per sub-aircraft
    F_ref, tau_ref = eom.wrench_from_thrust_vectors(asm.N, eom.thrust_vectors_P(R, quat_z_axes(Q), T))
    for q_subs in (states.tolist(), Q.ravel().tolist()):
        F, tau = eom.wrench_from_sub_attitudes_f(R.ravel().tolist(), q_subs, T.tolist(), asm.l_P.tolist())
        np.testing.assert_allclose(F, F_ref, rtol=1e-12, atol=1e-11)
        np.testing.assert_allclose(tau, tau_ref, rtol=1e-12, atol=1e-11)


def test_eom_casadi_backend_equals_numpy_backend():
    """One source of the physics: the CasADi expressions evaluate to the plant's numbers."""
    asm = load_assembly("prototype")
    n = asm.n
    R_WP = quat_to_rotmat(random_quat())
    Z = np.array([quat_z_axes(random_quat()[None, :])[0] for _ in range(n)])
    T = rng.uniform(10, 30, size=n)
    w = rng.normal(size=3)
    d = rng.normal(size=6)
    Y = eom.thrust_vectors_P(R_WP, Z, T)
    F, tau = eom.wrench_from_thrust_vectors(asm.N, Y)
    a, alpha = eom.payload_accelerations(asm.m_t, asm.M_t, asm.M_t_inv, asm.gravity, R_WP, w, F, tau, d[:3], d[3:])

    ops = eom.CasadiOps()
    Rs = ca.SX.sym("R", 3, 3)
    Zs = [ca.SX.sym(f"z{i}", 3) for i in range(n)]
    Ts = ca.SX.sym("T", n)
    ws = ca.SX.sym("w", 3)
    ds = ca.SX.sym("d", 6)
    Ys = eom.thrust_vectors_P(Rs, Zs, Ts, ops)
    Fs, taus = eom.wrench_from_thrust_vectors(asm.N, Ys, ops)
    a_s, al_s = eom.payload_accelerations(
        asm.m_t, asm.M_t, asm.M_t_inv, asm.gravity, Rs, ws, Fs, taus, ds[0:3], ds[3:6], ops
    )
    f = ca.Function("f", [Rs, *Zs, Ts, ws, ds], [a_s, al_s, ca.vertcat(Fs, taus)])
    a_c, al_c, u_c = f(R_WP, *Z, T, w, d)
    np.testing.assert_allclose(np.array(u_c).ravel(), np.concatenate([F, tau]), atol=1e-12)
    np.testing.assert_allclose(np.array(a_c).ravel(), a, atol=1e-12)
    np.testing.assert_allclose(np.array(al_c).ravel(), alpha, atol=1e-12)
    assert np.array(ca.DM(eom.CasadiOps().zeros3())).shape == (3, 1)
    np.testing.assert_array_equal(eom.NumpyOps.zeros3(), np.zeros(3))
    v = eom.NumpyOps.vec(1, 2, 3)
    assert v.dtype == np.float64 and v.tolist() == [1.0, 2.0, 3.0]  # ints in, floats out
