"""Tests of the run metrics, ``summarize_run()`` and ``settling_time()`` (ava_drake.metrics), on which the
Figure 5 claims rest, on synthetic logs whose answers are derived by hand in each test.

Rotations of a known angle are built with pydrake's AngleAxis (not the project's rotations module).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.common.eigen_geometry import AngleAxis

from ava_drake.metrics import settling_time, summarize_run
from ava_drake.params import load_assembly
from ava_drake.scenarios import Failure

ASM = load_assembly("prototype")  # 3 sub-aircraft, node ids 1, 2, 3; cone 55 deg; thrust 1 .. 40 N
CONE = math.radians(55.0)


def rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` (rad) about ``axis`` (any length), from pydrake."""
    return AngleAxis(angle, np.asarray(axis, dtype=float) / np.linalg.norm(axis)).rotation()


def make_log(
    t: np.ndarray,
    pos_err: np.ndarray,
    att_err_rad: np.ndarray,
    n: int = 3,
    tilt: np.ndarray | None = None,
    thrust: np.ndarray | None = None,
    thrust_command: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """A log whose position error norm is ``pos_err`` [K] and whose attitude error angle is ``att_err_rad`` [K].

    The reference moves and turns (a helix, yawing); the actual position is the reference plus ``pos_err``
    along a unit direction that changes with time, and the actual attitude is the reference rotated by
    ``att_err_rad`` about a body axis that changes with time: R0 = R0_ref Rot(a_k, theta_k), so the angle of
    R0_ref^T R0 is theta_k by construction.
    """
    K = len(t)
    p0_ref = np.stack([np.cos(t), np.sin(t), 1.0 + 0.2 * t], axis=1)
    d = np.stack([np.cos(3 * t), np.sin(3 * t) * 0.6, np.sin(3 * t) * 0.8], axis=1)  # unit vectors
    p0 = p0_ref + pos_err[:, None] * d
    R0_ref = np.array([rot([0.1, 0.2, 1.0], 0.7 * tk) for tk in t])
    axes = np.stack([np.ones(K), np.sin(t), np.cos(2 * t)], axis=1)
    R0 = np.array([R0_ref[k] @ rot(axes[k], att_err_rad[k]) for k in range(K)])
    return {
        "t": t,
        "p0": p0,
        "p0_ref": p0_ref,
        "R0": R0,
        "R0_ref": R0_ref,
        "tilt": np.full((K, n), math.radians(5.0)) if tilt is None else tilt,
        "thrust": np.full((K, n), 20.0) if thrust is None else thrust,
        "thrust_command": np.full((K, n), 20.0) if thrust_command is None else thrust_command,
    }


# --------------------------------------------------------------------------- settling_time


def test_exponential_error_settles_at_tau_ln_e0_over_b():
    """e(t) = e0 exp(-t/tau) drops below b at t* = tau ln(e0/b) = 0.4 ln(0.5/0.01) = 1.56481 s. On a grid of
    dt = 0.01 s the last sample with e >= b is at floor(t*/dt) dt = 1.56 s, so it settles at the next sample,
    1.57 s: within one sample after t*."""
    dt, tau, e0, b = 0.01, 0.4, 0.5, 0.01
    t = np.arange(0, 501) * dt  # 0 .. 5 s
    err = e0 * np.exp(-t / tau)
    t_star = tau * math.log(e0 / b)
    assert t_star == pytest.approx(1.564809, abs=1e-6)
    ts = settling_time(t, err, b)
    assert ts == pytest.approx(1.57, abs=1e-12)
    assert t_star < ts <= t_star + dt


def test_settling_is_after_the_last_excursion_not_the_first_crossing():
    """Below the bound from 1 s, back above it over [2, 2.5) s, below again after: settled at 2.5 s."""
    t = np.arange(0, 401) * 0.01  # 0 .. 4 s
    err = np.where(t < 1.0, 1.0, 0.05)
    err[(t >= 2.0 - 1e-9) & (t < 2.5 - 1e-9)] = 0.2
    assert settling_time(t, err, 0.1) == pytest.approx(2.5, abs=1e-12)


def test_never_settles_is_inf_and_settled_from_the_start_is_the_first_time():
    t = np.linspace(0.3, 2.0, 50)
    assert settling_time(t, np.full(50, 0.5), 0.1) == math.inf  # always above
    err = np.full(50, 0.05)
    err[-1] = 0.2  # only the last sample above: never stays below to the end
    assert settling_time(t, err, 0.1) == math.inf
    assert settling_time(t, np.full(50, 0.05), 0.1) == pytest.approx(0.3, abs=0)  # the log starts at 0.3 s


def test_an_error_equal_to_the_bound_is_not_settled():
    """'Below the bound' is strict: a sample exactly at the bound keeps the run unsettled until the next one."""
    t = np.arange(10) * 0.1
    err = np.array([1.0, 0.5, 0.1, 0.1, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05])
    assert settling_time(t, err, 0.1) == pytest.approx(0.4, abs=1e-12)


def test_nan_in_the_error_is_a_clear_error_not_a_silent_settling():
    t = np.arange(10) * 0.1
    err = np.full(10, 1.0)
    err[5:] = np.nan  # the run diverged: nothing is known after 0.5 s
    with pytest.raises(ValueError, match="NaN|non-finite"):
        settling_time(t, err, 0.1)


# --------------------------------------------------------------------------- summarize: errors


def test_rms_of_a_sinusoid_over_whole_periods_is_a_over_sqrt2():
    """|e_p| = A |sin(2 pi f t)| over 4 whole periods, 64 samples a period (endpoint excluded): the mean of sin^2
    over equally spaced samples of whole periods is exactly 1/2, so RMS = A / sqrt(2); the peak A is sampled
    (sample 16 of each period). Attitude error theta = B (1 + cos(2 pi f t)) / 2: mean of theta^2 =
    B^2 (1 + 0 + 1/2) / 4 = 3 B^2 / 8, so RMS = B sqrt(3/8); max B at t = 0."""
    A, B, f = 0.3, math.radians(20.0), 2.0
    K = 4 * 64
    t = np.arange(K) / (64 * f)
    pos = A * np.abs(np.sin(2 * np.pi * f * t))
    att = B * (1 + np.cos(2 * np.pi * f * t)) / 2
    s = summarize_run(make_log(t, pos, att))
    assert s["samples"] == K
    assert s["pos_rms_m"] == pytest.approx(A / math.sqrt(2), rel=1e-9)
    assert s["pos_max_m"] == pytest.approx(A, rel=1e-12)
    assert s["att_rms_deg"] == pytest.approx(20.0 * math.sqrt(3 / 8), rel=1e-7)
    assert s["att_max_deg"] == pytest.approx(20.0, rel=1e-7)
    # the last 20 % is samples floor(0.8 * 256) = 204 .. 255: 3.1875 .. 3.984 periods; by hand:
    last = pos[204:]
    assert s["pos_rms_last20_m"] == pytest.approx(math.sqrt(np.sum(last**2) / 52), rel=1e-12)


def test_last_20_percent_window_starts_at_floor_0_8_k():
    """K = 101 samples: the window starts at floor(80.8) = 80 and holds 21 samples. Error 1.0 before it,
    sample 80 alone at 0.5, then 0.1: last-20 % RMS = sqrt((0.25 + 20 * 0.01) / 21), max 0.5; whole run RMS
    = sqrt((80 * 1 + 0.25 + 20 * 0.01) / 101). Sample 79 (just before the window) at 2.0 would change the
    last-20 % max if the window started one sample early."""
    K = 101
    t = np.arange(K) * 0.01
    pos = np.full(K, 1.0)
    pos[79] = 2.0
    pos[80] = 0.5
    pos[81:] = 0.1
    att = np.radians(np.where(np.arange(K) >= 80, 2.0, 30.0))
    s = summarize_run(make_log(t, pos, att))
    assert s["pos_rms_last20_m"] == pytest.approx(math.sqrt((0.25 + 20 * 0.01) / 21), rel=1e-12)
    assert s["pos_max_last20_m"] == pytest.approx(0.5, rel=1e-12)
    assert s["pos_rms_m"] == pytest.approx(math.sqrt((79 * 1 + 4.0 + 0.25 + 20 * 0.01) / 101), rel=1e-12)
    assert s["pos_max_m"] == pytest.approx(2.0, rel=1e-12)
    assert s["att_rms_last20_deg"] == pytest.approx(2.0, rel=1e-7)
    assert s["att_max_last20_deg"] == pytest.approx(2.0, rel=1e-7)
    assert s["att_rms_deg"] == pytest.approx(math.sqrt((80 * 900 + 21 * 4) / 101), rel=1e-7)
    assert s["pos_final_m"] == pytest.approx(0.1, rel=1e-12)
    assert s["att_final_deg"] == pytest.approx(2.0, rel=1e-7)


def test_attitude_error_of_a_known_quaternion_angle():
    """A quaternion error q_e = (cos(theta/2), sin(theta/2) a) has angle theta, about any axis a; theta from
    179 deg down to 1 deg (the Figure 5 range, where an arccos-of-trace loses digits near 180 deg)."""
    K = 60
    t = np.arange(K) * 0.05
    theta = np.radians(np.linspace(179.0, 1.0, K))
    s = summarize_run(make_log(t, np.zeros(K), theta))
    assert s["att_max_deg"] == pytest.approx(179.0, abs=1e-5)
    assert s["att_final_deg"] == pytest.approx(1.0, abs=1e-5)
    assert s["att_rms_deg"] == pytest.approx(math.sqrt(np.mean(np.linspace(179.0, 1.0, K) ** 2)), abs=1e-5)
    assert s["pos_rms_m"] == pytest.approx(0.0, abs=1e-12)


# --------------------------------------------------------------------------- summarize: limit counts


def limit_log() -> tuple[dict[str, np.ndarray], list[Failure]]:
    """K = 100 samples at 0.01 s; sub-aircraft node 3 (index 2) fails at t = 0.50 s (sample 50).

    Tilts (cone 55 deg, strict >): sub 0 at 56 deg on samples 10..19 (10), sub 1 exactly at 55 deg on
    20..29 (0: not past it), sub 2 at 60 deg on 40..59 (10 before the failure, 10 from it on: 10 count).
    Max tilt over the living: 60 deg; sub 2 limp at 89 deg after its failure (not counted, not the max).
    Thrust commands (limits 1 .. 40 N, 1e-9 slack): sub 0 at 41 N on 5..9 (5), sub 1 at 0.5 N on 30..32
    (3), sub 1 at 40 N exactly on 33..39 (0: at the limit), sub 2 at 0 N from its failure on (0: dead), and
    at 45 N on 45..49 (5, before the failure). Expected: cone 10 + 10 = 20, thrust 5 + 3 + 5 = 13.
    """
    K = 100
    t = np.arange(K) * 0.01
    tilt = np.full((K, 3), math.radians(10.0))
    tilt[10:20, 0] = math.radians(56.0)
    tilt[20:30, 1] = CONE
    tilt[40:60, 2] = math.radians(60.0)
    tilt[60:, 2] = math.radians(89.0)
    tcmd = np.full((K, 3), 20.0)
    tcmd[5:10, 0] = 41.0
    tcmd[30:33, 1] = 0.5
    tcmd[33:40, 1] = 40.0
    tcmd[45:50, 2] = 45.0
    tcmd[50:, 2] = 0.0
    thrust = np.clip(tcmd, 1.0, 40.0)
    thrust[50:, 2] = 0.0  # dead motors
    log = make_log(t, np.zeros(K), np.zeros(K), tilt=tilt, thrust=thrust, thrust_command=tcmd)
    return log, [Failure(node_id=3, time=0.5)]


def test_cone_and_thrust_counts_on_a_constructed_log():
    log, failures = limit_log()
    s = summarize_run(log, ASM, failures)
    assert s["cone_violation_samples"] == 20
    assert s["thrust_saturation_samples"] == 13
    assert s["max_tilt_deg"] == pytest.approx(60.0, rel=1e-12)
    assert s["thrust_max_N"] == pytest.approx(40.0) and s["thrust_min_N"] == pytest.approx(0.0)


def test_a_failed_sub_aircraft_is_excluded_from_its_failure_time_on():
    """Without the failure, sub 2's samples from 0.5 s on count: +10 cone samples at 60 deg (50..59) and +40 at
    89 deg (60..99); +50 thrust samples (0 N < 1 N); and the max tilt becomes its limp 89 deg. With the failure
    at 0.55 s instead of 0.50 (sample 55), samples 50..54 of sub 2 count again: +5 cone, +5 thrust."""
    log, _ = limit_log()
    s = summarize_run(log, ASM, [])
    assert s["cone_violation_samples"] == 20 + 10 + 40
    assert s["thrust_saturation_samples"] == 13 + 50
    assert s["max_tilt_deg"] == pytest.approx(89.0, rel=1e-12)
    s = summarize_run(log, ASM, [Failure(node_id=3, time=0.55)])
    assert s["cone_violation_samples"] == 20 + 5
    assert s["thrust_saturation_samples"] == 13 + 5
    # a failure of node 1 (index 0) at 0.0 s removes sub 0 entirely: its 10 cone and 5 thrust samples go
    s = summarize_run(log, ASM, [Failure(node_id=1, time=0.0), Failure(node_id=3, time=0.5)])
    assert s["cone_violation_samples"] == 10
    assert s["thrust_saturation_samples"] == 8


def test_without_an_assembly_no_limit_counts_and_the_max_tilt_over_all():
    log, _ = limit_log()
    s = summarize_run(log)
    assert "cone_violation_samples" not in s and "thrust_saturation_samples" not in s
    assert s["max_tilt_deg"] == pytest.approx(89.0, rel=1e-12)


def test_nan_in_a_log_is_a_clear_error_not_a_silent_nan():
    K = 50
    t = np.arange(K) * 0.01
    log = make_log(t, np.full(K, 0.1), np.full(K, 0.1))
    log["p0"][30] = np.nan
    with pytest.raises(ValueError, match="NaN|non-finite"):
        summarize_run(log)
