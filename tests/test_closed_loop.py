"""Closed-loop behaviour of the TLC on the simulated plant (the paper's Figures 5, 9, 10; Theorem 1).

Bounds sit about 2x from the measured values (each figure in a comment, measured with the code of issue 11's
start; the README table has the same runs), with lower bounds where a quantity must be present (errors under
a moving reference or wind, the disturbances inside the run). Where the paper's claim (Figure 5) is tighter
than 2x, the claim is the bound. The simulations are shared through ``conftest.cached_run`` (one run per
assembly, scenario and duration per test process).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import cached_run

from ava_app.basin import trial
from ava_drake.errors import SimulationDiverged
from ava_drake.metrics import settling_time, tracking_errors
from ava_drake.params import load_assembly
from ava_drake.rotations import quat_to_rotmat
from ava_drake.scenarios import load_scenario
from ava_drake.systems import DisturbanceSource
from diagrams import ExitStatus, raise_if_diverged, run_simulation

pytestmark = pytest.mark.slow


def errors_after(result, t0: float) -> tuple[np.ndarray, np.ndarray]:
    e_p, e_R = tracking_errors(result.log)
    m = result.log["t"] >= t0
    return e_p[m], e_R[m]


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x)))


# --------------------------------------------------------------------- Figure 5


@pytest.mark.parametrize(
    ("scenario", "t_att", "t_pos"),
    [
        # 179 deg yaw error, ~1 m position error: attitude < 1 deg within 12 s (measured 8.45 s),
        # position < 2 cm within 12 s (measured 8.67 s)
        ("large-attitude-error", 12.0, 12.0),
    ],
)
def test_figure5_converges_from_179_degrees(scenario, t_att, t_pos):
    r = cached_run("prototype", scenario, 25.0)
    assert r.status is ExitStatus.COMPLETE, r.message
    t = r.log["t"]
    e_p, e_R = tracking_errors(r.log)
    assert e_R[0] == pytest.approx(179.0, abs=1e-6)
    assert 0.9 < e_p[0] < 1.1
    ts_att = settling_time(t, e_R, 1.0)
    ts_pos = settling_time(t, e_p, 0.02)
    assert ts_att <= t_att, f"attitude error settles below 1 deg at {ts_att:.2f} s"
    assert ts_pos <= t_pos, f"position error settles below 2 cm at {ts_pos:.2f} s"
    # not faster than the rate limit allows: 179 deg at |w_0d| <= 1.5 rad/s takes >= 3.124/1.5 = 2.08 s,
    # and the outer loop's slow tail (K_I1 = 1.44) adds to it: measured 8.45 s and 10.32 s
    assert ts_att > 0.5 * t_att
    # the controller turned the short way round at the rate limit and never wound up: measured max |w_0|
    # 1.80 rad/s (yaw) and 1.64 rad/s (roll), above the 1.5 rad/s limit on w_0d by the inner loop's lag
    w_max = np.abs(r.log["w0"]).max()
    assert 1.4 < w_max < 2.0  # rad/s
    # and converged: from 15 s the errors are small (measured yaw 0.00083 m / 0.00032 deg, roll 0.030 m /
    # 0.0073 deg)
    e_p15, e_R15 = errors_after(r, 15.0)
    p_bound, R_bound = {"large-attitude-error": (0.0017, 0.00065)}[scenario]
    assert e_p15.max() < p_bound and e_R15.max() < R_bound


@pytest.mark.slow
@pytest.mark.parametrize(("axis", "inside", "outside"), [("roll", 82.8, 94.8), ("pitch", 70.2, 82.2)])
def test_the_recovery_basin_with_stops_on_ends_near_89_and_76_degrees(axis, inside, outside):
    """Remark 5's basin is almost all of SO(3) for the TLC alone; on the prototype with its 55° joint stops, its
    motors and the floor 1 m below, an initial roll or pitch error recovers only up to a measured edge (``python
    benchmarks/basin.py``, ``ava_app.basin``: roll 88.8° recovers and 89.5° lands, pitch 76.2° / 76.9°; before
    the motors, PX4's allocation and the TLC's anti-windup it was 62.9° / 61.5°). Here 6° inside the edge
    recovers and 6° outside it ends on the floor (LANDED or CRASHED, never COMPLETE: measured CRASHED at 99.5°
    roll and 86.9° pitch); 179° roll (``large-attitude-error-roll``: the platform upside down, its quadrotors'
    thrust pointing down within 55° of its normal) crashes at once."""
    ok, r = trial(axis, inside)
    assert ok, r.message
    assert r.summary["physical"]
    ok, r = trial(axis, outside)
    assert not ok and r.status in (ExitStatus.CRASHED, ExitStatus.LANDED), r.message
    upside_down = cached_run("prototype", "large-attitude-error-roll", 25.0)
    assert upside_down.status is ExitStatus.CRASHED and upside_down.sim_time < 0.5  # measured 0.25 s


# --------------------------------------------------------------------- Figures 9-10


def test_figure9_independent_6d_tracking():
    """The gyroscopic term of eq. (21) matters here (the reference turns about all three axes at once):
    dropped, the attitude error after 5 s grows to rms 0.158 / max 0.262 deg (measured), past these bounds."""
    r = cached_run("prototype", "independent-6d", 30.0)
    assert r.status is ExitStatus.COMPLETE, r.message
    # the reference is genuinely 6-D: a 1 m circle while the attitude swings by >= 20 deg (measured 24.8 deg)
    p_ref = r.log["p0_ref"]
    assert np.ptp(p_ref[:, 0]) > 1.9 and np.ptp(p_ref[:, 1]) > 1.9
    tilt_ref = np.degrees(np.arccos(np.clip(r.log["R0_ref"][:, 2, 2], -1, 1)))
    assert tilt_ref.max() > 20.0
    e_p, e_R = errors_after(r, 5.0)
    assert 0.002 < rms(e_p) < 0.009  # m, measured 0.0043: the PX4 lag leaves a small, nonzero error
    assert e_p.max() < 0.024  # m, measured 0.0118
    assert 0.02 < rms(e_R) < 0.08  # deg, measured 0.0411
    assert e_R.max() < 0.19  # deg, measured 0.0957


def test_figure10_unknown_2p5_kg_payload():
    r = cached_run("prototype", "independent-6d-payload", 30.0)
    assert r.status is ExitStatus.COMPLETE, r.message
    assert r.ava.plant_assembly.m_t == pytest.approx(6.24 + 2.5)
    assert r.ava.controller_assembly.m_t == pytest.approx(6.24)  # the controller does not know
    t = r.log["t"]
    e_p_all, _ = tracking_errors(r.log)
    # the unknown load really pulls the platform down before the integral takes it up: measured 0.909 m
    assert e_p_all[t < 15.0].max() > 0.45
    e_p, e_R = errors_after(r, 15.0)
    assert rms(e_p) < 0.034  # m, measured 0.0170, once the integral has taken up the load
    assert rms(e_R) < 0.08  # deg, measured 0.0397 (0.1485 without the gyroscopic term of eq. 21)
    # the thrust really carries the extra weight: mean total thrust (6.24 + 2.5) g, measured 8.7567 kg·g
    # (0.19 % above: the thrust axes are tilted to steer the circle)
    assert r.log["thrust"].sum(axis=1)[t > 15].mean() == pytest.approx(8.74 * 9.81, rel=0.004)


# --------------------------------------------------------------------- Theorem 1: ultimate boundedness


def test_hover_wind_errors_ultimately_bounded():
    r = cached_run("prototype", "hover-wind", 30.0)
    assert r.status is ExitStatus.COMPLETE, r.message
    e_p, e_R = errors_after(r, 10.0)
    # wind up to 6 N / 0.8 N m, quadrotor disturbances up to 3 rad/s^2, 1 cm / 0.3 deg noise
    assert e_p.max() < 0.11  # m, measured 0.0573
    assert e_R.max() < 3.9  # deg, measured 1.95
    # and the bound is not trivially met: the disturbance does move the platform (measured rms 0.0386 m,
    # 1.048 deg; with the torque and sub-aircraft disturbances zeroed the attitude rms falls to 0.069 deg)
    assert rms(e_p) > 0.019  # m
    assert rms(e_R) > 0.5  # deg


def _f1_wrench_from_log(log: dict, l_P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. (4)-(5) by hand: world thrust Σ R_i e3 T_i, and τ_0 = Σ l_i × R_0ᵀ R_i e3 T_i in F1, per sample."""
    z_W = log["R_sub"][:, :, :, 2]  # [K, n, 3] thrust axes, world
    T = log["thrust"]
    F_W = np.einsum("kni,kn->ki", z_W, T)
    Y_P = np.einsum("kji,knj,kn->kni", log["R0"], z_W, T)  # R_0ᵀ z_i T_i
    return F_W, np.cross(l_P[None], Y_P).sum(axis=1)


def test_hover_wind_disturbances_act_on_the_plant():
    """The disturbances of hover-wind are in the run, each one, within its bound, and are the source's signals.

    Recovered from the log by eqs. (1)-(3) with forward differences over each 1/512 s sample (the thrusts and
    torques are held over the interval): f_W = m_t v̇ − Σ R_i e3 T_i + m_t g e3,
    τ_d = M_t ẇ_0 + w_0 × M_t w_0 − τ_0, d_i = ẇ_i − J_i⁻¹(τ_i − w_i × J_i w_i). Measured recovery error
    against the source's signals: max 0.027 N, 0.0095 N·m, 0.0055 rad/s² (the states change within a sample).
    Measured means |f| 3.19 N, |τ| 0.426 N·m, |d_i| 1.58-1.61 rad/s²; maxima 4.47 N, 0.614 N·m, 2.22-2.63 rad/s².
    This replaces the former ``test_disturbance_respects_its_bounds`` here, which sampled the source alone
    (that check lives in tests/test_kernels.py)."""

    r = cached_run("prototype", "hover-wind", 30.0)
    log, asm, spec = r.log, r.ava.plant_assembly, r.ava.scenario.disturbance
    assert (spec.force_bound, spec.torque_bound, spec.sub_bound) == (6.0, 0.8, 3.0)
    t = log["t"]
    K, dt = len(t) - 1, np.diff(t)[:, None]
    F_W, tau0 = _f1_wrench_from_log(log, asm.l_P)
    f_est = asm.m_t * np.diff(log["v0"], axis=0) / dt - F_W[:K] + np.array([0.0, 0.0, asm.m_t * asm.gravity])
    M, w0 = asm.M_t, log["w0"]
    tau_est = (np.diff(w0, axis=0) / dt) @ M.T + np.cross(w0, w0 @ M.T)[:K] - tau0[:K]
    d_est = []
    for i, sub in enumerate(asm.subs):
        J, w, tau = sub.inertia, log["w_sub"][:, i], log["torque"][:, i]
        d_est.append(np.diff(w, axis=0) / dt - ((tau - np.cross(w, w @ J.T)) @ np.linalg.inv(J).T)[:K])
    src = DisturbanceSource(spec, asm.n)
    W = np.array([src.wrench(tk) for tk in t[:K]])
    S = np.array([src.sub(tk) for tk in t[:K]]).reshape(K, asm.n, 3)
    cases = [
        ("force", f_est, W[:, :3], spec.force_bound, 0.06, 1.5),
        ("torque", tau_est, W[:, 3:], spec.torque_bound, 0.02, 0.2),
    ]
    cases += [(f"d_{i + 1}", d, S[:, i], spec.sub_bound, 0.011, 0.8) for i, d in enumerate(d_est)]
    for name, est, src_value, bound, tol, mean_min in cases:
        mag = np.linalg.norm(est, axis=1)
        assert mag.mean() > mean_min, f"{name}: mean |d| = {mag.mean():.4f}, the disturbance is missing"
        assert 0.6 * bound < mag.max() <= bound + 2 * tol, f"{name}: max |d| = {mag.max():.4f} (bound {bound})"
        err = np.linalg.norm(est - src_value, axis=1).max()
        assert err < tol, f"{name}: the plant's disturbance differs from the source's by {err:.4g}"


# --------------------------------------------------------------------- other assemblies, no code change


@pytest.mark.parametrize("assembly", ["quad4.yaml", "hex6.yaml"])
def test_other_assemblies_fly_the_same_scenarios(assembly):
    r = cached_run(assembly, "independent-6d", 25.0)
    assert r.status is ExitStatus.COMPLETE, r.message
    n = r.ava.plant_assembly.n
    assert r.log["thrust"].shape[1] == n and r.log["R_sub"].shape[1] == n
    e_p, e_R = errors_after(r, 5.0)
    assert 0.002 < rms(e_p) < 0.0095  # m, measured quad4 0.0046, hex6 0.0046
    # deg, measured quad4 0.0449, hex6 0.0455 (0.158 both without the gyroscopic term of eq. 21)
    assert 0.02 < rms(e_R) < 0.09
    h = cached_run(assembly, "large-attitude-error", 25.0)
    assert h.status is ExitStatus.COMPLETE, h.message
    e_p, e_R = errors_after(h, 15.0)
    assert e_p.max() < 0.0017  # m, measured quad4 0.00083, hex6 0.00082
    assert e_R.max() < 0.00065  # deg, measured 0.00032 both
    t = h.log["t"]
    e_p, e_R = tracking_errors(h.log)
    assert settling_time(t, e_R, 1.0) <= 12.0 and settling_time(t, e_p, 0.02) <= 12.0  # measured 8.44, 8.66 s


# --------------------------------------------------------------------- log semantics, determinism


def test_logged_torque_is_the_one_applied_over_the_next_interval():
    """w_sub[k+1] - w_sub[k] = ∫ J⁻¹(τ[k] − w × J w) over [t_k, t_k+1): the log pairs τ[k] with that interval."""
    r = cached_run("prototype", "large-attitude-error", 25.0)
    log, asm = r.log, r.ava.plant_assembly
    J = asm.subs[0].inertia
    Jinv = np.linalg.inv(J)
    dt = np.diff(log["t"])[:400]
    w = log["w_sub"][:401, 0]
    dw = np.diff(w, axis=0)
    gyro = np.array([np.cross(wk, J @ wk) for wk in w[:400]])
    tau = log["torque"][:401, 0]
    pred_aligned = ((tau[:400] - gyro) @ Jinv.T) * dt[:, None]
    pred_shifted = ((tau[1:401] - gyro) @ Jinv.T) * dt[:, None]
    res_aligned = np.abs(dw - pred_aligned).max()
    res_shifted = np.abs(dw - pred_shifted).max()
    assert res_aligned < 1e-4 * res_shifted  # measured 2.3e-7 against 0.019
    assert res_aligned < 5e-7  # rad/s, measured 2.3e-7: the gyroscopic term varies a little within a step


def test_runs_are_reproducible_and_seeded():

    asm = load_assembly("prototype")
    sc = load_scenario("hover-wind")
    a = run_simulation(asm, sc, duration=1.0)
    b = run_simulation(asm, sc, duration=1.0)
    np.testing.assert_array_equal(a.log["p0"], b.log["p0"])
    # each seed shapes its own signal: over 1 s, another disturbance seed moves the platform by 0.115 m
    # (measured), another noise seed by 0.0017 m (measured; the noise reaches the plant through the controller)
    for change, floor in (({"disturbance": {"seed": 8}}, 0.05), ({"noise": {"seed": 12}}, 0.0008)):
        c = run_simulation(asm, load_scenario({"base": "hover-wind", **change}), duration=1.0)
        assert np.abs(a.log["p0"] - c.log["p0"]).max() > floor, change


def test_a_diverging_run_stops_with_a_reason_not_a_nan(tmp_path):
    """Inner-loop gain far beyond what the 128 Hz controller can hold: caught early, with the reason."""

    asm = load_assembly({"base": "prototype", "tlc": {"omega_att_inner": 400.0}})
    r = run_simulation(asm, load_scenario("hover"), duration=10.0)
    assert r.status in (ExitStatus.ANGULAR_RATE_RUNAWAY, ExitStatus.SUB_RATE_RUNAWAY, ExitStatus.POSITION_RUNAWAY)
    assert r.sim_time < 4.5  # s, measured 2.156 s (ANGULAR_RATE_RUNAWAY, |w_0| = 20.04 rad/s > 20 rad/s)
    assert "run stopped at t =" in r.message and r.status.value in r.message
    assert np.all(np.isfinite(r.log["p0"])) and np.all(np.isfinite(r.log["w0"]))

    with pytest.raises(SimulationDiverged, match=r"run stopped at t = \d+\.\d{3} s") as ei:
        raise_if_diverged(r)
    assert ei.value.status is r.status and ei.value.time == r.sim_time


def test_log_rotations_are_proper():
    r = cached_run("prototype", "independent-6d", 30.0)
    for key in ("R0", "R0_ref"):
        R = r.log[key][::500]
        np.testing.assert_allclose(np.einsum("kji,kjl->kil", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    q = r.log["q0"][-1]
    np.testing.assert_allclose(quat_to_rotmat(q), r.log["R0"][-1], atol=1e-12)
