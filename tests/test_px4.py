"""The PX4 attitude law (mc_att_control) and the rate loop, checked by their defining properties."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from pydrake.common.eigen_geometry import AngleAxis, Quaternion
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from ava_drake.params import load_assembly
from ava_drake.systems import Px4AttitudeController, SubAircraftAttitudeDynamics
from ava_drake.systems.px4 import px4_attitude_rate_setpoint

ASM = load_assembly("prototype")
G = ASM.px4
BIG = np.full(3, 1e3)  # no rate clamp


def q_rpy(r: float, p: float, y: float) -> np.ndarray:
    return RotationMatrix(RollPitchYaw([r, p, y])).ToQuaternion().wxyz()


def test_pure_roll_error_gives_P_times_angle():
    sp = px4_attitude_rate_setpoint(q_rpy(0, 0, 0), q_rpy(0.1, 0, 0), G.attitude_p, G.yaw_weight, BIG)
    np.testing.assert_allclose(sp, [6.5 * 2 * np.sin(0.1 / 2), 0, 0], atol=1e-12)  # e = 2 vec(q_e)


def test_yaw_error_is_weighted_by_yaw_weight():
    # a pure yaw error of 0.2 rad: e = 2 sin(w * 0.2 / 2) with w = MC_YAW_WEIGHT, times MC_YAW_P
    sp = px4_attitude_rate_setpoint(q_rpy(0, 0, 0), q_rpy(0, 0, 0.2), G.attitude_p, G.yaw_weight, BIG)
    np.testing.assert_allclose(sp, [0, 0, 2.8 * 2 * np.sin(0.4 * 0.1)], atol=1e-12)


def test_reduced_attitude_has_priority_over_yaw():
    # tilt error 0.1 rad about x together with a large yaw error: the tilt part is untouched
    sp = px4_attitude_rate_setpoint(q_rpy(0, 0, 0), q_rpy(0.1, 0, 1.5), G.attitude_p, G.yaw_weight, BIG)
    sp_tilt = px4_attitude_rate_setpoint(q_rpy(0, 0, 0), q_rpy(0.1, 0, 0), G.attitude_p, G.yaw_weight, BIG)
    # roll/pitch rates stay those of the tilt alone to first order in the yaw weight mixing
    assert np.hypot(*sp[:2]) == pytest.approx(np.hypot(*sp_tilt[:2]), rel=0.02)
    assert abs(sp[2]) < 2.8 * 1.5  # yaw is weighted down


def test_rate_limits_clamp():
    sp = px4_attitude_rate_setpoint(q_rpy(0, 0, 0), q_rpy(1.5, 0, 0), G.attitude_p, G.yaw_weight, G.rate_limit)
    assert sp[0] == pytest.approx(np.radians(220.0), abs=1e-12)


def test_closed_attitude_loop_tracks_a_tilt_step_like_px4():
    """One quadrotor on its joint: a 20 deg roll step settles; the thrust is clamped to the limits."""
    b = DiagramBuilder()
    ctl = b.AddSystem(Px4AttitudeController(ASM, 0))
    dyn = b.AddSystem(SubAircraftAttitudeDynamics(ASM, 0))
    q_sp = b.AddSystem(ConstantVectorSource(q_rpy(np.radians(20), 0, 0)))
    t_sp = b.AddSystem(ConstantVectorSource([100.0]))  # above thrust_max
    b.Connect(q_sp.get_output_port(), ctl.GetInputPort("attitude_setpoint"))
    b.Connect(t_sp.get_output_port(), ctl.GetInputPort("thrust_setpoint"))
    b.Connect(dyn.GetOutputPort("sub_state"), ctl.GetInputPort("sub_state"))
    b.Connect(ctl.GetOutputPort("torque"), dyn.GetInputPort("torque"))
    d = b.Build()
    sim = Simulator(d)
    ctx = sim.get_mutable_context()
    times, rolls = [], []
    for t in np.arange(0.05, 2.0, 0.05):
        sim.AdvanceTo(t)
        x = dyn.GetOutputPort("sub_state").Eval(dyn.GetMyContextFromRoot(ctx))
        R = RotationMatrix(__import__("pydrake").common.eigen_geometry.Quaternion(x[0:4] / np.linalg.norm(x[0:4])))
        times.append(t)
        rolls.append(RollPitchYaw(R).roll_angle())
    rolls = np.degrees(rolls)
    # first-order attitude loop at P = 6.5 /s behind a ~30 rad/s rate loop: 63 % by ~0.2 s, within 1 deg by 1 s
    k = int(np.argmax(rolls > 0.63 * 20))
    assert 0.1 <= times[k] <= 0.4
    assert np.all(np.abs(rolls[np.array(times) >= 1.0] - 20) < 1.0)
    assert rolls.max() < 20 * 1.15  # little overshoot
    thrust = ctl.GetOutputPort("thrust").Eval(ctl.GetMyContextFromRoot(ctx))[0]
    assert thrust == ASM.subs[0].thrust_max


# --------------------------------------------------------------------------- an independent reference of the law
# PX4's AttitudeControl::update (src/modules/mc_att_control/AttitudeControl/AttitudeControl.cpp), rebuilt on
# pydrake's Quaternion and AngleAxis (not on ava_drake.rotations):
#   1. qd_red: the shortest arc taking the current thrust axis e_z = R(q) e3 to the desired one R(q_d) e3,
#      right-multiplied by q (a world-frame tilt applied to the current attitude); if its x or y component
#      exceeds 1 - 1e-5 (thrust axes opposite) PX4 takes the full setpoint instead.
#   2. q_mix = qd_red⁻¹ q_d, canonical (w >= 0): by construction a rotation about body z, the remaining yaw.
#      Its w and z are clamped to [-1, 1] and the angle scaled by the yaw weight w_y:
#      qd = qd_red (cos(w_y acos(q_mix.w)), 0, 0, sin(w_y asin(q_mix.z))).
#   3. qe = q⁻¹ qd, e = 2 vec(qe) with w >= 0; rate = P ∘ e, clamped to the rate limits.
# The yaw P gain is taken as given: PX4's setProportionalGain divides MC_YAW_P by the yaw weight before this
# law runs and ava's px4.py does not yet (issue 13 changes the gain, not the law checked here).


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
    """PX4's attitude law (steps 1-3 above); ``tilt_first=False`` is the naive law P ∘ 2 vec(q⁻¹ q_d)."""
    q, q_d = _quat(q), _quat(q_d)
    if not tilt_first:
        return np.clip(P * 2.0 * _canonical(q.inverse().multiply(q_d))[1:], -limit, limit)
    arc = _shortest_arc(_thrust_axis(q), _thrust_axis(q_d))
    qd_red = q_d if abs(arc.x()) > 1 - 1e-5 or abs(arc.y()) > 1 - 1e-5 else arc.multiply(q)
    mix = np.clip(_canonical(qd_red.inverse().multiply(q_d)), -1.0, 1.0)
    yaw = Quaternion(math.cos(yaw_weight * math.acos(mix[0])), 0.0, 0.0, math.sin(yaw_weight * math.asin(mix[3])))
    e = 2.0 * _canonical(q.inverse().multiply(qd_red.multiply(yaw)))[1:]
    return np.clip(P * e, -limit, limit)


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
    # the tilt-first step matters on these attitudes: the naive law differs (measured median 0.84 rad/s unclamped,
    # 0.74 clamped; the largest difference from the reference above: 6.1e-14 rad/s)
    naive = np.array(
        [
            reference_rate_setpoint(q, qd, P, G.yaw_weight, limit, tilt_first=False)
            for q, qd in zip(qs, qds, strict=True)
        ]
    )
    assert np.median(np.abs(naive - want).max(axis=1)) > 0.35
    if limit is G.rate_limit:
        assert np.sum(np.abs(want) >= limit - 1e-12) > 180  # the clamp is reached (measured 373 of 1800 entries)
    # other yaw weights: 0 (tilt only), 1 (the full attitude: equals the naive law)
    for w_y in (0.0, 1.0):
        for q, qd in zip(qs[:50], qds[:50], strict=True):
            np.testing.assert_allclose(
                px4_attitude_rate_setpoint(q, qd, P, w_y, limit),
                reference_rate_setpoint(q, qd, P, w_y, limit),
                atol=1e-12,
            )


def test_tilt_with_a_large_yaw_error_by_hand():
    """q = identity, q_d = Rz(ψ) Rx(θ) (θ = 0.3 rad roll, ψ = 1.5 rad yaw), yaw weight w = 0.4.

    The desired thrust axis is Rz(ψ) Rx(θ) e3 = (sin ψ sin θ, −cos ψ sin θ, cos θ); the shortest arc from e3
    turns by θ about e3 × that / sin θ = (cos ψ, sin ψ, 0), so qd_red = Rz(ψ) Rx(θ) Rz(−ψ) and
    q_mix = qd_red⁻¹ q_d = Rz(ψ): a pure yaw of ψ. Weighted: qd = Rz(ψ) Rx(θ) Rz((w − 1) ψ).
    The quaternion of Rz(a) Rx(θ) Rz(b) (z-x-z Euler angles) is
    (cos θ/2 cos (a+b)/2, sin θ/2 cos (a−b)/2, sin θ/2 sin (a−b)/2, cos θ/2 sin (a+b)/2), so with a = ψ,
    b = (w − 1) ψ:  e = 2 (sin θ/2 cos((2−w)ψ/2), sin θ/2 sin((2−w)ψ/2), cos θ/2 sin(wψ/2)).
    The naive full-quaternion law is the same with w = 1 for the mixing and b = 0:
    e = 2 (sin θ/2 cos ψ/2, sin θ/2 sin ψ/2, cos θ/2 sin ψ/2).
    """
    th, psi, w = 0.3, 1.5, G.yaw_weight
    P = G.attitude_p
    px4 = P * 2 * np.array(
        [math.sin(th / 2) * math.cos((2 - w) * psi / 2), math.sin(th / 2) * math.sin((2 - w) * psi / 2),
         math.cos(th / 2) * math.sin(w * psi / 2)]
    )  # fmt: skip
    naive = (
        P
        * 2
        * np.array(
            [
                math.sin(th / 2) * math.cos(psi / 2),
                math.sin(th / 2) * math.sin(psi / 2),
                math.cos(th / 2) * math.sin(psi / 2),
            ]
        )
    )
    sp = px4_attitude_rate_setpoint(q_rpy(0, 0, 0), q_rpy(th, 0, psi), P, w, BIG)
    np.testing.assert_allclose(sp, px4, atol=1e-12)  # (0.70395, 1.81067, 1.63633) rad/s
    # the naive law asks (1.42145, 1.32422, 3.77431): 0.72 rad/s more roll, 2.14 rad/s more yaw
    np.testing.assert_allclose(px4 - naive, [-0.71750, 0.48645, -2.13798], atol=1e-5)
    assert np.abs(sp - naive).max() > 2.0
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
      x: q_d = (c sin δ/2, c cos δ/2, −s cos δ/2, s sin δ/2);  y: q_d = (c sin δ/2, s cos δ/2, c cos δ/2, s sin δ/2).
    Without the branch the yaw would be mixed: q_mix = Rz(0.5), weighted Rz(0.2), e ≈ 2 (cos .1, −sin .1, 0),
    resp. 2 (sin .1, cos .1, 0). The setpoint −q_d (same attitude) gives qe with w < 0: the canonical sign is
    needed. (A yaw applied after the tilt would turn the arc's axis off x and y and PX4's test would not fire.)"""
    c, s, cd, sd = math.cos(0.25), math.sin(0.25), math.cos(d / 2), math.sin(d / 2)
    if axis == "roll":
        tilt, full, mixed = RotationMatrix.MakeXRotation(math.pi - d), [c * cd, -s * cd, s * sd], [1, -math.sin(0.1)]
    else:
        tilt, full, mixed = RotationMatrix.MakeYRotation(math.pi - d), [s * cd, c * cd, s * sd], [0, math.sin(0.1)]
    q_d = tilt.multiply(RotationMatrix.MakeZRotation(0.5)).ToQuaternion().wxyz()
    sp = px4_attitude_rate_setpoint(q_rpy(0, 0, 0), sign * q_d, G.attitude_p, G.yaw_weight, BIG)
    np.testing.assert_allclose(sp, G.attitude_p * 2 * np.array(full), atol=1e-12)  # e.g. (12.5959, −3.2163, ~0) rad/s
    k = mixed[0]  # the other tilt axis: |3.216| against |1.298| rad/s
    assert abs(sp[k] - 6.5 * 2 * mixed[1]) > 1.5  # the branch was taken


def test_inputs_are_normalised():
    q, q_d = q_rpy(0.2, -0.1, 0.3), q_rpy(-0.3, 0.2, 2.0)
    a = px4_attitude_rate_setpoint(q, q_d, G.attitude_p, G.yaw_weight, BIG)
    b = px4_attitude_rate_setpoint(3.0 * q, -0.5 * q_d, G.attitude_p, G.yaw_weight, BIG)
    np.testing.assert_allclose(b, a, atol=1e-12)
    np.testing.assert_allclose(a, reference_rate_setpoint(q, q_d, G.attitude_p, G.yaw_weight, BIG), atol=1e-12)


# --------------------------------------------------------------------------- the rate loop, tick by tick
# RateControl::update per axis: u = P e + I − D ẇ_f + FF w_sp, e = w_sp − w, clamped to [−1, 1] and scaled to
# N·m by torque_scale (3.18, 3.18, 0.64 N·m). ẇ_f is a first-order low-pass of the measured rate's difference
# quotient, α = dt / (1/(2π·30 Hz) + dt), dt = 1/512 s (α = 0.26909). The integral grows by
# ki e dt (1 − (e / 400°/s)²)⁺, not at all in the direction of a saturated output, and is clamped to ±0.3.
DT = G.rate_period
ALPHA = DT / (1.0 / (2 * math.pi * G.dterm_cutoff_hz) + DT)
SCALE = ASM.subs[0].torque_scale
I_SCALE = 1.0 / math.radians(400.0)


def _controller(asm=ASM, fail_time: float | None = None):
    ctl = Px4AttitudeController(asm, 0, fail_time=fail_time)
    ctx = ctl.CreateDefaultContext()
    ctl.GetInputPort("attitude_setpoint").FixValue(ctx, q_rpy(0, 0, 0))
    ctl.GetInputPort("thrust_setpoint").FixValue(ctx, [20.0])
    ctl.GetInputPort("sub_state").FixValue(ctx, np.r_[q_rpy(0, 0, 0), 0.0, 0.0, 0.0])
    return ctl, ctx


def _tick(ctl, ctx, w=None, q_sp=None, thrust=None) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """One rate-loop update with the given inputs: (torque N·m, thrust N, rate setpoint, memory)."""
    if w is not None:
        ctl.GetInputPort("sub_state").FixValue(ctx, np.r_[q_rpy(0, 0, 0), w])
    if q_sp is not None:
        ctl.GetInputPort("attitude_setpoint").FixValue(ctx, q_sp)
    if thrust is not None:
        ctl.GetInputPort("thrust_setpoint").FixValue(ctx, [thrust])
    xd = ctl.EvalUniquePeriodicDiscreteUpdate(ctx)
    ctx.SetDiscreteState(xd)
    ctx.SetTime(ctx.get_time() + DT)
    return tuple(xd.get_vector(k).get_value().copy() for k in range(4))  # torque, thrust, rate_sp, memory


def _set_memory(ctx, integral=(0.0, 0.0, 0.0), w_prev=(0.0, 0.0, 0.0), wdot_f=(0.0, 0.0, 0.0), tick=0.0) -> None:
    ctx.get_mutable_discrete_state(3).SetFromVector(np.r_[integral, w_prev, wdot_f, tick, 1.0])


def test_rate_loop_p_and_i_by_hand():
    """w_sp = 0 (setpoint = attitude), measured w = (0.5, −0.4, 0.3) rad/s, so e = −w."""
    ctl, ctx = _controller()
    w = np.array([0.5, -0.4, 0.3])
    e = -w
    tau, thrust, w_sp, mem = _tick(ctl, ctx, w=w)
    np.testing.assert_allclose(w_sp, 0.0, atol=1e-15)
    # tick 0: P only (integral 0, no derivative on the first sample): (−0.2385, 0.1908, −0.0384) N·m
    np.testing.assert_allclose(tau, [0.15 * -0.5 * 3.18, 0.15 * 0.4 * 3.18, 0.2 * -0.3 * 0.64], atol=1e-14)
    I1 = np.array([0.2, 0.2, 0.1]) * e * DT * (1 - (e * I_SCALE) ** 2)  # (−1.9430e-4, 1.5592e-4, −5.8474e-5)
    np.testing.assert_allclose(mem[0:3], I1, rtol=1e-12)
    np.testing.assert_allclose(mem[3:6], w, atol=0)  # the rate kept for the next derivative
    assert thrust[0] == 20.0
    tau, *_ = _tick(ctl, ctx)
    np.testing.assert_allclose(tau, (np.array([0.15, 0.15, 0.2]) * e + I1) * SCALE, rtol=1e-12)


def test_rate_loop_d_on_the_measured_rate_by_hand():
    """w steps from 0 to 0.1 rad/s about x between two ticks with w_sp = 0: ẇ = 0.1·512 = 51.2 rad/s²,
    ẇ_f = α·51.2 = 13.777, u = −0.15·0.1 − 0.003·13.777 = −0.056332 (I is 0: e was 0 at tick 0). On the next
    tick with the same rate the filter decays: ẇ_f = (1 − α)·13.777, u = −0.015 + I − 0.003 (1 − α) 13.777."""
    ctl, ctx = _controller()
    _tick(ctl, ctx, w=[0.0, 0.0, 0.0])
    tau, _, _, mem = _tick(ctl, ctx, w=[0.1, 0.0, 0.0])
    wf = ALPHA * 0.1 / DT
    assert ALPHA == pytest.approx(0.26909, abs=1e-5)
    np.testing.assert_allclose(mem[6:9], [wf, 0.0, 0.0], rtol=1e-12, atol=1e-15)
    assert tau[0] == pytest.approx((-0.15 * 0.1 - 0.003 * wf) * 3.18, rel=1e-12)  # −0.17914 N·m
    I2 = 0.2 * -0.1 * DT * (1 - (0.1 * I_SCALE) ** 2)
    tau, _, _, mem = _tick(ctl, ctx)
    assert mem[6] == pytest.approx((1 - ALPHA) * wf, rel=1e-12)
    assert tau[0] == pytest.approx((-0.15 * 0.1 + I2 - 0.003 * (1 - ALPHA) * wf) * 3.18, rel=1e-12)
    # D acts on the measurement only: a step in the rate setpoint gives no derivative kick (tested below via FF)


def test_rate_loop_feedforward_and_the_attitude_loop_cadence():
    """FF (0 on the prototype; 0.05 here) times w_sp; the attitude loop runs on every 2nd rate tick
    (1/256 s over 1/512 s): a new attitude setpoint between two attitude ticks waits for the next one."""
    kff = np.array([0.05, 0.04, 0.03])
    asm = replace(ASM, px4=replace(G, rate_ff=kff))
    ctl, ctx = _controller(asm)
    tau, _, w_sp, _ = _tick(ctl, ctx)  # tick 0: attitude tick with a zero error
    np.testing.assert_allclose(w_sp, 0.0, atol=1e-15)
    tau, _, w_sp, mem = _tick(ctl, ctx, q_sp=q_rpy(0.1, 0, 0))  # tick 1: rate tick only, old w_sp
    np.testing.assert_allclose(w_sp, 0.0, atol=1e-15)
    np.testing.assert_allclose(tau, 0.0, atol=1e-15)
    assert mem[9] == 0.0  # the tick counter wrapped (k = 2)
    tau, _, w_sp, mem = _tick(ctl, ctx)  # tick 2: the attitude loop sees the 0.1 rad roll error
    sp = 6.5 * 2 * math.sin(0.05)  # 0.649659 rad/s
    np.testing.assert_allclose(w_sp, [sp, 0.0, 0.0], atol=1e-12)
    assert tau[0] == pytest.approx((0.15 * sp + 0.05 * sp) * 3.18, rel=1e-12)  # P + FF, no D kick, I still 0
    np.testing.assert_allclose(tau[1:], 0.0, atol=1e-12)
    assert mem[9] == 1.0


def test_rate_loop_integral_limit_saturation_and_anti_windup():
    ctl, ctx = _controller()
    # integral clamp: 0.2999 + 0.2·0.5/512·(1 − (0.5/6.981)²) = 0.300094 -> 0.3; and −0.2999 -> −0.3 on pitch
    _set_memory(ctx, integral=(0.2999, -0.2999, 0.0))
    *_, mem = _tick(ctl, ctx, w=[-0.5, 0.5, 0.0])
    np.testing.assert_allclose(mem[0:2], [0.3, -0.3], atol=0)
    # output saturation, same sign as e: u = 0.15·6 + 0.2 = 1.1 -> torque = 3.18 N·m and the integral frozen
    # (it would grow by 0.2·6/512·(1 − (6/6.981)²) = 6.2e-4); mirrored on pitch
    _set_memory(ctx, integral=(0.2, -0.2, 0.0))
    tau, _, _, mem = _tick(ctl, ctx, w=[-6.0, 6.0, 0.0])
    np.testing.assert_allclose(tau[:2], [3.18, -3.18], atol=0)
    np.testing.assert_allclose(mem[0:2], [0.2, -0.2], atol=0)
    # saturated the other way from e: a large filtered derivative (−400 rad/s², decays to (1 − α)(−400)) pushes
    # u = −0.15·0.5 + 0.3 + 0.003·(1 − α)·400 = 1.102 past 1 while e = −0.5 < 0: the integral may shrink
    _set_memory(ctx, integral=(0.3, -0.3, 0.0), w_prev=(0.5, -0.5, 0.0), wdot_f=(-400.0, 400.0, 0.0))
    tau, _, _, mem = _tick(ctl, ctx, w=[0.5, -0.5, 0.0])
    np.testing.assert_allclose(tau[:2], [3.18, -3.18], atol=0)
    dI = 0.2 * 0.5 * DT * (1 - (0.5 * I_SCALE) ** 2)
    np.testing.assert_allclose(mem[0:2], [0.3 - dI, -0.3 + dI], rtol=1e-12)
    # saturated in the direction of a small e (0.5 rad/s, below 1): frozen too. u = 0.075 + 0.25 + 0.877 = 1.20
    _set_memory(ctx, integral=(0.25, -0.25, 0.0), w_prev=(-0.5, 0.5, 0.0), wdot_f=(-400.0, 400.0, 0.0))
    tau, _, _, mem = _tick(ctl, ctx, w=[-0.5, 0.5, 0.0])
    np.testing.assert_allclose(tau[:2], [3.18, -3.18], atol=0)
    np.testing.assert_allclose(mem[0:2], [0.25, -0.25], atol=0)


def test_rate_loop_integral_attenuation_for_large_errors():
    """Yaw error 200 deg/s: (1 − (200/400)²) = 0.75 of the plain increment 0.1 e dt (u = 0.2·3.49 = 0.70 < 1).
    Roll error 8 rad/s > 400 deg/s: the factor is negative, clamped to 0 (u = 1.2 − 0.2 − 0.003·400(1 − α)
    = 0.123 < 1 thanks to a preset derivative, so the branch is the unsaturated one)."""
    ctl, ctx = _controller()
    _set_memory(ctx, integral=(-0.2, 0.0, 0.0), w_prev=(-8.0, 0.0, -math.radians(200)), wdot_f=(400.0, 0.0, 0.0))
    tau, _, _, mem = _tick(ctl, ctx, w=[-8.0, 0.0, -math.radians(200)])
    assert abs(tau[0]) < 3.18 and abs(tau[2]) < 0.64  # not saturated
    assert mem[2] == pytest.approx(0.1 * math.radians(200) * DT * 0.75, rel=1e-12)  # 5.113e-4
    assert mem[0] == -0.2


def test_thrust_is_clamped_nan_is_t_min_and_a_failed_motor_stops():
    ctl, ctx = _controller()
    assert _tick(ctl, ctx, thrust=100.0)[1][0] == ASM.subs[0].thrust_max  # 40 N
    assert _tick(ctl, ctx, thrust=-5.0)[1][0] == ASM.subs[0].thrust_min  # 1 N
    assert _tick(ctl, ctx, thrust=float("nan"))[1][0] == ASM.subs[0].thrust_min
    assert _tick(ctl, ctx, thrust=25.0)[1][0] == 25.0
    ctl, ctx = _controller(fail_time=2 * DT)
    w = [0.5, 0.5, 0.5]
    tau, thrust, *_ = _tick(ctl, ctx, w=w)  # t = 0
    assert thrust[0] == 20.0 and np.all(np.abs(tau) > 0.03)
    tau, thrust, *_ = _tick(ctl, ctx)  # t = dt < fail_time
    assert thrust[0] == 20.0 and np.all(np.abs(tau) > 0.03)
    tau, thrust, *_ = _tick(ctl, ctx)  # t = 2 dt: failed
    assert thrust[0] == 0.0 and np.all(tau == 0.0)


def test_rate_loop_each_axis_follows_its_own_setpoint():
    """A setpoint with distinct roll, pitch and yaw errors (rpy 0.1, −0.15, 0.3 rad) at rest: each axis's torque
    is (P_j + FF_j) w_sp_j scale_j, with w_sp read from the ``rate_setpoint`` output port and checked against
    the reference law. Sub-aircraft index 2 with its own torque scale and thrust limit (the index picks them)."""
    kff = np.array([0.05, 0.04, 0.03])
    sub2 = replace(ASM.subs[2], torque_scale=np.array([2.0, 3.0, 0.5]), thrust_max=30.0)
    asm = replace(ASM, px4=replace(G, rate_ff=kff), subs=(*ASM.subs[:2], sub2))
    ctl = Px4AttitudeController(asm, 2)
    assert ctl.index == 2
    ctx = ctl.CreateDefaultContext()
    q_sp = q_rpy(0.1, -0.15, 0.3)
    ctl.GetInputPort("attitude_setpoint").FixValue(ctx, q_sp)
    ctl.GetInputPort("thrust_setpoint").FixValue(ctx, [35.0])
    ctl.GetInputPort("sub_state").FixValue(ctx, np.r_[q_rpy(0, 0, 0), 0.0, 0.0, 0.0])
    ctx.SetDiscreteState(ctl.EvalUniquePeriodicDiscreteUpdate(ctx))
    w_sp = ctl.GetOutputPort("rate_setpoint").Eval(ctx)
    np.testing.assert_allclose(w_sp, reference_rate_setpoint(q_rpy(0, 0, 0), q_sp, G.attitude_p, 0.4, G.rate_limit))
    assert min(abs(w_sp[0] - w_sp[1]), abs(w_sp[1] - w_sp[2]), abs(w_sp[0] - w_sp[2])) > 0.25  # (0.862, −0.789, 0.343)
    tau = ctl.GetOutputPort("torque").Eval(ctx)
    np.testing.assert_allclose(tau, (G.rate_p + kff) * w_sp * np.array([2.0, 3.0, 0.5]), rtol=1e-12)
    assert ctl.GetOutputPort("thrust").Eval(ctx)[0] == 30.0
