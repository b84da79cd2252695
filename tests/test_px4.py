"""The PX4 attitude law (mc_att_control), the gyro and D-term filters and the rate loop (mc_rate_control) with the
allocation's saturation feeding its integral, checked by their defining properties and by hand (PX4 v1.14)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from pydrake.common.eigen_geometry import AngleAxis, Quaternion
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Demultiplexer, Multiplexer
from scipy import signal

from ava_drake.mixer import QuadX
from ava_drake.params import load_assembly
from ava_drake.systems import MotorDynamics, Px4AttitudeController, SubAircraftAttitudeDynamics
from ava_drake.systems.px4 import butterworth2, px4_attitude_rate_setpoint, yaw_compensated_gains

ASM = load_assembly("prototype")
G = ASM.px4
BIG = np.full(3, 1e3)  # no rate clamp
# PX4's gains after AttitudeControl::setProportionalGain: MC_YAW_P / MC_YAW_WEIGHT = 2.8 / 0.4 = 7 /s on yaw
P_COMP = np.array([6.5, 6.5, 2.8 / 0.4])


def q_rpy(r: float, p: float, y: float) -> np.ndarray:
    return RotationMatrix(RollPitchYaw([r, p, y])).ToQuaternion().wxyz()


def test_pure_roll_error_gives_P_times_angle():
    sp = px4_attitude_rate_setpoint(q_rpy(0, 0, 0), q_rpy(0.1, 0, 0), G.attitude_p, G.yaw_weight, BIG)
    np.testing.assert_allclose(sp, [6.5 * 2 * np.sin(0.1 / 2), 0, 0], atol=1e-12)  # e = 2 vec(q_e)


def test_yaw_error_is_weighted_and_its_gain_compensated():
    """A pure yaw error of 0.2 rad: e = 2 sin(w · 0.1) with w = MC_YAW_WEIGHT, times MC_YAW_P / w (PX4 divides
    the yaw P by the weight): 7 · 2 sin 0.04 = 0.55985 rad/s; the uncompensated 2.8 /s would ask 0.22394."""
    sp = px4_attitude_rate_setpoint(q_rpy(0, 0, 0), q_rpy(0, 0, 0.2), G.attitude_p, G.yaw_weight, BIG)
    np.testing.assert_allclose(sp, [0, 0, 2.8 / 0.4 * 2 * np.sin(0.4 * 0.1)], atol=1e-12)
    assert sp[2] == pytest.approx(0.559851, abs=1e-6)
    assert abs(sp[2] - 2.8 * 2 * np.sin(0.4 * 0.1)) > 0.3


def test_yaw_law_10_degree_error_asks_0_489_rad_s():
    """DESIGN.md §5: a 10° yaw error at MC_YAW_P 2.8 and weight 0.4 asks 2.8/0.4 · 2 sin(0.4 · 5°) = 0.4886 rad/s,
    from the law and from the controller's ``rate_setpoint`` output (its attitude tick 0, at rest)."""
    want = 2.8 / 0.4 * 2 * math.sin(0.4 * math.radians(5.0))
    assert want == pytest.approx(0.4886, abs=1e-4)
    q_sp = q_rpy(0, 0, math.radians(10.0))
    sp = px4_attitude_rate_setpoint(q_rpy(0, 0, 0), q_sp, G.attitude_p, G.yaw_weight, G.rate_limit)
    np.testing.assert_allclose(sp, [0.0, 0.0, want], atol=1e-9)
    ctl, ctx = _controller()
    t = _tick(ctl, ctx, q_sp=q_sp)
    np.testing.assert_allclose(t.rate_sp, [0.0, 0.0, want], atol=1e-9)


def test_yaw_compensated_gains():
    """setProportionalGain: yaw P / weight for a weight > 1e-4 (clamped to [0, 1] first); roll and pitch as given."""
    assert yaw_compensated_gains(G.attitude_p, 0.4) == pytest.approx((6.5, 6.5, 7.0), abs=1e-12)
    assert yaw_compensated_gains([6.5, 5.0, 2.8], 0.5) == pytest.approx((6.5, 5.0, 5.6), abs=1e-12)
    assert yaw_compensated_gains(G.attitude_p, 1.0)[2] == pytest.approx(2.8, abs=1e-15)
    assert yaw_compensated_gains(G.attitude_p, 0.0)[2] == 2.8  # no division by (nearly) zero
    assert yaw_compensated_gains(G.attitude_p, 1e-5)[2] == 2.8
    assert yaw_compensated_gains(G.attitude_p, 1.5)[2] == pytest.approx(2.8, abs=1e-15)  # the weight clamped to 1


def test_reduced_attitude_has_priority_over_yaw():
    """Tilt 0.1 rad about x with a 1.5 rad yaw error: the tilt magnitude is that of the tilt alone (6.5 · 2 sin 0.05)
    and the yaw rate is the weighted, compensated 7 · 2 cos 0.05 sin(0.4 · 0.75) = 4.13211 rad/s (see the
    derivation in :func:`test_tilt_with_a_large_yaw_error_by_hand`)."""
    sp = px4_attitude_rate_setpoint(q_rpy(0, 0, 0), q_rpy(0.1, 0, 1.5), G.attitude_p, G.yaw_weight, BIG)
    assert np.hypot(*sp[:2]) == pytest.approx(6.5 * 2 * math.sin(0.05), abs=1e-12)
    assert sp[2] == pytest.approx(7.0 * 2 * math.cos(0.05) * math.sin(0.3), abs=1e-12)  # 4.13211
    # the full yaw error at the compensated gain would ask 7 · 2 sin 0.75 = 9.54 rad/s
    assert sp[2] < 0.45 * 7.0 * 2 * math.sin(0.75)


def test_rate_limits_clamp():
    sp = px4_attitude_rate_setpoint(q_rpy(0, 0, 0), q_rpy(1.5, 0, 0), G.attitude_p, G.yaw_weight, G.rate_limit)
    assert sp[0] == pytest.approx(np.radians(220.0), abs=1e-12)
    # a 90° yaw error asks 7 · 2 sin(0.4 · 45°) = 4.326 rad/s, above MC_YAWRATE_MAX 200°/s = 3.4907 rad/s (the
    # uncompensated gain would ask 1.730 rad/s, below it)
    sp = px4_attitude_rate_setpoint(q_rpy(0, 0, 0), q_rpy(0, 0, math.pi / 2), G.attitude_p, G.yaw_weight, BIG)
    assert sp[2] == pytest.approx(7.0 * 2 * math.sin(0.4 * math.pi / 4), abs=1e-12)
    sp = px4_attitude_rate_setpoint(q_rpy(0, 0, 0), q_rpy(0, 0, math.pi / 2), G.attitude_p, G.yaw_weight, G.rate_limit)
    np.testing.assert_allclose(sp, [0.0, 0.0, math.radians(200.0)], atol=1e-12)


# --------------------------------------------------------------------------- an independent reference of the law
# PX4's AttitudeControl (src/modules/mc_att_control/AttitudeControl/AttitudeControl.cpp), rebuilt on pydrake's
# Quaternion and AngleAxis (not on ava_drake.rotations):
#   0. setProportionalGain: the yaw weight w_y is clamped to [0, 1] and, if > 1e-4, MC_YAW_P is divided by it.
#   1. qd_red: the shortest arc taking the current thrust axis e_z = R(q) e3 to the desired one R(q_d) e3,
#      right-multiplied by q (a world-frame tilt applied to the current attitude); if its x or y component
#      exceeds 1 - 1e-5 (thrust axes opposite) PX4 takes the full setpoint instead.
#   2. q_mix = qd_red⁻¹ q_d, canonical (w >= 0): by construction a rotation about body z, the remaining yaw.
#      Its w and z are clamped to [-1, 1] and the angle scaled by the yaw weight w_y:
#      qd = qd_red (cos(w_y acos(q_mix.w)), 0, 0, sin(w_y asin(q_mix.z))).
#   3. qe = q⁻¹ qd, e = 2 vec(qe) with w >= 0; rate = P ∘ e, clamped to the rate limits.


def _quat(v: np.ndarray) -> Quaternion:
    v = np.asarray(v, dtype=float)
    return Quaternion(v / np.linalg.norm(v))


def _thrust_axis(q: Quaternion) -> np.ndarray:
    return RotationMatrix(q).matrix()[:, 2]


def _shortest_arc(a: np.ndarray, b: np.ndarray) -> Quaternion:
    """The rotation by the angle between unit vectors a and b about a × b (about x if they are parallel)."""
    c = np.cross(a, b)
    s = np.linalg.norm(c)
    axis = c / s if s > 1e-15 else np.array([1.0, 0.0, 0.0])
    return AngleAxis(float(np.arctan2(s, a @ b)), axis).quaternion()


def _canonical(q: Quaternion) -> np.ndarray:
    v = q.wxyz()
    return v if v[0] >= 0 else -v


def reference_rate_setpoint(
    q: np.ndarray, q_d: np.ndarray, P: np.ndarray, yaw_weight: float, limit: np.ndarray, tilt_first: bool = True
) -> np.ndarray:
    """PX4's attitude law (steps 0-3 above) from the MC_*_P gains; ``tilt_first=False`` is the naive law
    P ∘ 2 vec(q⁻¹ q_d) with the gains as given (no weight, no compensation)."""
    q, q_d = _quat(q), _quat(q_d)
    if not tilt_first:
        return np.clip(P * 2.0 * _canonical(q.inverse().multiply(q_d))[1:], -limit, limit)
    w_y = min(max(yaw_weight, 0.0), 1.0)
    gains = np.array([P[0], P[1], P[2] / w_y if w_y > 1e-4 else P[2]])
    arc = _shortest_arc(_thrust_axis(q), _thrust_axis(q_d))
    qd_red = q_d if abs(arc.x()) > 1 - 1e-5 or abs(arc.y()) > 1 - 1e-5 else arc.multiply(q)
    mix = np.clip(_canonical(qd_red.inverse().multiply(q_d)), -1.0, 1.0)
    yaw = Quaternion(math.cos(w_y * math.acos(mix[0])), 0.0, 0.0, math.sin(w_y * math.asin(mix[3])))
    e = 2.0 * _canonical(q.inverse().multiply(qd_red.multiply(yaw)))[1:]
    return np.clip(gains * e, -limit, limit)


def _random_quats(rng: np.random.Generator, k: int) -> np.ndarray:
    """k uniformly distributed unit quaternions (normalised 4-D Gaussians)."""
    v = rng.normal(size=(k, 4))
    return v / np.linalg.norm(v, axis=1)[:, None]


@pytest.mark.parametrize("limit", [BIG, G.rate_limit], ids=["unclamped", "px4-rate-limits"])
def test_law_matches_an_independent_px4_reference_on_random_attitudes(limit: np.ndarray):
    rng = np.random.default_rng(11)
    # 300 unrelated pairs (any tilt and yaw error) and 300 setpoints within ~20 deg per axis of the attitude
    qs, qds = _random_quats(rng, 600), _random_quats(rng, 300)
    near = [(_quat(a).multiply(_quat(q_rpy(*rng.normal(0.0, 0.35, 3))))).wxyz() for a in qs[300:]]
    qds = np.vstack([qds, near])
    P = np.array([6.5, 5.0, 2.8])  # roll and pitch gains differ, so a swapped axis shows
    got = np.array([px4_attitude_rate_setpoint(q, qd, P, G.yaw_weight, limit) for q, qd in zip(qs, qds, strict=True)])
    want = np.array([reference_rate_setpoint(q, qd, P, G.yaw_weight, limit) for q, qd in zip(qs, qds, strict=True)])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    # the tilt-first step and the weighting matter on these attitudes: the naive law differs (measured median
    # 0.46 rad/s unclamped, 0.31 clamped); the largest difference from the reference above is 8.6e-14 rad/s
    naive = np.array(
        [
            reference_rate_setpoint(q, qd, P, G.yaw_weight, limit, tilt_first=False)
            for q, qd in zip(qs, qds, strict=True)
        ]
    )
    assert np.median(np.abs(naive - want).max(axis=1)) > 0.25
    # the compensation matters: the same law at the uncompensated yaw gain 2.8 /s (reference with the yaw P
    # pre-multiplied by the weight) differs on yaw by (1/0.4 − 1) of the uncompensated rate (unclamped)
    plain = np.array(
        [reference_rate_setpoint(q, qd, P * [1, 1, 0.4], G.yaw_weight, limit) for q, qd in zip(qs, qds, strict=True)]
    )
    assert np.median(np.abs(plain[:, 2] - want[:, 2])) > 0.5  # measured 0.70, 0.68
    if limit is G.rate_limit:
        assert np.sum(np.abs(want) >= limit - 1e-12) > 400  # the clamp is reached (measured 488 of 1800)
    # other yaw weights: 0 (tilt only, yaw P as given), 0.7, 1 (the full attitude: equals the naive law)
    for w_y in (0.0, 0.7, 1.0):
        for q, qd in zip(qs[:50], qds[:50], strict=True):
            np.testing.assert_allclose(
                px4_attitude_rate_setpoint(q, qd, P, w_y, limit),
                reference_rate_setpoint(q, qd, P, w_y, limit),
                atol=1e-12,
            )
    for q, qd in zip(qs[:50], qds[:50], strict=True):
        np.testing.assert_allclose(
            reference_rate_setpoint(q, qd, P, 1.0, limit),
            reference_rate_setpoint(q, qd, P, 1.0, limit, tilt_first=False),
            atol=1e-12,
        )


def test_tilt_with_a_large_yaw_error_by_hand():
    """q = identity, q_d = Rz(ψ) Rx(θ) (θ = 0.3 rad roll, ψ = 1.5 rad yaw), yaw weight w = 0.4.

    The desired thrust axis is Rz(ψ) Rx(θ) e3 = (sin ψ sin θ, −cos ψ sin θ, cos θ); the shortest arc from e3
    turns by θ about e3 × that / sin θ = (cos ψ, sin ψ, 0), so qd_red = Rz(ψ) Rx(θ) Rz(−ψ) and
    q_mix = qd_red⁻¹ q_d = Rz(ψ): a pure yaw of ψ. Weighted: qd = Rz(ψ) Rx(θ) Rz((w − 1) ψ).
    The quaternion of Rz(a) Rx(θ) Rz(b) (z-x-z Euler angles) is
    (cos θ/2 cos (a+b)/2, sin θ/2 cos (a−b)/2, sin θ/2 sin (a−b)/2, cos θ/2 sin (a+b)/2), so with a = ψ,
    b = (w − 1) ψ:  e = 2 (sin θ/2 cos((2−w)ψ/2), sin θ/2 sin((2−w)ψ/2), cos θ/2 sin(wψ/2)), times
    (6.5, 6.5, 2.8/w). The naive full-quaternion law (gains as given) is the same with w = 1 and b = 0:
    e = 2 (sin θ/2 cos ψ/2, sin θ/2 sin ψ/2, cos θ/2 sin ψ/2), times (6.5, 6.5, 2.8).
    """
    th, psi, w = 0.3, 1.5, G.yaw_weight
    px4 = P_COMP * 2 * np.array(
        [math.sin(th / 2) * math.cos((2 - w) * psi / 2), math.sin(th / 2) * math.sin((2 - w) * psi / 2),
         math.cos(th / 2) * math.sin(w * psi / 2)]
    )  # fmt: skip
    naive = G.attitude_p * 2 * np.array(
        [math.sin(th / 2) * math.cos(psi / 2), math.sin(th / 2) * math.sin(psi / 2),
         math.cos(th / 2) * math.sin(psi / 2)]
    )  # fmt: skip
    sp = px4_attitude_rate_setpoint(q_rpy(0, 0, 0), q_rpy(th, 0, psi), G.attitude_p, w, BIG)
    np.testing.assert_allclose(sp, px4, atol=1e-12)  # (0.70395, 1.81067, 4.09083) rad/s
    # the naive law asks (1.42145, 1.32422, 3.77431): 0.72 rad/s more roll, 0.49 less pitch, 0.32 less yaw
    np.testing.assert_allclose(px4 - naive, [-0.71750, 0.48645, 0.31651], atol=1e-5)
    np.testing.assert_allclose(sp, [0.70395, 1.81067, 4.09083], atol=1e-5)
    # the tilt magnitude 2 sin θ/2 · P is the same in both; only its split into roll and pitch turns with the yaw
    assert np.hypot(*sp[:2]) == pytest.approx(6.5 * 2 * math.sin(th / 2), abs=1e-12)


@pytest.mark.parametrize("d", [1e-7, 1e-3], ids=["antiparallel", "near-antiparallel"])
@pytest.mark.parametrize("axis", ["roll", "pitch"])
@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["q_d", "minus-q_d"])
def test_opposite_thrust_axes_take_the_full_attitude(d: float, axis: str, sign: float):
    """Desired thrust axis (nearly) opposite: q_d = Rx(π − δ) Rz(0.5) or Ry(π − δ) Rz(0.5) (the yaw first, so the
    desired thrust axis Rx(π − δ) e3 = (0, −sin δ, −cos δ) leans off −e3 along y, resp. x). For δ = 1e-3 the
    shortest arc is about x (resp. y) by π − δ, that component is cos(δ/2) = 1 − 1.25e-7 > 1 − 1e-5; for δ = 1e-7
    the axes are antiparallel to rounding and the arc's axis is a pick (ava: e3 × e_x = e_y), again one component
    is 1. Either way PX4 takes q_d itself: e = 2 vec(canonical(q_d)), half angles c = cos .25, s = sin .25:
      x: q_d = (c sin δ/2, c cos δ/2, −s cos δ/2, s sin δ/2);  y: q_d = (c sin δ/2, s cos δ/2, c cos δ/2, s sin δ/2),
    times the compensated gains (6.5, 6.5, 7). Without the branch the yaw would be mixed: q_mix = Rz(0.5), weighted
    Rz(0.2), e ≈ 2 (cos .1, −sin .1, 0), resp. 2 (sin .1, cos .1, 0). The setpoint −q_d (same attitude) gives qe
    with w < 0: the canonical sign is needed. (A yaw applied after the tilt would turn the arc's axis off x and y
    and PX4's test would not fire.)"""
    c, s, cd, sd = math.cos(0.25), math.sin(0.25), math.cos(d / 2), math.sin(d / 2)
    if axis == "roll":
        tilt, full, mixed = RotationMatrix.MakeXRotation(math.pi - d), [c * cd, -s * cd, s * sd], [1, -math.sin(0.1)]
    else:
        tilt, full, mixed = RotationMatrix.MakeYRotation(math.pi - d), [s * cd, c * cd, s * sd], [0, math.sin(0.1)]
    q_d = tilt.multiply(RotationMatrix.MakeZRotation(0.5)).ToQuaternion().wxyz()
    sp = px4_attitude_rate_setpoint(q_rpy(0, 0, 0), sign * q_d, G.attitude_p, G.yaw_weight, BIG)
    np.testing.assert_allclose(sp, P_COMP * 2 * np.array(full), atol=1e-12)  # e.g. (12.5959, −3.2163, ~0) rad/s
    k = mixed[0]  # the other tilt axis: |3.216| against |1.298| rad/s
    assert abs(sp[k] - 6.5 * 2 * mixed[1]) > 1.5  # the branch was taken
    if d == 1e-3:  # the yaw component 7 · 2 s sin δ/2 = 1.73e-3 rad/s is the compensated gain's (2.8: 6.9e-4)
        assert sp[2] == pytest.approx(7.0 * 2 * s * sd, rel=1e-9)


def test_inputs_are_normalised():
    q, q_d = q_rpy(0.2, -0.1, 0.3), q_rpy(-0.3, 0.2, 2.0)
    a = px4_attitude_rate_setpoint(q, q_d, G.attitude_p, G.yaw_weight, BIG)
    b = px4_attitude_rate_setpoint(3.0 * q, -0.5 * q_d, G.attitude_p, G.yaw_weight, BIG)
    np.testing.assert_allclose(b, a, atol=1e-12)
    np.testing.assert_allclose(a, reference_rate_setpoint(q, q_d, G.attitude_p, G.yaw_weight, BIG), atol=1e-12)


# --------------------------------------------------------------------------- the gyro and D-term filters
# PX4's math::LowPassFilter2p: a 2nd-order Butterworth by the bilinear transform with the cutoff prewarped;
# scipy.signal.butter(2, fc, fs=fs) is the same design computed independently (b, a with a[0] = 1).
DT = G.rate_period
FS = 1.0 / DT  # 512 Hz
B_G, A_G = signal.butter(2, G.gyro_cutoff_hz, fs=FS)  # IMU_GYRO_CUTOFF 40 Hz
B_D, A_D = signal.butter(2, G.dterm_cutoff_hz, fs=FS)  # IMU_DGYRO_CUTOFF 30 Hz


@pytest.mark.parametrize("fs, fc", [(512.0, 40.0), (512.0, 30.0), (1000.0, 80.0), (8000.0, 30.0), (400.0, 150.0)])
def test_butterworth_coefficients_match_scipy(fs: float, fc: float):
    b0, b1, b2, a1, a2 = butterworth2(fs, fc)
    b, a = signal.butter(2, fc, fs=fs)
    np.testing.assert_allclose([b0, b1, b2], b, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose([1.0, a1, a2], a, rtol=1e-12, atol=1e-15)
    # unit DC gain and −3 dB exactly at the cutoff (the prewarp)
    assert (b0 + b1 + b2) / (1.0 + a1 + a2) == pytest.approx(1.0, abs=1e-12)
    _, h = signal.freqz([b0, b1, b2], [1.0, a1, a2], worN=[fc], fs=fs)
    assert abs(h[0]) == pytest.approx(1.0 / math.sqrt(2.0), abs=1e-12)


def test_prototype_filter_coefficients():
    """At 512 Hz: 40 Hz gives b0 = 0.0442797, a = (−1.3228874, 0.5000062); 30 Hz b0 = 0.0267071,
    a = (−1.4874524, 0.5942807) (scipy, above; these fix the prototype's cutoffs)."""
    assert B_G[0] == pytest.approx(0.0442797, abs=1e-7) and A_G[1:] == pytest.approx([-1.3228874, 0.5000062], abs=1e-7)
    assert B_D[0] == pytest.approx(0.0267071, abs=1e-7) and A_D[1:] == pytest.approx([-1.4874524, 0.5942807], abs=1e-7)


def _gains(rate_p=(0.0, 0.0, 0.0), rate_d=(0.0, 0.0, 0.0)):
    """The prototype with only the given rate-loop P and D (I and FF 0)."""
    zero = np.zeros(3)
    return replace(ASM, px4=replace(G, rate_p=np.array(rate_p), rate_i=zero, rate_d=np.array(rate_d), rate_ff=zero))


def test_gyro_filter_step_response_by_hand():
    """P = 1 only, w_sp = 0: the torque setpoint is −w_f, the filtered rate. At rest on tick 0, then a step of
    0.1 rad/s (roll), −0.2 (pitch), 0.05 (yaw). The difference equation y_n = b0 x_n + b1 x_{n−1} + b2 x_{n−2}
    − a1 y_{n−1} − a2 y_{n−2} by hand: y_0 = b0 x = 0.0044280 (of 0.1), y_1 = (b0 + b1) x − a1 y_0 = 0.0191416,
    y_2 = (b0 + b1 + b2) x − a1 y_1 − a2 y_0 = 0.0408201; then 30 ticks against scipy's lfilter."""
    ctl, ctx = _controller(_gains(rate_p=(1.0, 1.0, 1.0)))
    _tick(ctl, ctx, w=[0.0, 0.0, 0.0])
    x = np.array([0.1, -0.2, 0.05])
    b0, b1, b2 = B_G
    a1, a2 = A_G[1:]
    y0 = b0 * x
    y1 = (b0 + b1) * x - a1 * y0
    y2 = (b0 + b1 + b2) * x - a1 * y1 - a2 * y0
    got = np.array([-_tick(ctl, ctx, w=x).tau for _ in range(30)])
    np.testing.assert_allclose(got[0:3], [y0, y1, y2], rtol=1e-12)
    np.testing.assert_allclose(got[0:3, 0], [0.0044280, 0.0191416, 0.0408201], atol=1e-7)
    np.testing.assert_allclose(got, signal.lfilter(B_G, A_G, np.ones((30, 1)) * x, axis=0), rtol=1e-11, atol=1e-15)
    # a 2nd-order Butterworth overshoots a step by 4.3 % in continuous time; sampled at 512 Hz the largest of the
    # 30 ticks is 1.0469 x, on the 9th tick after the step
    assert got[:, 0].max() == pytest.approx(0.1 * 1.0469, abs=1e-5) and int(np.argmax(got[:, 0])) == 8


def test_gyro_filter_starts_at_the_first_sample():
    """PX4 resets the filter to the first sample: a rate already 0.3 rad/s on tick 0 is passed through, and held."""
    ctl, ctx = _controller(_gains(rate_p=(1.0, 1.0, 1.0)))
    for _ in range(3):
        np.testing.assert_allclose(-_tick(ctl, ctx, w=[0.3, -0.1, 0.2]).tau, [0.3, -0.1, 0.2], rtol=1e-14)


def test_dterm_filter_acts_on_the_unfiltered_rate_derivative():
    """D = 1 only: the torque setpoint is −ẇ_f, the 30 Hz Butterworth of (w_n − w_{n−1}) / dt of the raw rate
    (0 on the first sample). A random rate sequence of 25 ticks against scipy's lfilter; the derivative of the
    40 Hz filtered rate (what a D on the filtered rate would see) differs by far more."""
    ctl, ctx = _controller(_gains(rate_d=(1.0, 1.0, 1.0)))
    rng = np.random.default_rng(5)
    w = rng.normal(0.0, 0.5, (25, 3))
    got = np.array([-_tick(ctl, ctx, w=wk).tau for wk in w])
    acc = np.vstack([np.zeros((1, 3)), np.diff(w, axis=0) * FS])
    want = signal.lfilter(B_D, A_D, acc, axis=0)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)
    assert np.abs(want).max() > 20.0  # rad/s²: the sequence is rough
    w_f = w[0] + signal.lfilter(B_G, A_G, w - w[0], axis=0)  # the gyro filter, started at the first sample
    other = signal.lfilter(B_D, A_D, np.vstack([np.zeros((1, 3)), np.diff(w_f, axis=0) * FS]), axis=0)
    assert np.abs(other - want).max() > 5.0


# --------------------------------------------------------------------------- the rate loop, tick by tick
# RateControl::update per axis: u = P e + I − D ẇ_f + FF w_sp, e = w_sp − w_f, not clamped (the normalised torque
# setpoint; the allocation limits what the motors make). The integral grows by ki e dt (1 − (e / 400°/s)²)⁺,
# not in the direction in which the allocation saturated on the previous tick, and is clamped to ±0.3.
I_SCALE = 1.0 / math.radians(400.0)
KP, KI = np.array([0.15, 0.15, 0.2]), np.array([0.2, 0.2, 0.1])  # MC_*RATE_P, MC_*RATE_I
S2 = math.sqrt(2.0)


class Tick:
    """The controller's discrete state after one update: its output groups and its memory."""

    def __init__(self, xd):
        self.cmd, self.rate_sp, self.tau, sat, self.mem = (xd.get_vector(k).get_value().copy() for k in range(5))
        self.saturated = sat[0]
        self.integral = self.mem[0:3]
        self.sat_pos, self.sat_neg = self.mem[18:21], self.mem[21:24]


def _controller(asm=ASM, index: int = 0, thrust: float = 20.0):
    ctl = Px4AttitudeController(asm, index)
    ctx = ctl.CreateDefaultContext()
    ctl.GetInputPort("attitude_setpoint").FixValue(ctx, q_rpy(0, 0, 0))
    ctl.GetInputPort("thrust_setpoint").FixValue(ctx, [thrust])
    ctl.GetInputPort("sub_state").FixValue(ctx, np.r_[q_rpy(0, 0, 0), 0.0, 0.0, 0.0])
    return ctl, ctx


def _tick(ctl, ctx, w=None, q_sp=None, thrust=None) -> Tick:
    """One rate-loop update with the given inputs (the attitude stays level)."""
    if w is not None:
        ctl.GetInputPort("sub_state").FixValue(ctx, np.r_[q_rpy(0, 0, 0), w])
    if q_sp is not None:
        ctl.GetInputPort("attitude_setpoint").FixValue(ctx, q_sp)
    if thrust is not None:
        ctl.GetInputPort("thrust_setpoint").FixValue(ctx, [thrust])
    xd = ctl.EvalUniquePeriodicDiscreteUpdate(ctx)
    ctx.SetDiscreteState(xd)
    ctx.SetTime(ctx.get_time() + DT)
    return Tick(xd)


def _set_memory(ctx, integral=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0), sat_pos=(0, 0, 0), sat_neg=(0, 0, 0), tick=0):
    """The loop's memory after a long time at the measured rate w: the gyro filter settled at w (its Direct Form II
    delays w / (1 + a1 + a2)), the D-term filter at 0, and the given integral and saturation flags; the held rate
    setpoint stays the rate_setpoint group's."""
    gyro = np.repeat(np.asarray(w, dtype=float) / (1.0 + A_G[1] + A_G[2]), 2)
    held_rate = ctx.get_discrete_state(1).get_value()
    ctx.get_mutable_discrete_state(4).SetFromVector(
        np.r_[integral, w, gyro, np.zeros(6), sat_pos, sat_neg, float(tick), 1.0, held_rate]
    )


def _inv_curve(rel, f=G.thr_mdl_fac):
    """PX4's FunctionMotors: x = −(1 − f)/(2f) + sqrt((1 − f)²/(4f²) + rel/f)."""
    rel = np.asarray(rel, dtype=float)
    return -(1 - f) / (2 * f) + np.sqrt((1 - f) ** 2 / (4 * f * f) + rel / f)


def _quad_x(t: float, tau) -> np.ndarray:
    """The unsaturated normalised quad-X mix by hand, FLU torques (rotors FR ccw, RL ccw, FL cw, RR cw)."""
    r, p, y = tau
    return np.array(
        [t - r / S2 - p / S2 - y, t + r / S2 + p / S2 - y, t + r / S2 - p / S2 + y, t - r / S2 + p / S2 + y]
    )


def test_rate_loop_p_and_i_by_hand():
    """w_sp = 0 (setpoint = attitude), measured w = (0.5, −0.4, 0.3) rad/s held, so e = −w (the gyro filter
    starts at the first sample and stays there)."""
    ctl, ctx = _controller()
    w = np.array([0.5, -0.4, 0.3])
    e = -w
    t = _tick(ctl, ctx, w=w)
    np.testing.assert_allclose(t.rate_sp, 0.0, atol=1e-15)
    # tick 0: P only (integral 0, no derivative on the first sample): (−0.075, 0.06, −0.06)
    np.testing.assert_allclose(t.tau, [0.15 * -0.5, 0.15 * 0.4, 0.2 * -0.3], rtol=1e-13)
    I1 = KI * e * DT * (1 - (e * I_SCALE) ** 2)  # (−1.9430e-4, 1.5592e-4, −5.8474e-5)
    np.testing.assert_allclose(t.integral, I1, rtol=1e-12)
    np.testing.assert_allclose(t.mem[3:6], w, atol=0)  # the raw rate kept for the next derivative
    np.testing.assert_allclose(t.cmd, _inv_curve(_quad_x(0.5, t.tau)), rtol=1e-12)  # 20 N of 40, unsaturated
    assert t.saturated == 0.0 and not t.sat_pos.any() and not t.sat_neg.any()
    t = _tick(ctl, ctx)
    np.testing.assert_allclose(t.tau, KP * e + I1, rtol=1e-12)
    np.testing.assert_allclose(t.integral, 2 * I1, rtol=1e-12)


def test_rate_loop_d_on_the_measured_rate_by_hand():
    """w steps from 0 to 0.1 rad/s about x between ticks 0 and 1, w_sp = 0. Tick 1: w_f = b0_g · 0.1 = 0.0044280,
    ẇ = 0.1 · 512 = 51.2 rad/s², ẇ_f = b0_d · 51.2 = 1.36740, u = −0.15 w_f − 0.003 ẇ_f = −0.0047664 (I is 0: e was
    0 on tick 0). Tick 2 (same rate): w_f = (b0 + b1) 0.1 − a1 y_1 of the gyro filter, ẇ = 0 so
    ẇ_f = b1_d · 51.2 − a1_d · ẇ_f1, u = −0.15 w_f + I_1 − 0.003 ẇ_f."""
    ctl, ctx = _controller()
    _tick(ctl, ctx, w=[0.0, 0.0, 0.0])
    t = _tick(ctl, ctx, w=[0.1, 0.0, 0.0])
    wf1, wd1 = B_G[0] * 0.1, B_D[0] * 51.2
    assert t.tau[0] == pytest.approx(-0.15 * wf1 - 0.003 * wd1, rel=1e-12)
    assert t.tau[0] == pytest.approx(-0.0047664, abs=1e-7)
    np.testing.assert_allclose(t.tau[1:], 0.0, atol=1e-15)
    I1 = 0.2 * -wf1 * DT * (1 - (wf1 * I_SCALE) ** 2)
    assert t.integral[0] == pytest.approx(I1, rel=1e-12)
    t = _tick(ctl, ctx)
    wf2 = (B_G[0] + B_G[1]) * 0.1 - A_G[1] * wf1
    wd2 = B_D[1] * 51.2 - A_D[1] * wd1
    assert t.tau[0] == pytest.approx(-0.15 * wf2 + I1 - 0.003 * wd2, rel=1e-12)
    # D acts on the measurement only: a step in the rate setpoint gives no derivative kick (below, via FF)


def test_rate_loop_feedforward_and_the_attitude_loop_cadence():
    """FF (0 on the prototype; 0.05 here) times w_sp; the attitude loop runs on every 2nd rate tick
    (1/256 s over 1/512 s): a new attitude setpoint between two attitude ticks waits for the next one."""
    kff = np.array([0.05, 0.04, 0.03])
    ctl, ctx = _controller(replace(ASM, px4=replace(G, rate_ff=kff)))
    t = _tick(ctl, ctx)  # tick 0: attitude tick with a zero error
    np.testing.assert_allclose(t.rate_sp, 0.0, atol=1e-15)
    t = _tick(ctl, ctx, q_sp=q_rpy(0.1, 0, 0))  # tick 1: rate tick only, old w_sp
    np.testing.assert_allclose(t.rate_sp, 0.0, atol=1e-15)
    np.testing.assert_allclose(t.tau, 0.0, atol=1e-15)
    assert t.mem[24] == 0.0  # the tick counter wrapped (k = 2)
    t = _tick(ctl, ctx)  # tick 2: the attitude loop sees the 0.1 rad roll error
    sp = 6.5 * 2 * math.sin(0.05)  # 0.649659 rad/s
    np.testing.assert_allclose(t.rate_sp, [sp, 0.0, 0.0], atol=1e-12)
    assert t.tau[0] == pytest.approx((0.15 * sp + 0.05 * sp), rel=1e-12)  # P + FF, no D kick, I still 0
    np.testing.assert_allclose(t.tau[1:], 0.0, atol=1e-12)
    assert t.mem[24] == 1.0
    t = _tick(ctl, ctx)  # tick 3: the integral of tick 2 enters
    I3 = 0.2 * sp * DT * (1 - (sp * I_SCALE) ** 2)
    assert t.tau[0] == pytest.approx(0.2 * sp + I3, rel=1e-12)
    # FF multiplies the setpoint, not the error: measured 0.2 rad/s roll (settled), tick 4 (a rate tick: w_sp kept)
    _set_memory(ctx, integral=t.integral, w=(0.2, 0.0, 0.0), tick=1)
    t = _tick(ctl, ctx, w=[0.2, 0.0, 0.0])
    assert t.tau[0] == pytest.approx(0.15 * (sp - 0.2) + 2 * I3 + 0.05 * sp, rel=1e-12)


def test_rate_loop_integral_limit_and_attenuation():
    """Clamp: 0.2999 + 0.2 · 0.5/512 · (1 − (0.5/6.981)²) = 0.300094 -> 0.3, and −0.2999 -> −0.3 on pitch.
    Attenuation: yaw error 200°/s gives (1 − (200/400)²) = 0.75 of the plain increment 0.1 e dt; a roll error of
    8 rad/s > 400°/s a negative factor, clamped to 0 (the integral stays). The saturation flags that count are the
    previous tick's (preset clear), whatever this tick's allocation does."""
    ctl, ctx = _controller()
    _set_memory(ctx, integral=(0.2999, -0.2999, 0.0), w=(-0.5, 0.5, 0.0))
    t = _tick(ctl, ctx, w=[-0.5, 0.5, 0.0])
    np.testing.assert_allclose(t.integral[0:2], [0.3, -0.3], atol=0)
    np.testing.assert_allclose(t.tau[0:2], [0.15 * 0.5 + 0.2999, -0.15 * 0.5 - 0.2999], rtol=1e-12)  # the old I
    w = (-8.0, 0.0, -math.radians(200))
    _set_memory(ctx, integral=(-0.2, 0.0, 0.0), w=w)
    t = _tick(ctl, ctx, w=w)
    assert t.integral[2] == pytest.approx(0.1 * math.radians(200) * DT * 0.75, rel=1e-12)  # 5.113e-4
    assert t.integral[0] == -0.2
    assert t.tau[0] == pytest.approx(0.15 * 8.0 - 0.2, rel=1e-12)  # 1.0: not clamped by the rate law


@pytest.mark.parametrize("axis", [0, 1, 2], ids=["roll", "pitch", "yaw"])
@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["positive", "negative"])
def test_allocation_saturation_freezes_the_integral_in_its_direction(axis: int, sign: float):
    """At 4 N (0.1 of full thrust; airmode off the thrust may not rise) a normalised roll or pitch torque above
    (0.1 − 0.025) · √2 = 0.106, or a yaw torque above 0.075, cannot be made. A rate error e = ±1 rad/s (FLU) on one
    axis with a preset integral ±0.1 asks ±0.25 (roll, pitch) or ±0.3 (yaw):
      tick A (flags clear): the allocation saturates, the integral still grows by ki e dt (1 − (e/6.98)²), and the
        flag in the direction of e is raised (FLU: the FRD pitch and yaw signs are flipped back);
      tick B (flag raised, same error): the integral does not move;
      tick C (flag raised, error reversed): it shrinks by the same increment."""
    ctl, ctx = _controller(thrust=4.0)
    w = np.zeros(3)
    w[axis] = -sign  # e = w_sp − w = sign
    integral = np.zeros(3)
    integral[axis] = 0.1 * sign
    _set_memory(ctx, integral=integral, w=w)
    a = _tick(ctl, ctx, w=w)
    assert a.tau[axis] == pytest.approx(sign * (KP[axis] + 0.1), rel=1e-12)
    dI = KI[axis] * DT * (1 - I_SCALE**2)  # per rad/s of error
    assert a.integral[axis] == pytest.approx(0.1 * sign + sign * dI, rel=1e-12)
    assert a.saturated == 1.0
    want_pos, want_neg = np.zeros(3), np.zeros(3)
    (want_pos if sign > 0 else want_neg)[axis] = 1.0
    np.testing.assert_array_equal(a.sat_pos, want_pos)
    np.testing.assert_array_equal(a.sat_neg, want_neg)
    b = _tick(ctl, ctx, w=w)
    assert b.integral[axis] == a.integral[axis]
    np.testing.assert_array_equal(b.sat_pos, want_pos)
    _set_memory(ctx, integral=b.integral, w=-w, sat_pos=b.sat_pos, sat_neg=b.sat_neg)
    c = _tick(ctl, ctx, w=-w)
    assert c.integral[axis] == pytest.approx(a.integral[axis] - sign * dI, rel=1e-12)
    # the other axes asked nothing, were allocated exactly and their integrals stayed 0
    others = [k for k in range(3) if k != axis]
    np.testing.assert_allclose(c.integral[others], 0.0, atol=0)


def test_allocation_flags_stay_clear_when_the_torque_is_made():
    """At 20 N (half collective) a torque of (0.3, −0.2, 0.1) fits: no flag, the integral grows on every axis."""
    ctl, ctx = _controller()
    w = np.array([-2.0, 4.0 / 3.0, -0.5])  # P e = (0.3, −0.2, 0.1)
    _set_memory(ctx, w=w)
    t = _tick(ctl, ctx, w=w)
    np.testing.assert_allclose(t.tau, [0.3, -0.2, 0.1], rtol=1e-12)
    np.testing.assert_allclose(t.cmd, _inv_curve(_quad_x(0.5, t.tau)), rtol=1e-12)
    assert t.saturated == 0.0 and not t.sat_pos.any() and not t.sat_neg.any()
    np.testing.assert_allclose(t.integral, KI * -w * DT * (1 - (w * I_SCALE) ** 2), rtol=1e-12)


def test_thrust_setpoint_is_normalised_clamped_and_nan_is_idle():
    """The thrust setpoint over thrust_max (40 N) is the collective; above 1 the allocation reduces it to full
    thrust, below idle the motors sit at idle (1 N of 40: relative 0.025), NaN asks idle. Commands through PX4's
    inverse thrust curve (THR_MDL_FAC 0.3): 25 N -> inverse(0.625) = 0.689255; idle -> 0.035184."""
    ctl, ctx = _controller()
    np.testing.assert_allclose(_tick(ctl, ctx, thrust=100.0).cmd, 1.0, rtol=1e-12)
    for t_sp in (-5.0, 0.0, float("nan"), 1.0):
        np.testing.assert_allclose(_tick(ctl, ctx, thrust=t_sp).cmd, _inv_curve(0.025), rtol=1e-12)
    assert float(_inv_curve(0.025)) == pytest.approx(0.035184, abs=1e-6)
    np.testing.assert_allclose(_tick(ctl, ctx, thrust=25.0).cmd, _inv_curve(0.625), rtol=1e-12)
    assert float(_inv_curve(0.625)) == pytest.approx(0.689255, abs=1e-5)


def test_initial_thrust_sets_the_initial_command():
    """Before the first tick the commands hold the given thrust (20 N: inverse(0.5) = 0.573385), else idle."""
    for thrust, want in ((20.0, (math.sqrt(109.0) - 7.0) / 6.0), (None, _inv_curve(0.025))):
        ctl = Px4AttitudeController(ASM, 0, thrust)
        cmd = ctl.GetOutputPort("motor_command").Eval(ctl.CreateDefaultContext())
        np.testing.assert_allclose(cmd, want, rtol=1e-12)


def test_rate_loop_each_axis_follows_its_own_setpoint():
    """A setpoint with distinct roll, pitch and yaw errors (rpy 0.15, −0.1, 0.1 rad) at rest: each axis's torque
    setpoint is (P_j + FF_j) w_sp_j, with w_sp read from the ``rate_setpoint`` output port and checked against the
    reference law. Sub-aircraft index 2 with its own motors (4 × 8 N: thrust_max 32 N) and THR_MDL_FAC 0.5: a 16 N
    setpoint is the collective 0.5 (it would be 0.4 of sub 0's 40 N), each motor's command by hand."""
    kff = np.array([0.05, 0.04, 0.03])
    sub2 = replace(ASM.subs[2], thrust_max=32.0, motors=QuadX(8.0, 0.25, 0.2, 0.016))
    asm = replace(ASM, px4=replace(G, rate_ff=kff, thr_mdl_fac=0.5), subs=(*ASM.subs[:2], sub2))
    ctl = Px4AttitudeController(asm, 2)
    assert ctl.index == 2
    ctx = ctl.CreateDefaultContext()
    q_sp = q_rpy(0.15, -0.1, 0.1)
    ctl.GetInputPort("attitude_setpoint").FixValue(ctx, q_sp)
    ctl.GetInputPort("thrust_setpoint").FixValue(ctx, [16.0])
    ctl.GetInputPort("sub_state").FixValue(ctx, np.r_[q_rpy(0, 0, 0), 0.0, 0.0, 0.0])
    ctx.SetDiscreteState(ctl.EvalUniquePeriodicDiscreteUpdate(ctx))
    w_sp = ctl.GetOutputPort("rate_setpoint").Eval(ctx)
    np.testing.assert_allclose(w_sp, reference_rate_setpoint(q_rpy(0, 0, 0), q_sp, G.attitude_p, 0.4, G.rate_limit))
    assert min(abs(w_sp[0] - w_sp[1]), abs(w_sp[1] - w_sp[2]), abs(w_sp[0] - w_sp[2])) > 0.7  # (1.023, −0.566, 0.300)
    tau = ctl.GetOutputPort("torque_setpoint").Eval(ctx)
    np.testing.assert_allclose(tau, (KP + kff) * w_sp, rtol=1e-12)  # (0.20456, −0.10750, 0.06896)
    cmd = ctl.GetOutputPort("motor_command").Eval(ctx)
    np.testing.assert_allclose(cmd, _inv_curve(_quad_x(0.5, tau), 0.5), rtol=1e-12)
    assert ctl.GetOutputPort("allocation_saturated").Eval(ctx)[0] == 0.0


# --------------------------------------------------------------------------- closed loop: PX4, motors, attitude
@pytest.mark.parametrize("thrust", [100.0, 4.0], ids=["above-full", "low"])
def test_closed_attitude_loop_tracks_a_tilt_step_like_px4(thrust: float):
    """One quadrotor on its joint, PX4 -> MotorDynamics -> attitude dynamics: a 20° roll step, starting level with
    the motors at the commanded thrust (clamped to 40 N).

    - 100 N, above full thrust: the allocation reduces the collective to make room for the roll torque (airmode
      off): at the peak torque 0.80 N·m (normalised 0.178) the thrust is 40 (1 − 0.178/√2) = 34.97 N (measured
      minimum 34.97 N), and full thrust again once the tilt is held. Never saturated (the torque is made).
      Measured: 63 % of the step at 0.16 s, within 1° from 0.33 s, no overshoot (19.95° at 1.5 s: the integral
      unwinds slowly), 39.9998 N at the end.
    - 4 N, 0.1 of full: the thrust may not rise, so the roll torque is cut at (0.1 − 0.025) √2 · 4.5 = 0.477 N·m
      (measured max 0.455 N·m) and the allocation saturates (10 of 300 samples): 63 % at 0.185 s, within 1°
      from 0.415 s."""
    t0 = min(thrust, 40.0)
    b = DiagramBuilder()
    ctl = b.AddSystem(Px4AttitudeController(ASM, 0, t0))
    motors = b.AddSystem(MotorDynamics(ASM, np.full(3, t0)))
    dyn = b.AddSystem(SubAircraftAttitudeDynamics(ASM, 0))
    mux = b.AddSystem(Multiplexer([4, 8]))
    others = b.AddSystem(ConstantVectorSource(np.zeros(8)))  # sub-aircraft 1 and 2 spin down, unused
    demux = b.AddSystem(Demultiplexer([3, 6]))
    q_sp = b.AddSystem(ConstantVectorSource(q_rpy(np.radians(20), 0, 0)))
    t_sp = b.AddSystem(ConstantVectorSource([thrust]))
    b.Connect(q_sp.get_output_port(), ctl.GetInputPort("attitude_setpoint"))
    b.Connect(t_sp.get_output_port(), ctl.GetInputPort("thrust_setpoint"))
    b.Connect(dyn.GetOutputPort("sub_state"), ctl.GetInputPort("sub_state"))
    b.Connect(ctl.GetOutputPort("motor_command"), mux.get_input_port(0))
    b.Connect(others.get_output_port(), mux.get_input_port(1))
    b.Connect(mux.get_output_port(0), motors.GetInputPort("motor_command"))
    b.Connect(motors.GetOutputPort("torque"), demux.get_input_port(0))
    b.Connect(demux.get_output_port(0), dyn.GetInputPort("torque"))
    sim = Simulator(b.Build())
    ctx = sim.get_mutable_context()
    c_ctl, c_mot, c_dyn = (s.GetMyContextFromRoot(ctx) for s in (ctl, motors, dyn))
    times = np.arange(0.005, 1.5, 0.005)
    rolls, sat, thr, tq = [], [], [], []
    for t in times:
        sim.AdvanceTo(t)
        x = dyn.GetOutputPort("sub_state").Eval(c_dyn)
        rolls.append(RollPitchYaw(RotationMatrix(Quaternion(x[0:4] / np.linalg.norm(x[0:4])))).roll_angle())
        sat.append(ctl.GetOutputPort("allocation_saturated").Eval(c_ctl)[0])
        thr.append(motors.GetOutputPort("thrust").Eval(c_mot)[0])
        tq.append(motors.GetOutputPort("torque").Eval(c_mot)[0])
    rolls, sat, thr, tq = np.degrees(rolls), np.array(sat), np.array(thr), np.array(tq)
    t63 = times[int(np.argmax(rolls > 0.632 * 20))]
    assert rolls.max() < 20.1  # no overshoot
    if thrust > 40.0:
        assert 0.14 <= t63 <= 0.18  # 0.16 s
        assert np.all(np.abs(rolls[times >= 0.35] - 20) < 1.0)
        assert thr.min() == pytest.approx(40.0 * (1 - tq.max() / 4.5 / math.sqrt(2.0)), abs=0.3)  # 34.97 N
        assert thr.min() < 35.5 and tq.max() > 0.7
        assert not sat.any()
        assert thr[-1] == pytest.approx(40.0, abs=0.01)
    else:
        assert 0.17 <= t63 <= 0.21  # 0.185 s: slower, the torque is cut
        assert np.all(np.abs(rolls[times >= 0.45] - 20) < 1.0)
        assert tq.max() <= (0.1 - 0.025) * math.sqrt(2.0) * 4.5 + 1e-9  # 0.477 N·m
        assert sat.sum() >= 5 and sat[-1] == 0.0
        assert thr[-1] == pytest.approx(4.0, abs=1e-3)
