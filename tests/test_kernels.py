"""The hot path's per-signal kernels (issue #6) and the plant's stochastic inputs: the bounded disturbances
d_0 = (f, tau) and d_i of eqs. (1) and (3), the held, seeded sensor noise, the per-step monitor and the reference
port. (The rotation and equation-of-motion kernels are tested in ``test_rotations_eom.py``.)"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RotationMatrix
from scipy.stats import chi2

from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from ava_drake.state import payload_state, sub_state
from ava_drake.systems import DisturbanceSource
from ava_drake.systems.disturbance import DisturbanceSpec
from ava_drake.systems.plant import PayloadDynamics, SubAircraftAttitudeDynamics
from ava_drake.systems.reference import ReferenceSource
from ava_drake.systems.sensor import NoiseSpec, PayloadStateSensor
from diagrams import build_diagram, run_simulation

# --------------------------------------------------------------------------- disturbances


@pytest.fixture(scope="module")
def hover_wind() -> tuple[DisturbanceSpec, float, np.ndarray, np.ndarray]:
    """hover-wind's disturbance spec, its run duration (s), and the signals of a 3-sub-aircraft source sampled at
    the controller rate over 200 s: [K] times and [K, 5, 3] values (force N, torque N m, d_1..d_3 rad/s²)."""
    sc = load_scenario("hover-wind")
    src = DisturbanceSource(sc.disturbance, 3)
    ts = np.arange(0.0, 200.0, 1.0 / 128.0)
    vals = np.array([np.concatenate([src.wrench(t), src.sub(t)]).reshape(5, 3) for t in ts])
    return sc.disturbance, sc.duration, ts, vals


def test_hover_wind_is_configured_as_documented(hover_wind):
    spec, duration, _, _ = hover_wind
    assert (spec.force_bound, spec.torque_bound, spec.sub_bound) == (6.0, 0.8, 3.0)  # N, N m, rad/s²
    assert spec.bias_fraction == 0.5 and spec.frequencies_hz == (0.11, 0.37, 1.3) and duration == 30.0


def test_every_disturbance_stays_within_and_reaches_its_bound(hover_wind):
    """|f| <= 6 N, |tau| <= 0.8 N m, |d_i| <= 3 rad/s² for each i, at every sample of 200 s; and within the
    scenario's 30 s each reaches at least 0.6 of its bound (measured over 30 s: force 0.745, torque 0.767,
    d_1 0.740, d_2 0.878, d_3 0.740 of their bounds; the triangle-inequality maximum is 1)."""
    spec, duration, ts, vals = hover_wind
    bounds = np.array([spec.force_bound, spec.torque_bound, spec.sub_bound, spec.sub_bound, spec.sub_bound])
    frac = np.linalg.norm(vals, axis=2) / bounds  # [K, 5]
    assert frac.max() <= 1.0 + 1e-12
    reached = frac[ts < duration].max(axis=0)
    assert (reached >= 0.6).all(), reached
    assert (frac.min(axis=0) > 0.1).all()  # a steady wind: never calm (measured min 0.22 of the bound, d_2)


def test_every_disturbance_is_a_steady_bias_plus_the_configured_gusts(hover_wind):
    """By construction (DisturbanceSpec): bias of norm bias_fraction·bound, plus K = 3 gusts, each a fixed vector
    of norm (1 − bias_fraction)·bound / K times sin(2π f_k t + φ). A least-squares fit of each signal on
    [1, sin 2π f_k t, cos 2π f_k t] recovers the bias as the constant and each gust's amplitude as the norm of its
    (sin, cos) coefficients, with nothing left over. Hence also the RMS about the mean: distinct frequencies are
    orthogonal over a long window, so RMS² = Σ_k a_k² / 2 = 3 (bound/6)² / 2, RMS = 0.2041 bound."""
    spec, _, ts, vals = hover_wind
    K = len(spec.frequencies_hz)
    om = 2 * np.pi * np.asarray(spec.frequencies_hz)
    basis = np.column_stack([np.ones_like(ts), np.sin(np.outer(ts, om)), np.cos(np.outer(ts, om))])
    for j, bound in enumerate([spec.force_bound, spec.torque_bound] + [spec.sub_bound] * 3):
        coef, *_ = np.linalg.lstsq(basis, vals[:, j, :], rcond=None)  # [1 + 2K, 3]
        np.testing.assert_allclose(np.linalg.norm(coef[0]), spec.bias_fraction * bound, rtol=1e-9)
        amp = np.linalg.norm(np.hstack([coef[1 : 1 + K], coef[1 + K :]]), axis=1)
        np.testing.assert_allclose(amp, (1 - spec.bias_fraction) * bound / K, rtol=1e-9)
        np.testing.assert_allclose(basis @ coef, vals[:, j, :], atol=1e-12 * bound)
        rms = np.sqrt(((vals[:, j, :] - vals[:, j, :].mean(axis=0)) ** 2).sum(axis=1).mean())
        assert rms == pytest.approx(math.sqrt(1.5) / 6 * bound, rel=0.01)  # measured 0.2041 bound over 200 s
    # the signals are distinct: each sub-aircraft gets its own bias direction
    biases = np.array([np.linalg.lstsq(basis, vals[:, j, :], rcond=None)[0][0] for j in range(2, 5)])
    assert np.abs(biases @ biases.T - np.diag(np.diag(biases @ biases.T))).max() < 0.99 * 1.5**2


def test_disturbance_seed_and_bounds_shape_the_signals():
    a = DisturbanceSource(DisturbanceSpec(force_bound=3.0, torque_bound=0.3, sub_bound=1.5, seed=9), 5)
    b = DisturbanceSource(DisturbanceSpec(force_bound=3.0, torque_bound=0.3, sub_bound=1.5, seed=9), 5)
    c = DisturbanceSource(DisturbanceSpec(force_bound=3.0, torque_bound=0.3, sub_bound=1.5, seed=10), 5)
    for t in (0.0, 0.37, 12.5):
        np.testing.assert_array_equal(a.wrench(t), b.wrench(t))
        np.testing.assert_array_equal(a.sub(t), b.sub(t))
        assert (a.wrench(t) != c.wrench(t)).all() and (a.sub(t) != c.sub(t)).all()
    # the vectorised evaluation equals each signal on its own, on the Drake ports too
    ctx = a.CreateDefaultContext()
    for t in (0.0, 0.37, 12.5, 12.5, 3.0):  # a repeated time returns the memo, a new one recomputes
        np.testing.assert_allclose(a.wrench(t), np.concatenate([a._f(t), a._tau(t)]), atol=1e-15)
        np.testing.assert_allclose(a.sub(t), np.concatenate([s(t) for s in a._subs]), atol=1e-15)
        ctx.SetTime(t)
        np.testing.assert_array_equal(a.GetOutputPort("disturbance_wrench").Eval(ctx), a.wrench(t))
        np.testing.assert_array_equal(a.GetOutputPort("sub_disturbance").Eval(ctx), a.sub(t))
    # a zero bound is a zero signal; the force, drawn first from the same seed, is a's force exactly
    z = DisturbanceSource(DisturbanceSpec(force_bound=3.0, torque_bound=0.0, sub_bound=0.0, seed=9), 2)
    assert not DisturbanceSpec().active and z.spec.active
    for t in (1.0, 7.3):
        np.testing.assert_array_equal(z.wrench(t)[3:], 0.0)
        np.testing.assert_array_equal(z.sub(t), 0.0)
        np.testing.assert_array_equal(z.wrench(t)[:3], a.wrench(t)[:3])


def test_plant_applies_each_disturbance_as_eqs_1_and_3_say():
    """With the disturbance ports connected, eq. (1) adds d_f / m_t to the COM's acceleration (world) and
    M_t⁻¹ d_τ to ω̇_0 (F1); eq. (3) adds d_i to ω̇_i as it is. Checked as the difference of the plant's
    derivatives with and without the inputs, at a tilted, spinning state."""
    asm = load_assembly("prototype")
    q0 = np.array([0.9, 0.1, -0.3, 0.2]) / np.linalg.norm([0.9, 0.1, -0.3, 0.2])
    x0 = payload_state(np.array([0.1, 0.2, 1.0]), q0, np.array([0.3, 0, 0]), np.array([0.2, -0.1, 0.4]))
    subs = np.concatenate([sub_state(np.array([1.0, 0, 0, 0]), np.zeros(3))] * asm.n)
    d = np.array([3.0, -2.0, 4.0, 0.5, -0.3, 0.2])

    def payload_xdot(dist: np.ndarray | None) -> np.ndarray:
        plant = PayloadDynamics(asm, x0)
        ctx = plant.CreateDefaultContext()
        plant.GetInputPort("sub_states").FixValue(ctx, subs)
        plant.GetInputPort("thrust").FixValue(ctx, np.array([20.0, 21.0, 22.0]))
        if dist is not None:
            plant.GetInputPort("disturbance_wrench").FixValue(ctx, dist)
        return plant.EvalTimeDerivatives(ctx).CopyToVector()

    delta = payload_xdot(d) - payload_xdot(None)
    np.testing.assert_allclose(delta[7:10], d[:3] / asm.m_t, atol=1e-13)
    np.testing.assert_allclose(asm.M_t @ delta[10:13], d[3:], atol=1e-13)
    np.testing.assert_allclose(delta[:7], 0, atol=0)
    np.testing.assert_allclose(payload_xdot(np.zeros(6)), payload_xdot(None), atol=1e-15)

    def sub_xdot(dist: np.ndarray | None) -> np.ndarray:
        dyn = SubAircraftAttitudeDynamics(asm, 1, sub_state(np.array([0.8, 0.6, 0, 0]), np.array([1.0, -2.0, 0.5])))
        ctx = dyn.CreateDefaultContext()
        dyn.GetInputPort("torque").FixValue(ctx, np.array([0.1, 0.0, -0.05]))
        if dist is not None:
            dyn.GetInputPort("disturbance").FixValue(ctx, dist)
        return dyn.EvalTimeDerivatives(ctx).CopyToVector()

    d_i = np.array([1.5, -2.5, 0.7])
    delta = sub_xdot(d_i) - sub_xdot(None)
    np.testing.assert_allclose(delta[4:7], d_i, atol=1e-14)
    np.testing.assert_allclose(delta[:4], 0, atol=0)


def test_hover_wind_diagram_feeds_each_disturbance_to_the_plant():
    """The built loop connects the source to the payload and to each sub-aircraft, each with its own signal."""

    sc = load_scenario("hover-wind")
    ava = build_diagram(load_assembly("prototype"), sc, record=False)
    ctx = ava.diagram.CreateDefaultContext()
    ctx.SetTime(4.2)
    payload = ava.plant.systems["payload"]
    dist = ava.plant.systems["disturbance"]
    w = payload.GetInputPort("disturbance_wrench").Eval(payload.GetMyContextFromRoot(ctx))
    np.testing.assert_array_equal(w, dist.wrench(4.2))
    assert np.linalg.norm(w[:3]) > 0.25 * 6.0 and np.linalg.norm(w[3:]) > 0.25 * 0.8  # not zeroed on the way
    for i, dyn in enumerate(ava.plant.systems["sub_dynamics"]):
        d_i = dyn.GetInputPort("disturbance").Eval(dyn.GetMyContextFromRoot(ctx))
        np.testing.assert_array_equal(d_i, dist.sub(4.2)[3 * i : 3 * i + 3])
        assert np.linalg.norm(d_i) > 0.25 * 3.0


# --------------------------------------------------------------------------- sensor noise

N_PERIODS = 2000  # held samples drawn (15.6 s of the controller's 1/128 s periods)


def _drake_rotvec(q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
    """The rotation vector δθ (rad, in the body frame of q_from) with R_to = R_from exp(δθ^), by pydrake."""
    R_a = RotationMatrix(Quaternion(q_from / np.linalg.norm(q_from)))
    R_b = RotationMatrix(Quaternion(q_to / np.linalg.norm(q_to)))
    aa = R_a.inverse().multiply(R_b).ToAngleAxis()
    return aa.angle() * aa.axis()


X_TRUE = payload_state(
    np.array([1.0, -2.0, 3.0]),
    np.array([0.5, 0.5, -0.5, 0.5]),
    np.array([0.1, 0.2, -0.3]),
    np.array([0.05, -0.04, 0.03]),
)


def _measurement_errors(spec: NoiseSpec, times: np.ndarray) -> np.ndarray:
    """[K, 12] measured minus true (position m, velocity m/s, attitude rad as a body rotation vector, rate rad/s)
    from the sensor's Drake output port, for a fixed true state."""
    s = PayloadStateSensor(spec)
    ctx = s.CreateDefaultContext()
    s.GetInputPort("payload_state").FixValue(ctx, X_TRUE)
    out = []
    for t in times:
        ctx.SetTime(float(t))
        y = s.GetOutputPort("payload_state_measured").Eval(ctx)
        assert abs(np.linalg.norm(y[3:7]) - 1) < 1e-15
        e = y - X_TRUE
        out.append(np.concatenate([e[0:3], e[7:10], _drake_rotvec(X_TRUE[3:7], y[3:7]), e[10:13]]))
    return np.array(out)


@pytest.fixture(scope="module")
def hover_wind_noise() -> tuple[NoiseSpec, np.ndarray]:
    """hover-wind's noise spec and its errors sampled once per period, mid-period."""
    spec = load_scenario("hover-wind").noise
    return spec, _measurement_errors(spec, (np.arange(N_PERIODS) + 0.5) * spec.period)


def test_sensor_noise_is_present_at_the_configured_level(hover_wind_noise):
    """hover-wind configures 1 cm, 2 cm/s, 0.3°, 0.01 rad/s (1 σ per axis). Per group of 3 axes the
    N = 6000 errors are iid normal: (N−1) s²/σ² ~ χ²(N−1), whose two-sided 1e-6 interval is s²/σ² in
    [0.913, 1.092] (scipy), and the mean is within 5 σ/√N. A pass-through sensor has s = 0; σ in degrees
    instead of rad, s/σ = 57."""
    spec, err = hover_wind_noise
    sigma = {"position": 0.01, "velocity": 0.02, "attitude": math.radians(0.3), "angular_velocity": 0.01}
    assert (spec.position, spec.velocity, spec.attitude, spec.angular_velocity) == pytest.approx(tuple(sigma.values()))
    assert spec.period == 1.0 / 128.0
    n = 3 * N_PERIODS
    lo, hi = chi2.ppf(0.5e-6, n - 1) / (n - 1), chi2.ppf(1 - 0.5e-6, n - 1) / (n - 1)
    for g, sg in enumerate(sigma.values()):
        x = err[:, 3 * g : 3 * g + 3].ravel()
        assert lo <= x.var(ddof=1) / sg**2 <= hi, (g, x.std(ddof=1) / sg)
        assert abs(x.mean()) < 5 * sg / math.sqrt(n)  # measured |mean| <= 1.52 σ/√N
        assert np.sqrt(np.mean(x**2)) > 0.9 * sg  # present: RMS near σ (measured 0.998 σ .. 1.017 σ)
    # per axis too (N = 2000: s²/σ² in [0.853, 1.162]): no axis left out
    lo, hi = chi2.ppf(0.5e-6, N_PERIODS - 1) / (N_PERIODS - 1), chi2.ppf(1 - 0.5e-6, N_PERIODS - 1) / (N_PERIODS - 1)
    ratio = err.var(axis=0, ddof=1) / np.repeat(list(sigma.values()), 3) ** 2
    assert ((lo <= ratio) & (ratio <= hi)).all(), ratio  # measured 0.967 .. 1.073


def test_sensor_noise_is_white_across_periods_and_axes(hover_wind_noise):
    """Independent draws per period and per axis: the sample correlation of N = 2000 independent pairs has
    standard deviation 1/√N = 0.022; every lag-1 autocorrelation and cross-axis correlation is within 5/√N
    (measured at most 2.13/√N and 2.41/√N). A sample held for two periods would have lag-1 correlation 1/2."""
    _, err = hover_wind_noise
    z = (err - err.mean(axis=0)) / err.std(axis=0)
    lag1 = (z[1:] * z[:-1]).mean(axis=0)
    assert np.abs(lag1).max() < 5 / math.sqrt(N_PERIODS), lag1
    C = np.corrcoef(err.T)
    assert np.abs(C - np.eye(12)).max() < 5 / math.sqrt(N_PERIODS)


def test_sensor_noise_is_held_over_each_period_and_seeded():
    spec = NoiseSpec(position=0.01, velocity=0.02, attitude=math.radians(0.3), angular_velocity=0.01, seed=11)
    P = spec.period
    # within a period the measurement is one sample: at its start, inside, and just before its end
    ks = np.array([0, 1, 2, 7, 500])
    frac = np.array([0.0, 0.25, 0.5, 0.999])
    held = _measurement_errors(spec, ((ks[:, None] + frac[None, :]) * P).ravel()).reshape(len(ks), len(frac), 12)
    for k in range(len(ks)):
        np.testing.assert_array_equal(held[k], np.broadcast_to(held[k, 0], held[k].shape))
    # across periods every component changes
    assert (held[1:, 0] != held[:-1, 0]).all()
    # a period boundary reached by accumulated float time (k·P + rounding) still starts period k
    np.testing.assert_array_equal(_measurement_errors(spec, np.array([7 * P * (1 - 1e-15)]))[0], held[3, 0])
    # the same seed gives the same samples from a new sensor; another seed gives others, uncorrelated
    times = (np.arange(300) + 0.5) * P
    a = _measurement_errors(spec, times)
    np.testing.assert_array_equal(a, _measurement_errors(spec, times))
    np.testing.assert_array_equal(a[[0, 1, 2, 7]], held[:4, 1])  # the order of evaluation does not matter
    b = _measurement_errors(NoiseSpec(**{**spec.__dict__, "seed": 12}), times)
    assert (a != b).all()
    scale = np.repeat([0.01, 0.02, spec.attitude, 0.01], 3)
    assert abs(np.corrcoef((a / scale).ravel(), (b / scale).ravel())[0, 1]) < 5 / math.sqrt(a.size)


def test_sensor_without_noise_passes_the_state_and_noise_in_one_channel_stays_there():
    times = (np.arange(20) + 0.5) / 128
    assert not NoiseSpec().active
    np.testing.assert_array_equal(_measurement_errors(NoiseSpec(seed=4), times), 0.0)
    e = _measurement_errors(NoiseSpec(attitude=0.01, seed=4), times)
    np.testing.assert_array_equal(e[:, [0, 1, 2, 3, 4, 5, 9, 10, 11]], 0.0)
    assert (np.abs(e[:, 6:9]) > 0).all() and np.abs(e[:, 6:9]).max() < 5 * 0.01
    e = _measurement_errors(NoiseSpec(position=0.01, seed=4), times)
    np.testing.assert_array_equal(e[:, 3:], 0.0)  # the quaternion is untouched, bit for bit, without attitude noise
    assert (np.abs(e[:, 0:3]) > 0).all()


# --------------------------------------------------------------------------- monitor and reference


@pytest.mark.parametrize(
    "envelope, status, fragment",
    [
        ({"max_sub_rate": 0.2}, "SUB_RATE_RUNAWAY", "rad/s > 0.2"),
        ({"max_angular_rate": 0.01}, "ANGULAR_RATE_RUNAWAY", "|w_0| ="),
    ],
)
def test_monitor_stops_with_the_reason(envelope, status, fragment):
    """The per-step monitor (one evaluation of the plant's sub-aircraft input) names what left the envelope."""

    sc = load_scenario({"base": "large-attitude-error", "name": "tight", "envelope": envelope})
    r = run_simulation(load_assembly("prototype"), sc, duration=1.0)
    assert r.status.name == status and fragment in r.message, r.message
    assert 0.0 < r.sim_time < 1.0
    if status == "SUB_RATE_RUNAWAY":
        i = int(r.message.split("sub-aircraft ")[1].split(":")[0]) - 1
        assert np.linalg.norm(r.log["w_sub"][-1, i]) > 0.1  # the named one was spinning up (a step or two earlier)


@pytest.mark.parametrize("name", ["hover", "independent-6d"])
def test_reference_port_equals_the_trajectory_at_every_time(name):
    """A setpoint is computed once and cached; a moving reference follows time."""
    from pydrake.systems.analysis import Simulator

    traj = load_scenario(name).trajectory
    src = ReferenceSource(traj)
    sim = Simulator(src)
    ctx = sim.get_mutable_context()
    for t in (0.0, 0.3, 2.7, 11.0):
        sim.AdvanceTo(t)
        np.testing.assert_allclose(src.get_output_port(0).Eval(ctx), traj.eval(t), rtol=0, atol=1e-15)
    moving = not np.allclose(traj.eval(0.0), traj.eval(2.7))
    assert moving == (name == "independent-6d")
