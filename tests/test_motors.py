"""PX4's control allocation (ava_drake.mixer) against PX4's own hand-derived cases and the prototype's quad-X by hand,
the thrust curve, and the motors (MotorDynamics): rotor-speed lag, thrust and torque, failure, the one-tick delay."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Multiplexer

from ava_drake.mixer import (
    allocate,
    allocation_scale,
    effectiveness,
    quad_x_geometry,
    thrust_curve,
    thrust_curve_inverse,
)
from ava_drake.params import load_assembly
from ava_drake.systems import MotorDynamics, Px4AttitudeController

ASM = load_assembly("prototype")
QX = ASM.subs[0].motors
LO = QX.lower  # idle: 0.25 N of 10 N
S2 = math.sqrt(2.0)
D = 0.225 / S2  # m, each rotor's distance from the x and y axes (arm at 45°)
DT = ASM.px4.rate_period


def _components(mix: np.ndarray, act) -> np.ndarray:
    """(roll, pitch, yaw, thrust_z) of PX4's control setpoint (FRD) that the actuators ``act`` realise:
    the 4 × 4 system of the mix's roll, pitch, yaw and thrust-z columns."""
    return np.linalg.solve(mix[:, [0, 1, 2, 5]], np.asarray(act, dtype=float))


# --------------------------------------------------------------------------- PX4's own test cases
# ControlAllocationSequentialDesaturationTest.cpp (PX4-Autopilot, src/modules/control_allocator/ControlAllocation):
# rotors at (±1, ±1) m FRD in PX4's order, axis −z, thrust_coef 1, moment_ratio +0.05 (rotors 0, 1) and −0.05,
# no normalisation (mix = pinv(effectiveness), entries < 1e-3 zeroed), actuators in [0, 1], airmode disabled.
# The expected values are the file's own hand derivations (its constants, evaluated).
PX4_POS = np.array([[1.0, 1.0, 0.0], [-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [-1.0, 1.0, 0.0]])
PX4_KM = np.array([0.05, 0.05, -0.05, -0.05])
MARGIN = 0.15  # ControlAllocationSequentialDesaturation::MINIMUM_YAW_MARGIN

PX4_CASES = {
    # AirmodeDisabledOnlyYaw: yaw only at zero thrust allocates nothing
    "only-yaw": ([0, 0, 1, 0, 0, 0], [0.0, 0.0, 0.0, 0.0]),
    # AirmodeDisabledThrustZ: −0.75 total, each motor 0.75/4
    "thrust-z": ([0, 0, 0, 0, 0, -0.75], [0.75 / 4] * 4),
    # AirmodeDisabledThrustAndYaw: yaw 0.02 unsaturated, ±0.02 · 5 per motor
    "thrust-yaw": ([0, 0, 0.02, 0, 0, -0.75], [0.75 / 4 + 0.1, 0.75 / 4 + 0.1, 0.75 / 4 - 0.1, 0.75 / 4 - 0.1]),
    # AirmodeDisabledThrustAndSaturatedYaw: yaw 0.25, two motors carry the thrust
    "thrust-saturated-yaw": ([0, 0, 0.25, 0, 0, -0.75], [0.75 / 2, 0.75 / 2, 0.0, 0.0]),
    # AirmodeDisabledThrustAndPitch: pitch 0.1 unsaturated, ±0.1/4 per motor
    "thrust-pitch": (
        [0, 0.1, 0, 0, 0, -0.75],
        [0.75 / 4 + 0.025, 0.75 / 4 - 0.025, 0.75 / 4 + 0.025, 0.75 / 4 - 0.025],
    ),
    # AirmodeDisabledReducedThrustAndYaw: 0.8 per motor, yaw 1: yaw diff 1 + margin − 0.8, then thrust − margin
    "reduced-thrust-yaw": (
        [0, 0, 1, 0, 0, -3.2],
        [0.8 + (1 + MARGIN - 0.8) - MARGIN] * 2 + [0.8 - (1 + MARGIN - 0.8) - MARGIN] * 2,  # (1, 1, 0.3, 0.3)
    ),
    # AirmodeDisabledReducedThrustAndPitch: 0.75 per motor, pitch 2: overage 0.75 + 0.5 − 1 removed from all
    "reduced-thrust-pitch": (
        [0, 2, 0, 0, 0, -3.0],
        [0.75 + 0.5 - 0.25, 0.75 - 0.5 - 0.25, 0.75 + 0.5 - 0.25, 0.75 - 0.5 - 0.25],  # (1, 0, 1, 0)
    ),
}


def _px4_test_mix() -> np.ndarray:
    mix = np.linalg.pinv(effectiveness(PX4_POS, PX4_KM))
    mix[np.abs(mix) < 1e-3] = 0.0
    return mix


def test_effectiveness_of_px4s_test_quad_by_hand():
    """computeEffectivenessMatrix: moment p × (0, 0, −1) − km (0, 0, −1) = (−p_y, p_x, km), force (0, 0, −1)."""
    B = effectiveness(PX4_POS, PX4_KM)
    want = np.zeros((6, 4))
    want[0] = [-1, 1, 1, -1]
    want[1] = [1, -1, 1, -1]
    want[2] = [0.05, 0.05, -0.05, -0.05]
    want[5] = [-1, -1, -1, -1]
    np.testing.assert_allclose(B, want, atol=1e-15)
    mix = _px4_test_mix()  # roll ±0.25, pitch ±0.25, yaw ±5, thrust −0.25
    np.testing.assert_allclose(mix[:, 2], [5, 5, -5, -5], rtol=1e-12)
    np.testing.assert_allclose(mix[:, 5], [-0.25] * 4, rtol=1e-12)


@pytest.mark.parametrize("case", list(PX4_CASES))
def test_mixer_matches_px4s_hand_computed_cases(case: str):
    control, want = PX4_CASES[case]
    got, _ = allocate(_px4_test_mix(), control, [0.0] * 4, [1.0] * 4, airmode=0)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


# --------------------------------------------------------------------------- the prototype's normalised quad-X
def test_quad_x_geometry_and_normalisation():
    """PX4's rotor order FRD: 0 front right and 1 rear left counter-clockwise (km > 0), 2 front left and 3 rear
    right clockwise; the normalised mix: roll ±1/√2, pitch ±1/√2, yaw ±1, thrust −1 (full collective = every
    motor at full thrust); the unit torques 2 · 10 N · 0.225 m = 4.5 N·m (roll, pitch) and 4 · 10 N · 0.016 m
    = 0.64 N·m (yaw)."""
    pos, km = quad_x_geometry(0.225, 0.016)
    np.testing.assert_allclose(pos, [[D, D, 0], [-D, -D, 0], [D, -D, 0], [-D, D, 0]], atol=1e-15)
    np.testing.assert_allclose(km, [0.016, 0.016, -0.016, -0.016], atol=0)
    assert (QX.motor_thrust_max, QX.motor_thrust_min, LO) == (10.0, 0.25, 0.025)
    mix = QX.mix
    np.testing.assert_allclose(mix[:, 0], np.array([-1, 1, 1, -1]) / S2, rtol=1e-12)
    np.testing.assert_allclose(mix[:, 1], np.array([1, -1, 1, -1]) / S2, rtol=1e-12)
    np.testing.assert_allclose(mix[:, 2], [1, 1, -1, -1], rtol=1e-12)
    np.testing.assert_allclose(mix[:, 5], [-1, -1, -1, -1], rtol=1e-12)
    np.testing.assert_allclose(mix[:, 3:5], 0.0, atol=0)
    # updateControlAllocationMatrixScale: roll/pitch sqrt(|pinv col|² / (4/2)) = 1/(2√2 d), yaw the column's
    # largest entry 1/(4 km), thrust the mean row norm 1/4
    np.testing.assert_allclose(
        allocation_scale(QX.B), [1 / (2 * S2 * D), 1 / (2 * S2 * D), 1 / 0.064, 0.25, 0.25, 0.25], rtol=1e-12
    )
    np.testing.assert_allclose(QX.unit_torque(), [4.5, 4.5, 0.64], rtol=1e-12)
    np.testing.assert_allclose(ASM.subs[0].torque_scale, [4.5, 4.5, 0.64], rtol=1e-12)


@pytest.mark.parametrize("thrust", [1.0, 10.0, 20.0, 30.0, 40.0])
def test_hover_gives_every_motor_a_quarter(thrust: float):
    """A collective T N (control −T / 40 N) and no torque: each motor T / (4 · 10 N)."""
    got, _ = allocate(QX.mix, [0, 0, 0, 0, 0, -thrust / 40.0], [LO] * 4, [1.0] * 4)
    np.testing.assert_allclose(got, thrust / (4 * QX.motor_thrust_max), rtol=1e-12)


def test_roll_at_high_collective_reduces_the_thrust():
    """Airmode off, collective 0.9 (36 N).
    Roll 0.5: the motors would be 0.9 ∓ 0.5/√2 = (0.546, 1.254, 1.254, 0.546); the thrust is reduced by 0.254 so the
    left motors sit at 1: (1 − √2 · 0.5, 1, 1, 1 − √2 · 0.5) = (0.293, 1, 1, 0.293), roll kept, thrust 1 − 0.5/√2 =
    0.646.
    Full roll 1: ±0.707 does not fit in [0.025, 1] at any collective; the thrust is reduced (left motors at 1),
    then half the remaining gain (the "take the middle") raises it by 0.2196, and the roll is reduced to fit:
    (0.025, 1, 1, 0.025), roll (1 − 0.025)/√2 = 0.6894, thrust (1 + 0.025)/2 = 0.5125: full roll torque exists
    only near half collective (DESIGN.md §5). A roll to the right raises the left motors (1 rear left, 2 front
    left)."""
    got, _ = allocate(QX.mix, [0.5, 0, 0, 0, 0, -0.9], [LO] * 4, [1.0] * 4)
    np.testing.assert_allclose(got, [1 - S2 * 0.5, 1, 1, 1 - S2 * 0.5], atol=1e-12)
    np.testing.assert_allclose(_components(QX.mix, got), [0.5, 0, 0, -(1 - 0.5 / S2)], atol=1e-12)
    got, _ = allocate(QX.mix, [1.0, 0, 0, 0, 0, -0.9], [LO] * 4, [1.0] * 4)
    np.testing.assert_allclose(got, [LO, 1, 1, LO], atol=1e-12)
    np.testing.assert_allclose(_components(QX.mix, got), [(1 - LO) / S2, 0, 0, -(1 + LO) / 2], atol=1e-12)


def test_yaw_saturation_reduces_yaw_and_keeps_roll_pitch():
    """Collective 0.5, roll 0.2, pitch 0.1 (FRD), yaw 1. Roll and pitch mix unsaturated:
    a = 0.5 + (−r + p, r − p, r + p, −r − p)/√2 = (0.429, 0.571, 0.712, 0.288); yaw ±1 would push rotors 2, 3
    (clockwise) below idle, so yaw is reduced (mixYaw, upper limits raised by 15 % of the range to 1.146) until the
    lowest of them, rotor 3, reaches idle: yaw 0.5 − 0.3/√2 − 0.025 = 0.2629. Roll, pitch and thrust stay."""
    r, p = 0.2, 0.1
    got, _ = allocate(QX.mix, [r, p, 1.0, 0, 0, -0.5], [LO] * 4, [1.0] * 4)
    yaw = 0.5 - (r + p) / S2 - LO
    assert yaw == pytest.approx(0.26287, abs=1e-5)
    want = 0.5 + np.array([-r + p, r - p, r + p, -r - p]) / S2 + np.array([1, 1, -1, -1]) * yaw
    np.testing.assert_allclose(got, want, atol=1e-12)  # (0.692, 0.834, 0.449, 0.025)
    np.testing.assert_allclose(_components(QX.mix, got), [r, p, yaw, -0.5], atol=1e-12)
    assert max(got) < 1.0  # the final thrust-only pass had nothing to do


def test_airmode_makes_room_at_low_thrust():
    """Collective 0.1 (4 N), roll 0.5, yaw 0.1: the lowest motor would go to 0.1 − 0.354 − 0.1 < idle.
    - airmode 0 (disabled): the thrust may not rise; roll is cut to (0.1 − 0.025) √2 = 0.1061 and yaw to 0:
      (0.025, 0.175, 0.175, 0.025).
    - airmode 1 (roll/pitch): the thrust rises to keep the roll: 0.025 + 0.5/√2 = 0.3786; yaw, mixed afterwards, is
      cut to 0: (0.025, 0.732, 0.732, 0.025).
    - airmode 2 (roll/pitch/yaw): the thrust rises to keep both: 0.025 + 0.5/√2 + 0.1 = 0.4786:
      (0.225, 0.932, 0.732, 0.025)."""
    control = [0.5, 0, 0.1, 0, 0, -0.1]
    want = {
        0: ([LO, 0.175, 0.175, LO], [(0.1 - LO) * S2, 0, 0, -0.1]),
        1: ([LO, LO + S2 * 0.5, LO + S2 * 0.5, LO], [0.5, 0, 0, -(LO + 0.5 / S2)]),
        2: ([LO + 0.2, LO + S2 * 0.5 + 0.2, LO + S2 * 0.5, LO], [0.5, 0, 0.1, -(LO + 0.5 / S2 + 0.1)]),
    }
    for mode, (act, comp) in want.items():
        got, _ = allocate(QX.mix, control, [LO] * 4, [1.0] * 4, airmode=mode)
        np.testing.assert_allclose(got, act, atol=1e-12, err_msg=f"airmode {mode}")
        np.testing.assert_allclose(_components(QX.mix, got), comp, atol=1e-12, err_msg=f"airmode {mode}")
    # where nothing saturates the three agree: collective 0.5, roll 0.2, yaw 0.1
    ref, _ = allocate(QX.mix, [0.2, 0, 0.1, 0, 0, -0.5], [LO] * 4, [1.0] * 4, airmode=0)
    for mode in (1, 2):
        np.testing.assert_allclose(allocate(QX.mix, [0.2, 0, 0.1, 0, 0, -0.5], [LO] * 4, [1.0] * 4, mode)[0], ref)


def test_pitch_is_cut_at_low_thrust_after_roll():
    """Airmode off, collective 0.1. Pitch 0.5 alone is cut like roll: rotors 0, 2 (front) up,
    (0.175, 0.025, 0.175, 0.025), pitch (0.1 − 0.025) √2 = 0.1061. Roll 0.3 with pitch 0.3 at collective 0.3:
    rotor 3 would be at 0.3 − 0.6/√2 = −0.124; roll is desaturated first (PX4's order), to
    0.3 − (0.025 + 0.124) √2 = 0.0889, and pitch then fits: (0.449, 0.151, 0.575, 0.025)."""
    got, _ = allocate(QX.mix, [0, 0.5, 0, 0, 0, -0.1], [LO] * 4, [1.0] * 4)
    np.testing.assert_allclose(got, [0.175, LO, 0.175, LO], atol=1e-12)
    np.testing.assert_allclose(_components(QX.mix, got), [0, (0.1 - LO) * S2, 0, -0.1], atol=1e-12)
    got, _ = allocate(QX.mix, [0.3, 0.3, 0, 0, 0, -0.3], [LO] * 4, [1.0] * 4)
    roll = 0.3 - (LO - (0.3 - 0.6 / S2)) * S2
    assert roll == pytest.approx(0.08891, abs=1e-5)
    np.testing.assert_allclose(_components(QX.mix, got), [roll, 0.3, 0, -0.3], atol=1e-12)
    np.testing.assert_allclose(got, 0.3 + np.array([-roll + 0.3, roll - 0.3, roll + 0.3, -roll - 0.3]) / S2, atol=1e-12)


def test_airmode_2_centres_the_thrust_then_reduces_yaw():
    """Collective 0.5, roll 0.2, yaw 1. Airmode 2 mixes all: (1.359, 1.641, −0.359, −0.641), symmetric about 0.5
    by ±1.141; its thrust desaturation (both ways, then half the remaining gain) centres the collective at
    (0.025 + 1)/2 = 0.5125, then yaw is reduced until rotor 1 is at full thrust: yaw = 1 − 0.5125 − 0.2/√2 = 0.3461,
    roll kept: (0.717, 1, 0.308, 0.025). Airmode 0 and 1 mix yaw last against the 15 % headroom and keep the
    collective: yaw 0.5 − 0.2/√2 − 0.025 = 0.3336 (rotor 3 at idle), (0.692, 0.975, 0.308, 0.025)."""
    r, t2 = 0.2, (LO + 1.0) / 2
    y2 = 1.0 - t2 - r / S2
    got, _ = allocate(QX.mix, [r, 0, 1.0, 0, 0, -0.5], [LO] * 4, [1.0] * 4, airmode=2)
    np.testing.assert_allclose(got, [t2 - r / S2 + y2, 1.0, t2 + r / S2 - y2, LO], atol=1e-12)
    np.testing.assert_allclose(_components(QX.mix, got), [r, 0, y2, -t2], atol=1e-12)
    y0 = 0.5 - r / S2 - LO
    for mode in (0, 1):
        got, _ = allocate(QX.mix, [r, 0, 1.0, 0, 0, -0.5], [LO] * 4, [1.0] * 4, airmode=mode)
        np.testing.assert_allclose(_components(QX.mix, got), [r, 0, y0, -0.5], atol=1e-12, err_msg=f"airmode {mode}")


# --------------------------------------------------------------------------- the thrust curve
def test_thrust_curve_by_hand():
    """rel = f x² + (1 − f) x; PX4's inverse x = −(1 − f)/(2f) + sqrt((1 − f)²/(4f²) + rel/f): at f = 0.3,
    rel 0.5 -> (√109 − 7)/6 = 0.573385; x = 0.5 -> 0.425; f = 1: x = √rel; f = 0: the identity."""
    assert thrust_curve(0.5, 0.3) == pytest.approx(0.425, abs=1e-15)
    assert thrust_curve(1.0, 0.3) == pytest.approx(1.0, abs=1e-15) and thrust_curve(0.0, 0.3) == 0.0
    assert thrust_curve_inverse(0.5, 0.3) == pytest.approx((math.sqrt(109.0) - 7.0) / 6.0, abs=1e-15)
    assert thrust_curve_inverse(0.425, 0.3) == pytest.approx(0.5, abs=1e-15)
    assert thrust_curve_inverse(1.0, 0.3) == pytest.approx(1.0, abs=1e-15)
    assert thrust_curve_inverse(0.0, 0.3) == pytest.approx(0.0, abs=1e-15)
    assert thrust_curve_inverse(0.36, 1.0) == pytest.approx(0.6, abs=1e-15)
    rel = np.linspace(0.0, 1.0, 11)
    np.testing.assert_array_equal(thrust_curve_inverse(rel, 0.0), rel)
    np.testing.assert_array_equal(thrust_curve(rel, 0.0), rel)


@pytest.mark.parametrize("f", [0.05, 0.3, 0.7, 1.0])
def test_thrust_curve_round_trip(f: float):
    x = np.linspace(0.0, 1.0, 101)
    np.testing.assert_allclose(thrust_curve_inverse(thrust_curve(x, f), f), x, atol=1e-12)
    np.testing.assert_allclose(thrust_curve(thrust_curve_inverse(x, f), f), x, atol=1e-12)
    assert np.all(np.diff(thrust_curve_inverse(x, f)) > 0)


# --------------------------------------------------------------------------- MotorDynamics
def _motors(asm=ASM, thrust=(20.0, 20.0, 20.0), fail_times=None):
    m = MotorDynamics(asm, np.asarray(thrust, dtype=float), fail_times)
    return m, m.CreateDefaultContext()


def _step(m, ctx, cmd) -> dict[str, np.ndarray]:
    """One tick with the command held over it (the update reads the command at its time, then the time moves)."""
    m.GetInputPort("motor_command").FixValue(ctx, np.asarray(cmd, dtype=float))
    xd = m.EvalUniquePeriodicDiscreteUpdate(ctx)
    ctx.SetDiscreteState(xd)
    ctx.SetTime(ctx.get_time() + DT)
    return dict(
        zip(
            ("speed", "thrust", "torque", "motor"), (xd.get_vector(k).get_value().copy() for k in range(4)), strict=True
        )
    )


def _crossing_time(frac: np.ndarray, level: float) -> float:
    """s: when the sampled fraction (one sample per tick from 0) first reaches ``level``, linearly interpolated."""
    k = int(np.argmax(frac >= level))
    return (k - 1 + (level - frac[k - 1]) / (frac[k] - frac[k - 1])) * DT


HOVER_CMD = float(thrust_curve_inverse(0.5, 0.3))  # 20 N of 40: 0.573385


def test_rotor_speed_step_up_at_the_up_time_constant():
    """Hover (speed √0.5 of full) to a full command: the speed covers 1 − exp(−N dt / 12.5 ms) of the step after N
    ticks (the exact discretisation), 63.2 % at 12.5 ms (measured 12.54 ms by interpolating the ticks); each motor's
    thrust 10 N · speed²; the other sub-aircraft hold hover."""
    m, ctx = _motors()
    s0 = math.sqrt(0.5)
    cmd = np.r_[np.ones(4), np.full(8, HOVER_CMD)]
    out = [_step(m, ctx, cmd) for _ in range(30)]
    s = np.array([o["speed"][0:4] for o in out])
    frac = np.r_[0.0, (s[:, 0] - s0) / (1 - s0)]
    np.testing.assert_allclose(frac[1:], 1 - np.exp(-np.arange(1, 31) * DT / 0.0125), rtol=1e-12)
    np.testing.assert_allclose(s, s[:, [0]] * np.ones(4), atol=0)  # all four alike
    assert _crossing_time(frac, 1 - math.exp(-1)) == pytest.approx(0.0125, rel=0.02)
    for o in out:
        np.testing.assert_allclose(o["motor"][0:4], 10.0 * o["speed"][0:4] ** 2, rtol=1e-14)
        assert o["thrust"][0] == pytest.approx(o["motor"][0:4].sum(), rel=1e-14)
        np.testing.assert_allclose(o["thrust"][1:], 20.0, rtol=1e-12)
    np.testing.assert_allclose(out[-1]["torque"], 0.0, atol=1e-12)


def test_rotor_speed_step_down_at_the_down_time_constant():
    """Full (40 N) to the hover command: the speed falls by 1 − exp(−N dt / 25 ms) of the step, 63.2 % at 25 ms
    (twice the up constant: at 12.5 ms only 39.3 % is covered)."""
    m, ctx = _motors(thrust=(40.0, 40.0, 40.0))
    sh = math.sqrt(0.5)
    s = np.array([_step(m, ctx, np.full(12, HOVER_CMD))["speed"] for _ in range(40)])
    frac = np.r_[0.0, (1 - s[:, 0]) / (1 - sh)]
    np.testing.assert_allclose(frac[1:], 1 - np.exp(-np.arange(1, 41) * DT / 0.025), rtol=1e-12)
    assert _crossing_time(frac, 1 - math.exp(-1)) == pytest.approx(0.025, rel=0.02)
    assert _crossing_time(frac, 1 - math.exp(-0.5)) == pytest.approx(0.0125, rel=0.02)
    np.testing.assert_allclose(s, s[:, [0]] * np.ones(12), atol=0)


def test_motor_thrust_follows_the_motors_own_curve():
    """A held command x gives speed² = f x² + (1 − f) x with the motor's true curve f (motor_thrust_curve), thrust
    10 N · speed²: x = 0.5 gives 4.25 N at f = 0.3 (the prototype) and 3.5 N at f = 0.6 (sub-aircraft 2 here),
    whatever PX4's THR_MDL_FAC assumes. Started at those thrusts, the speeds do not move."""
    subs = (ASM.subs[0], replace(ASM.subs[1], motor_thrust_curve=0.6), ASM.subs[2])
    m, ctx = _motors(replace(ASM, subs=subs), thrust=(17.0, 14.0, 17.0))
    for _ in range(3):
        o = _step(m, ctx, np.full(12, 0.5))
    np.testing.assert_allclose(o["motor"], np.repeat([4.25, 3.5, 4.25], 4), rtol=1e-12)
    np.testing.assert_allclose(o["thrust"], [17.0, 14.0, 17.0], rtol=1e-12)
    np.testing.assert_allclose(o["speed"], np.sqrt(np.repeat([0.425, 0.35, 0.425], 4)), rtol=1e-12)
    # commands are clipped to [0, 1] and a non-finite one is 0: they ask the speeds of 1 and of 0
    m, ctx = _motors()
    o = _step(m, ctx, np.r_[1.7, -0.3, float("nan"), HOVER_CMD, np.full(8, HOVER_CMD)])
    a_up, a_down = 1 - math.exp(-DT / 0.0125), 1 - math.exp(-DT / 0.025)
    s0 = math.sqrt(0.5)
    np.testing.assert_allclose(
        o["speed"][0:4], [s0 + a_up * (1 - s0), s0 - a_down * s0, s0 - a_down * s0, s0], rtol=1e-12
    )


def test_torque_of_the_four_motor_thrusts_by_hand():
    """Motor thrusts (2, 5, 7, 3) N on sub-aircraft 0 and (6, 1, 4, 8) N on 1 (rotors FR, RL, FL, RR; FLU positions
    (d, −d), (−d, d), (d, d), (−d, −d), d = 0.159099 m). Torque FLU, N·m, of upward forces f_i at (x_i, y_i):
    roll Σ y_i f_i = d (−f0 + f1 + f2 − f3), pitch −Σ x_i f_i = −d (f0 − f1 + f2 − f3), yaw from the rotors' drag
    −0.016 (f0 + f1 − f2 − f3) (counter-clockwise rotors 0 and 1 turn the body clockwise, negative about +z up).
      sub 0: (7d, −d, 0.048) = (1.11369, −0.15910, 0.048) N·m, 17 N;  sub 1: (−9d, −d, 0.08), 19 N.
    A roll to the right (positive) comes from the left motors (1, 2) pushing harder."""
    f = np.array([2.0, 5.0, 7.0, 3.0, 6.0, 1.0, 4.0, 8.0, 5.0, 5.0, 5.0, 5.0])
    m, ctx = _motors()
    ctx.get_mutable_discrete_state(0).SetFromVector(np.sqrt(f / 10.0))
    o = _step(m, ctx, thrust_curve_inverse(f / 10.0, 0.3))  # the commands that hold these speeds
    np.testing.assert_allclose(o["motor"], f, rtol=1e-12)
    np.testing.assert_allclose(o["thrust"], [17.0, 19.0, 20.0], rtol=1e-12)
    want = np.array([7 * D, -D, -0.016 * (2 + 5 - 7 - 3), -9 * D, -D, -0.016 * (6 + 1 - 4 - 8), 0.0, 0.0, 0.0])
    np.testing.assert_allclose(o["torque"], want, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(o["torque"][0:3], [1.11369, -0.15910, 0.048], atol=1e-5)
    thrust, torque = QX.wrench_FLU(f[0:4])
    assert thrust == pytest.approx(17.0, rel=1e-14)
    np.testing.assert_allclose(torque, want[0:3], rtol=1e-12)


def test_a_failure_cuts_the_motors():
    """Sub-aircraft 1 fails at 2 dt: from that tick its rotors spin down from √0.5 with the down constant,
    speed √0.5 · exp(−j dt / 25 ms) after j ticks (36.8 % at 25 ms), thrust 40 N · speed²; the others hold hover."""
    m, ctx = _motors(fail_times=[None, 2 * DT, None])
    s0 = math.sqrt(0.5)
    out = [_step(m, ctx, np.full(12, HOVER_CMD)) for _ in range(42)]
    s = np.array([o["speed"][4:8] for o in out])
    np.testing.assert_allclose(s[0:2], s0, rtol=1e-12)  # t = 0, dt: before the failure
    j = np.arange(1, 41)
    np.testing.assert_allclose(s[2:, 0], s0 * np.exp(-j * DT / 0.025), rtol=1e-12)
    frac = np.r_[0.0, 1 - s[2:, 0] / s0]
    assert _crossing_time(frac, 1 - math.exp(-1)) == pytest.approx(0.025, rel=0.02)
    np.testing.assert_allclose(out[-1]["thrust"], [20.0, 40.0 * s[-1, 0] ** 2, 20.0], rtol=1e-12)
    assert out[-1]["thrust"][1] < 0.1  # 0.0776 N after 40 ticks (78 ms)
    np.testing.assert_allclose(out[-1]["torque"], 0.0, atol=1e-12)


def test_a_command_at_px4_tick_k_first_moves_the_motors_at_tick_k_plus_1():
    """PX4 (sub-aircraft 0) and the motors in one diagram, both updated on the same 1/512 s ticks from hover at
    20 N. At tick k = 4 (an attitude tick) the setpoint becomes a roll right of 0.1 rad at 24 N: after tick 4 the
    PX4 commands have changed (left motors above the right), the motors' thrusts and torque have not; after tick 5
    each motor's speed is √0.5 + a (√curve(x_k) − √0.5), a = 1 − exp(−dt/τ_up or τ_down), from the tick-4 commands
    x_k, and the roll torque d (−f0 + f1 + f2 − f3) is positive."""
    b = DiagramBuilder()
    ctl = b.AddSystem(Px4AttitudeController(ASM, 0, 20.0))
    motors = b.AddSystem(MotorDynamics(ASM, np.full(3, 20.0)))
    mux = b.AddSystem(Multiplexer([4, 8]))
    hover = b.AddSystem(ConstantVectorSource(np.full(8, HOVER_CMD)))
    level = b.AddSystem(ConstantVectorSource(np.array([1.0, 0, 0, 0, 0, 0, 0])))
    b.Connect(level.get_output_port(), ctl.GetInputPort("sub_state"))
    b.Connect(ctl.GetOutputPort("motor_command"), mux.get_input_port(0))
    b.Connect(hover.get_output_port(), mux.get_input_port(1))
    b.Connect(mux.get_output_port(0), motors.GetInputPort("motor_command"))
    q_port = b.ExportInput(ctl.GetInputPort("attitude_setpoint"))
    t_port = b.ExportInput(ctl.GetInputPort("thrust_setpoint"))
    d = b.Build()
    ctx = d.CreateDefaultContext()
    c_ctl, c_mot = ctl.GetMyContextFromRoot(ctx), motors.GetMyContextFromRoot(ctx)
    d.get_input_port(q_port).FixValue(ctx, [1.0, 0.0, 0.0, 0.0])
    d.get_input_port(t_port).FixValue(ctx, [20.0])

    def tick():
        ctx.SetDiscreteState(d.EvalUniquePeriodicDiscreteUpdate(ctx))
        ctx.SetTime(ctx.get_time() + DT)
        cmd = ctl.GetOutputPort("motor_command").Eval(c_ctl).copy()
        return (
            cmd,
            motors.GetOutputPort("motor_thrust").Eval(c_mot)[0:4].copy(),
            motors.GetOutputPort("torque").Eval(c_mot)[0:3].copy(),
        )

    for _ in range(4):  # ticks 0-3: hover
        cmd, f, tau = tick()
    np.testing.assert_allclose(cmd, HOVER_CMD, rtol=1e-12)
    np.testing.assert_allclose(f, 5.0, rtol=1e-12)
    d.get_input_port(q_port).FixValue(ctx, RotationMatrix(RollPitchYaw([0.1, 0.0, 0.0])).ToQuaternion().wxyz())
    d.get_input_port(t_port).FixValue(ctx, [24.0])
    cmd4, f4, tau4 = tick()  # tick 4
    assert cmd4[1] == pytest.approx(cmd4[2], rel=1e-12) and cmd4[0] == pytest.approx(cmd4[3], rel=1e-12)
    assert cmd4[1] - cmd4[0] > 0.1  # roll 0.15 · 6.5 · 2 sin 0.05 = 0.0974 normalised: ±0.069 of full thrust
    np.testing.assert_allclose(f4, 5.0, rtol=1e-12)  # not yet
    np.testing.assert_allclose(tau4, 0.0, atol=1e-12)
    _, f5, tau5 = tick()  # tick 5
    s0 = math.sqrt(0.5)
    target = np.sqrt(thrust_curve(cmd4, 0.3))
    a = np.where(target > s0, 1 - math.exp(-DT / 0.0125), 1 - math.exp(-DT / 0.025))
    np.testing.assert_allclose(f5, 10.0 * (s0 + a * (target - s0)) ** 2, rtol=1e-12)
    assert f5[1] == pytest.approx(f5[2], rel=1e-12) and f5[0] == pytest.approx(f5[3], rel=1e-12)
    assert f5[1] - f5[0] > 0.05  # N: the left motors push harder (all above 5 N: the collective rose to 24 N)
    roll, yaw = D * (-f5[0] + f5[1] + f5[2] - f5[3]), -0.016 * (f5[0] + f5[1] - f5[2] - f5[3])
    np.testing.assert_allclose(tau5, [roll, 0.0, yaw], rtol=1e-12, atol=1e-12)
    assert tau5[0] > 0.05  # N·m: 0.0588 after one tick of the rotor lag (0.44 N·m asked, 0.0974 · 4.5)
