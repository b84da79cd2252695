"""The TLC of eqs. (17)-(25) against hand formulas (``ava_drake/systems/tlc.py``, DESIGN §2-4, README "Gains").

Every expectation here is written again from the paper in this file, with rotations, quaternions and the
exponential map taken from pydrake / scipy (never from ``ava_drake.rotations``) and ẇ_0d taken from a central
finite difference of w_0d along a consistent trajectory (never from the module's analytic derivative):

- outer loop (eqs. 17-20, DESIGN §3): ``w̄_0 = R_0ᵀR_d w_d``, ``e_R = ½(R_dᵀR_0 − R_0ᵀR_d)^∨``,
  ``w̃_0 = −K_I1 ∫e_R − K_P1 e_R``, ``w_0d = clip(w̄_0 + w̃_0, ±1.5 rad/s)``;
- inner loop (eqs. 21-23): ``τ_0d = M_t ẇ_0d + w_0d × M_t w_0d − K_2 (w_0 − w_0d)``;
- position (eq. 25 in z-up, DESIGN §2): ``F_0d = m_t R_0ᵀ(p̈_d − K_3 ė_p − K_4 e_p − K_i ∫e_p + g e3)``.

Gains of ``prototype.yaml`` by hand (DESIGN §4, README "Gains"): ω₁ = 1.2, ζ₁ = 1 → K_P1 = 2ζ₁ω₁ = 2.4 /s,
K_I1 = ω₁² = 1.44 /s²; K_2 = M_t ω₂ with ω₂ = 4 /s; position poles (s + 0.5)(s² + 2·1·1.5 s + 1.5²)
= s³ + 3.5 s² + 3.75 s + 1.125, so K_3 = 3.5 /s, K_4 = 3.75 /s², K_i = 1.125 /s³.
"""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput
from scipy.spatial.transform import Rotation

from ava_drake.params import load_assembly
from ava_drake.systems.statistics import statistics_from_samples
from ava_drake.systems.tlc import TlcController

ASM = load_assembly("prototype")
M_T = ASM.M_t  # kg·m², the controller's model (a parameter, not a formula under test)
M_TOT = 6.24  # kg, Table 1: the whole AVA
G = 9.81  # m/s²
DT = 1.0 / 128.0  # s, tlc.period
K_P1, K_I1, OMEGA_2 = 2.4, 1.44, 4.0
K_3, K_4, K_I = 3.5, 3.75, 1.125
W_LIM = 1.5  # rad/s, angular_rate_limit
INT_R_LIM, INT_P_LIM = 1.0, 4.4  # rad·s, m·s (prototype.yaml: sized for a 5 cm COM error and a 2.5 kg load)


def rot(rpy_deg: tuple[float, float, float]) -> np.ndarray:
    """R = Rz(y) Ry(p) Rx(r) from pydrake."""
    return RotationMatrix(RollPitchYaw(np.radians(rpy_deg))).matrix()


def quat(R: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of R from pydrake."""
    return RotationMatrix(R).ToQuaternion().wxyz()


def expm_so3(phi: np.ndarray) -> np.ndarray:
    """exp(φ^) from scipy."""
    return Rotation.from_rotvec(phi).as_matrix()


def skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def pack(p, R0, v, w0, pd, vd, ad, Rd, wd, alphad) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """payload_state (13) and reference (19) vectors (layout of ``ava_drake.state``, spelled out here)."""
    x = np.concatenate([p, quat(R0), v, w0]).astype(float)
    ref = np.concatenate([pd, vd, ad, quat(Rd), wd, alphad]).astype(float)
    return x, ref


def hand_e_R(R0: np.ndarray, Rd: np.ndarray) -> np.ndarray:
    S = 0.5 * (Rd.T @ R0 - R0.T @ Rd)
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


def hand_w0d(R0: np.ndarray, Rd: np.ndarray, wd: np.ndarray, int_R: np.ndarray) -> np.ndarray:
    """Eqs. (17), (19), (20) with the per-axis rate limit."""
    w_bar = R0.T @ Rd @ wd
    return np.clip(w_bar - K_I1 * int_R - K_P1 * hand_e_R(R0, Rd), -W_LIM, W_LIM)


def hand_w0d_dot_fd(R0, w0, Rd, wd, alphad, int_R, h: float = 1e-5) -> np.ndarray:  # noqa: ANN001
    """ẇ_0d by a central difference along a consistent trajectory: Ṙ_0 = R_0 ŵ_0 (w_0 held),
    R_d(s) = R_d exp((s w_d + s²/2 α_d)^) (so Ṙ_d = R_d ŵ_d and ẇ_d = α_d at s = 0), d/dt ∫e_R = e_R.
    The O(h²) terms of each curve are symmetric in ±h and cancel: the error is O(h²)·w_0d'''."""
    e_R = hand_e_R(R0, Rd)

    def at(s: float) -> np.ndarray:
        R0s = R0 @ expm_so3(s * w0)
        Rds = Rd @ expm_so3(s * wd + 0.5 * s * s * alphad)
        return hand_w0d(R0s, Rds, wd + s * alphad, int_R + s * e_R)

    return (at(h) - at(-h)) / (2 * h)


def hand_tau(R0, w0, Rd, wd, alphad, int_R) -> np.ndarray:  # noqa: ANN001
    """Eqs. (21)-(23): τ_0d = M_t ẇ_0d + w_0d × M_t w_0d − M_t ω₂ (w_0 − w_0d)."""
    w0d = hand_w0d(R0, Rd, wd, int_R)
    w0d_dot = hand_w0d_dot_fd(R0, w0, Rd, wd, alphad, int_R)
    return M_T @ w0d_dot + np.cross(w0d, M_T @ w0d) - OMEGA_2 * M_T @ (w0 - w0d)


def hand_F(R0, p, v, pd, vd, ad, int_p) -> np.ndarray:  # noqa: ANN001
    """Eq. (25) in z-up with the position integral."""
    e_p, e_v = p - pd, v - vd
    return M_TOT * R0.T @ (ad - K_3 * e_v - K_4 * e_p - K_I * int_p + np.array([0.0, 0.0, G]))


def drive(
    x: np.ndarray, ref: np.ndarray, steps: int, saturated: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run the TlcController LeafSystem with fixed inputs: returns (wrench, w_0d port, discrete state).

    The initialization event computes the first command with the integrals untouched (dt = 0); each periodic
    update adds e·dt to the integrals, then recomputes. ``AdvanceTo(k dt)`` runs the updates at 0, dt, ...,
    (k−1)dt (the one due at k dt waits for the next step), i.e. k updates."""
    ctl = TlcController(ASM)
    sim = Simulator(ctl)
    ctx = sim.get_mutable_context()
    ctl.GetInputPort("payload_state").FixValue(ctx, x)
    ctl.GetInputPort("reference").FixValue(ctx, ref)
    if saturated is not None:
        ctl.GetInputPort("allocation_saturated").FixValue(ctx, [saturated])
    sim.Initialize()
    if steps:
        sim.AdvanceTo(steps * DT)
    # the number of periodic updates is the one assumed (the statistics count them, in the Context)
    assert ctl.GetOutputPort("controller_statistics").Eval(ctx)[0] == steps
    wrench = ctl.GetOutputPort("wrench_command").Eval(ctx)
    w0d = ctl.GetOutputPort("angular_velocity_command").Eval(ctx)
    return wrench, w0d, ctx.get_discrete_state(0).CopyToVector()


# a general 6-D case: tilted, turning platform, moving reference, nothing saturated
P0, V0 = np.array([0.3, -0.2, 1.1]), np.array([0.4, 0.1, -0.3])
R0_GEN, W0_GEN = rot((12.0, -8.0, 25.0)), np.array([0.6, -0.4, 0.5])
PD, VD, AD = np.array([0.1, 0.2, 1.0]), np.array([0.2, -0.1, 0.05]), np.array([0.5, -0.3, 0.8])
RD_GEN, WD_GEN, ALPHAD_GEN = rot((5.0, 10.0, 40.0)), np.array([0.5, 0.6, -0.7]), np.array([0.3, -0.2, 0.4])


def test_gains_are_the_pd_spectral_ones() -> None:
    """The hand gains above are the ones the assembly file asks for (DESIGN §4)."""
    g = ASM.tlc
    assert (g.K_P1, g.K_I1) == pytest.approx((2 * 1.0 * 1.2, 1.2**2))
    assert (g.omega_att_inner, g.period, g.angular_rate_limit) == (OMEGA_2, DT, W_LIM)
    np.testing.assert_allclose(np.poly([-0.5, -1.5, -1.5]), [1.0, K_3, K_4, K_I], rtol=1e-12)  # (s+.5)(s+1.5)²
    assert ASM.m_t == pytest.approx(M_TOT) and ASM.gravity == G


def test_hover_at_rest_asks_exactly_for_the_weight_in_z_up() -> None:
    """Eq. (25) in z-up (DESIGN §2): level, on the reference, at rest → F = (0, 0, m_t g) = 61.2144 N, τ = 0.
    Tilted by roll 30° with no error → F = m_t g R_0ᵀ e3 = m_t g (0, sin 30°, cos 30°) (third row of Rx)."""
    I3, z = np.eye(3), np.zeros(3)
    x, ref = pack(PD, I3, z, z, PD, z, z, I3, z, z)
    wrench, w0d, _ = drive(x, ref, 0)
    np.testing.assert_allclose(wrench, [0, 0, 6.24 * 9.81, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(w0d, 0.0, atol=1e-15)
    R = rot((30.0, 0.0, 0.0))
    x, ref = pack(PD, R, z, z, PD, z, z, R, z, z)
    wrench, _, _ = drive(x, ref, 0)
    np.testing.assert_allclose(wrench[:3], 6.24 * 9.81 * np.array([0.0, 0.5, np.sqrt(3) / 2]), atol=1e-12)
    np.testing.assert_allclose(wrench[3:], 0.0, atol=1e-12)


def test_attitude_error_and_rate_command_by_hand() -> None:
    """R_d = I, R_0 = Rz(30°): e_R = ½(R_0 − R_0ᵀ)^∨ = (0, 0, sin 30°) = (0, 0, 0.5); with w_d = 0 and
    ∫e_R = 0: w_0d = −K_P1 e_R = (0, 0, −1.2) rad/s. Each update adds 0.5/128 to ∫e_R,z while w_0d is not clipped
    (conditional integration): w_0d,z = −1.2 − 1.44 ∫e_R,z reaches −1.5 once ∫e_R,z >= 0.3/1.44 = 0.2083, i.e.
    after the 54th update (54·0.5/128 = 0.2109 rad·s), and there it stops: after 64 updates it is still 0.2109
    (without the freeze it would be 0.25) and w_0d,z is clipped at −1.5 rad/s."""
    z = np.zeros(3)
    x, ref = pack(PD, rot((0.0, 0.0, 30.0)), z, z, PD, z, z, np.eye(3), z, z)
    _, w0d, _ = drive(x, ref, 0)
    np.testing.assert_allclose(w0d, [0.0, 0.0, -1.2], atol=1e-12)
    _, w0d, s = drive(x, ref, 64)
    np.testing.assert_allclose(s[6:9], [0.0, 0.0, 54 * 0.5 / 128], atol=1e-12)
    np.testing.assert_allclose(w0d, [0.0, 0.0, -1.5], atol=1e-12)
    _, w0d, _ = drive(x, ref, 16)  # ∫e_R = 16/128·0.5 = 0.0625: −1.2 − 0.09 = −1.29, not clipped
    np.testing.assert_allclose(w0d, [0.0, 0.0, -1.29], atol=1e-12)


def test_a_saturated_allocation_freezes_both_integrals() -> None:
    """With ``allocation_saturated`` = 1 no integral grows (the 30-update case above stays at 0 on both), and the
    command is the proportional part alone; with 0 it is the unsaturated run."""
    x, ref = pack(P0, R0_GEN, V0, W0_GEN, PD, VD, AD, RD_GEN, WD_GEN, ALPHAD_GEN)
    wrench, w0d, s = drive(x, ref, 30, saturated=1.0)
    np.testing.assert_array_equal(s[6:12], 0.0)
    z = np.zeros(3)
    np.testing.assert_allclose(w0d, hand_w0d(R0_GEN, RD_GEN, WD_GEN, z), atol=1e-12)
    np.testing.assert_allclose(wrench[:3], hand_F(R0_GEN, P0, V0, PD, VD, AD, z), atol=1e-9)
    _, _, s_free = drive(x, ref, 30, saturated=0.0)
    np.testing.assert_allclose(s_free[6:9], 30 * DT * hand_e_R(R0_GEN, RD_GEN), atol=1e-12)


def test_general_command_matches_eqs_17_to_25() -> None:
    """Tilted, turning platform, moving reference: F_0d, τ_0d and w_0d against the hand formulas, with the
    gyroscopic term of eq. (21) large enough that dropping it cannot pass."""
    x, ref = pack(P0, R0_GEN, V0, W0_GEN, PD, VD, AD, RD_GEN, WD_GEN, ALPHAD_GEN)
    wrench, w0d, s = drive(x, ref, 0)
    z = np.zeros(3)
    w0d_hand = hand_w0d(R0_GEN, RD_GEN, WD_GEN, z)
    assert np.abs(w0d_hand).max() < W_LIM - 0.1  # the unclipped branch
    np.testing.assert_allclose(w0d, w0d_hand, atol=1e-12)
    np.testing.assert_allclose(wrench[:3], hand_F(R0_GEN, P0, V0, PD, VD, AD, z), atol=1e-9)
    gyro = np.cross(w0d_hand, M_T @ w0d_hand)
    assert np.linalg.norm(gyro) > 0.15  # N·m, measured 0.294: the term is there to be dropped
    # measured difference 1.8e-10 N·m (the finite difference in hand_tau); the gyroscopic term is 0.29 N·m
    np.testing.assert_allclose(wrench[3:], hand_tau(R0_GEN, W0_GEN, RD_GEN, WD_GEN, ALPHAD_GEN, z), atol=1e-6)
    np.testing.assert_allclose(s[6:], 0.0, atol=0)  # initialization leaves the integrals untouched


def test_integrals_after_known_steps() -> None:
    """k = 30 updates of fixed errors: ∫e_R = 30·dt·e_R and ∫e_p = 30·dt·e_p, then the command uses them (w_0d
    stays unclipped: at 35 updates its y axis would reach the clip and stop integrating)."""
    x, ref = pack(P0, R0_GEN, V0, W0_GEN, PD, VD, AD, RD_GEN, WD_GEN, ALPHAD_GEN)
    k = 30
    wrench, w0d, s = drive(x, ref, k)
    int_R = k * DT * hand_e_R(R0_GEN, RD_GEN)
    int_p = k * DT * (P0 - PD)
    np.testing.assert_allclose(s[6:9], int_R, atol=1e-12)
    np.testing.assert_allclose(s[9:12], int_p, atol=1e-12)
    assert np.linalg.norm(int_R) > 0.05 and np.linalg.norm(int_p) > 0.05  # the integral terms count
    assert np.abs(hand_w0d(R0_GEN, RD_GEN, WD_GEN, int_R)).max() < W_LIM  # nothing clipped: every step integrated
    np.testing.assert_allclose(w0d, hand_w0d(R0_GEN, RD_GEN, WD_GEN, int_R), atol=1e-12)
    np.testing.assert_allclose(wrench[:3], hand_F(R0_GEN, P0, V0, PD, VD, AD, int_p), atol=1e-9)
    np.testing.assert_allclose(wrench[3:], hand_tau(R0_GEN, W0_GEN, RD_GEN, WD_GEN, ALPHAD_GEN, int_R), atol=1e-6)


def test_integrals_are_clamped_per_axis() -> None:
    """A 2 m / 10 m position error held for 10 s (1280 updates): unclamped ∫e_p would reach 20 and 100 m·s;
    clamped it stops at 4.4 m·s on both x and z, and the axis with no error stays at 0. By hand, world
    acceleration: x: −3.75·2 − 1.125·4.4 = −12.45, z: −3.75·(−10) − 1.125·(−4.4) + 9.81 = 52.26; ×6.24 kg =
    (−77.688, 0, 326.1024) N, and R_0ᵀ = Rz(−90°) maps world x to −y of F1: F_0d = (0, 77.688, 326.1024) N.
    The 90° yaw error clips w_0d,z from the first update (−2.4 → −1.5 rad/s), so ∫e_R never grows."""
    z = np.zeros(3)
    p = PD + np.array([2.0, 0.0, -10.0])
    R0 = rot((0.0, 0.0, 90.0))
    x, ref = pack(p, R0, z, z, PD, z, z, np.eye(3), z, z)
    wrench, w0d, s = drive(x, ref, 1280)
    np.testing.assert_allclose(s[9:12], [INT_P_LIM, 0.0, -INT_P_LIM], atol=1e-12)
    np.testing.assert_array_equal(s[6:9], 0.0)
    np.testing.assert_allclose(wrench[:3], [0.0, 77.688, 326.1024], atol=1e-9)
    np.testing.assert_allclose(wrench[:3], hand_F(R0, p, z, PD, z, z, s[9:12]), atol=1e-9)
    np.testing.assert_allclose(w0d, [0.0, 0.0, -W_LIM], atol=1e-12)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_attitude_integral_is_clamped_both_ways_where_w0d_is_not_clipped(sign: float) -> None:
    """A yaw error with sin θ = ±0.02 held 60 s (7680 updates): ∫e_R,z would reach ±1.2 rad·s, clamped at ±1
    (after 50 s); w_0d,z = ∓2.4·0.02 ∓ 1.44·1 = ∓1.488 rad/s, inside the 1.5 clip, so the clamp is what holds it."""
    z = np.zeros(3)
    x, ref = pack(PD, rot((0.0, 0.0, sign * np.degrees(np.arcsin(0.02)))), z, z, PD, z, z, np.eye(3), z, z)
    _, w0d, s = drive(x, ref, 7680)
    np.testing.assert_allclose(s[6:9], [0.0, 0.0, sign * INT_R_LIM], atol=1e-12)
    np.testing.assert_allclose(w0d, [0.0, 0.0, -sign * (2.4 * 0.02 + 1.44)], atol=1e-12)


def test_rate_limit_clips_and_its_derivative_is_zero_on_the_clipped_axis() -> None:
    """Yaw error 60° with w_d = 0: w̃_z = −2.4·sin 60° = −2.08 → w_0d,z = −1.5 rad/s; the clipped axis is held,
    so its ẇ_0d is 0 (the finite difference of the clipped signal agrees) while x and y are not clipped."""
    Rd = np.eye(3)
    R0 = rot((4.0, -3.0, 60.0))
    w0, wd, alphad = np.array([0.3, -0.2, 0.4]), np.array([0.2, 0.1, 0.0]), np.array([0.1, 0.2, 0.0])
    x, ref = pack(P0, R0, V0, w0, PD, VD, AD, Rd, wd, alphad)
    wrench, w0d, _ = drive(x, ref, 0)
    z = np.zeros(3)
    w_hand = hand_w0d(R0, Rd, wd, z)
    assert w_hand[2] == -W_LIM and np.abs(w_hand[:2]).max() < W_LIM - 0.1  # the clipped branch on z only
    np.testing.assert_allclose(w0d, w_hand, atol=1e-12)
    wdot = hand_w0d_dot_fd(R0, w0, Rd, wd, alphad, z)
    assert wdot[2] == 0.0 and np.abs(wdot[:2]).max() > 0.1
    np.testing.assert_allclose(wrench[3:], hand_tau(R0, w0, Rd, wd, alphad, z), atol=1e-6)


def module_w0d_along(ctl: TlcController, R0, w0, Rd, wd, alphad, int_R, s: float) -> np.ndarray:  # noqa: ANN001
    """The controller's own w_0d (``compute`` with dt = 0) at time s on the trajectory of ``hand_w0d_dot_fd``."""
    x, ref = pack(P0, R0 @ expm_so3(s * w0), V0, w0, PD, VD, AD, Rd @ expm_so3(s * wd + 0.5 * s * s * alphad),
                  wd + s * alphad, alphad)  # fmt: skip
    return ctl.compute(x, ref, int_R + s * hand_e_R(R0, Rd), np.zeros(3), 0.0)[1]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_analytic_w0d_dot_matches_a_central_difference_along_a_trajectory(seed: int) -> None:
    """ẇ_0d inside τ_0d (eq. 21) against the central difference of the controller's own w_0d output (compute,
    dt = 0) along the trajectory of ``hand_w0d_dot_fd``; the rest of τ_0d is subtracted by the hand formula."""
    rng = np.random.default_rng(seed)
    ctl = TlcController(ASM)
    for _ in range(5):
        R0 = expm_so3(rng.uniform(-1.0, 1.0, 3))
        Rd = R0 @ expm_so3(rng.uniform(-0.3, 0.3, 3))
        w0, wd, alphad = rng.uniform(-0.8, 0.8, 3), rng.uniform(-0.5, 0.5, 3), rng.uniform(-1, 1, 3)
        int_R, int_p = rng.uniform(-0.1, 0.1, 3), np.zeros(3)
        x, ref = pack(P0, R0, V0, w0, PD, VD, AD, Rd, wd, alphad)
        assert np.abs(hand_w0d(R0, Rd, wd, int_R)).max() < W_LIM  # smooth here

        h = 1e-5
        w_fd = (
            module_w0d_along(ctl, R0, w0, Rd, wd, alphad, int_R, h)
            - module_w0d_along(ctl, R0, w0, Rd, wd, alphad, int_R, -h)
        ) / (2 * h)
        wrench, w0d, _, _ = ctl.compute(x, ref, int_R, int_p, 0.0)
        w_analytic = np.linalg.solve(M_T, wrench[3:] - np.cross(w0d, M_T @ w0d) + OMEGA_2 * M_T @ (w0 - w0d))
        assert np.linalg.norm(w_fd) > 0.2  # rad/s², a derivative worth checking (measured smallest 0.49)
        np.testing.assert_allclose(w_analytic, w_fd, atol=1e-7)  # measured largest difference 1.2e-10


def test_position_gains_follow_the_poles_for_any_damping() -> None:
    """ζ₃ = 0.7 (not 1, where 2ζ₃ and 2/ζ₃ agree): (s + 0.5)(s² + 2·0.7·1.5 s + 2.25) = s³ + 2.6 s² + 3.3 s
    + 1.125, so K_3 = 2.6, K_4 = 3.3. Level, e_p = (0.1, 0, 0) m, ė_p = (0, 0.2, 0) m/s, no integral yet:
    F_0d = 6.24·(−3.3·0.1, −2.6·0.2, 9.81) = (−2.0592, −3.2448, 61.2144) N."""
    asm = load_assembly({"base": "prototype", "tlc": {"zeta_pos": 0.7}})
    np.testing.assert_allclose(np.poly(np.roots([1.0, 2 * 0.7 * 1.5, 2.25]).tolist() + [-0.5]), [1, 2.6, 3.3, 1.125])
    z = np.zeros(3)
    x, ref = pack(PD + [0.1, 0.0, 0.0], np.eye(3), [0.0, 0.2, 0.0], z, PD, z, z, np.eye(3), z, z)
    wrench, _, _, _ = TlcController(asm).compute(x, ref, z, z, 0.0)
    np.testing.assert_allclose(wrench, [-2.0592, -3.2448, 61.2144, 0.0, 0.0, 0.0], atol=1e-12)


def test_wrench_is_held_and_rate_command_is_direct() -> None:
    """The wrench is the discrete state, held between updates (no direct feedthrough from either input), while
    angular_velocity_command is computed from the current inputs (feedthrough)."""
    ctl = TlcController(ASM)
    wrench, w0d = ctl.GetOutputPort("wrench_command"), ctl.GetOutputPort("angular_velocity_command")
    for name in ("payload_state", "reference"):
        u = ctl.GetInputPort(name).get_index()
        assert not ctl.HasDirectFeedthrough(u, wrench.get_index())
        assert ctl.HasDirectFeedthrough(u, w0d.get_index())


def test_step_times_are_durations_of_each_update() -> None:
    """One wall-time duration (s) per periodic update, kept in the Context and logged by Drake's log sink:
    positive and far below a clock reading (measured 0.05-0.08 ms each; the 50 ms ceiling leaves room for
    a loaded machine). Drake publishes at t_k before the update due at t_k, so the sample at t_k holds the
    update of t_k − dt: 10 updates, 10 samples at dt ... 10 dt, plus the one at 0 (no update yet)."""
    x, ref = pack(P0, R0_GEN, V0, W0_GEN, PD, VD, AD, RD_GEN, WD_GEN, ALPHAD_GEN)
    b = DiagramBuilder()
    ctl = b.AddSystem(TlcController(ASM))
    sink = LogVectorOutput(ctl.GetOutputPort("controller_statistics"), b, DT)
    b.ExportInput(ctl.GetInputPort("payload_state"), "x")
    b.ExportInput(ctl.GetInputPort("reference"), "ref")
    diagram = b.Build()
    sim = Simulator(diagram)
    diagram.get_input_port(0).FixValue(sim.get_mutable_context(), x)
    diagram.get_input_port(1).FixValue(sim.get_mutable_context(), ref)
    sim.AdvanceTo(10 * DT)
    stats = statistics_from_samples(sink.FindLog(sim.get_context()).data().T)
    assert stats.steps == 10 and len(stats.step_times) == 10
    assert all(0.0 < s < 0.05 for s in stats.step_times)
    assert stats.fallbacks == 0 and set(stats.statuses) == {"none"}
