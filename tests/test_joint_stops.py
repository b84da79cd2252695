"""The ball joints' stops (``ava_drake.systems.joint_stops``): the couple by hand, its one-sidedness, and the
assembly's angular momentum conserved while quadrotors bounce on their stops."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import cached_run
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Demultiplexer, Multiplexer
from scipy.spatial.transform import Rotation

from ava_drake.errors import AssemblyError
from ava_drake.params import ASSEMBLY_DIR, load_assembly
from ava_drake.scenarios import builtin_scenarios
from ava_drake.systems import JointStops, PayloadDynamics, SubAircraftAttitudeDynamics
from ava_drake.systems.joint_stops import stop_couples

ASM = load_assembly("prototype")
CONE = math.radians(55.0)
K, C = 2000.0, 8.16  # N·m/rad, N·m·s/rad: the prototype's (ava_drake/assemblies/prototype.yaml)


def test_the_prototype_stop_holds_full_px4_torque_within_0_13_degree_and_is_stable_at_the_step():
    s = ASM.subs[0]
    assert (s.stop_stiffness, s.stop_damping) == (K, C)
    # PX4's full roll torque from the motors: 2 x 10 N x 0.225 m = 4.5 N·m, held at 4.5 / 2000 rad = 0.129°
    assert s.torque_scale[0] == pytest.approx(4.5, rel=1e-12)
    assert math.degrees(max(s.torque_scale[:2]) / s.stop_stiffness) < 0.13
    omega = math.sqrt(K / s.inertia[0, 0])  # rad/s, the stop's natural frequency on the roll inertia
    assert omega * ASM.px4.rate_period < 0.7 < math.sqrt(3)  # RK3's imaginary-axis stability limit is √3
    assert C == pytest.approx(2 * 0.7 * math.sqrt(K * s.inertia[0, 0]), abs=0.01)


def test_an_assembly_without_stop_values_gets_the_prototypes_stop_frequency(tmp_path):
    """Stiffness and damping default to the prototype's stop frequency (343 rad/s) and ζ = 0.7 on the
    file's own roll inertia."""
    text = (ASSEMBLY_DIR / "prototype.yaml").read_text()
    keys = ("joint_stop_stiffness", "joint_stop_damping")
    lines = [ln for ln in text.splitlines() if not ln.lstrip().startswith(keys)]
    path = tmp_path / "no_stop_values.yaml"
    path.write_text("\n".join(lines).replace("inertia: [0.017, 0.017, 0.030]", "inertia: [0.034, 0.034, 0.060]"))
    s = load_assembly(str(path)).subs[0]
    assert s.stop_stiffness == pytest.approx(0.034 * 343.0**2)
    assert s.stop_damping == pytest.approx(2 * 0.7 * math.sqrt(s.stop_stiffness * 0.034))


def _one(tilt_deg: float, w_B=(0.0, 0.0, 0.0), w_P=(0.0, 0.0, 0.0), R_WP: np.ndarray | None = None) -> np.ndarray:
    """The couple on one quadrotor tilted about the platform's x axis by ``tilt_deg`` from a platform R_WP."""
    R_WP = np.eye(3) if R_WP is None else R_WP
    R_WB = R_WP @ Rotation.from_rotvec([math.radians(tilt_deg), 0.0, 0.0]).as_matrix()
    cone, k, c = np.array([CONE]), np.array([K]), np.array([C])
    return stop_couples(R_WP, np.array(w_P), R_WB[None], np.array([w_B]), cone, k, c)[0]


def test_inside_the_cone_there_is_no_couple():
    for tilt in (0.0, 30.0, 54.999):
        np.testing.assert_array_equal(_one(tilt, w_B=(5.0, 0.0, 0.0)), 0.0)


def test_past_the_cone_a_spring_returns_the_quadrotor():
    # tilted +60° about x: z_B = (0, -sin 60, cos 60); the returning rotation is about -x, by k (60° - 55°)
    tau = _one(60.0)
    np.testing.assert_allclose(tau, [-K * math.radians(5.0), 0.0, 0.0], atol=1e-12)
    # any platform attitude: the same couple, turned with it
    R = Rotation.from_euler("xyz", [0.4, -0.7, 2.0]).as_matrix()
    np.testing.assert_allclose(_one(60.0, R_WP=R), R @ tau, atol=1e-12)


def test_the_damper_opposes_the_tilt_rate_and_the_contact_never_pulls():
    over = math.radians(1.0)  # 1° past the cone
    # moving further out at 2 rad/s (about +x in the body = +x in the world here): θ̇ = +2
    np.testing.assert_allclose(_one(56.0, w_B=(2.0, 0.0, 0.0)), [-(K * over + C * 2.0), 0.0, 0.0], atol=1e-12)
    # coming back at 0.5 rad/s: the damper takes off C·0.5 (still pushing)
    np.testing.assert_allclose(_one(56.0, w_B=(-0.5, 0.0, 0.0)), [-(K * over - C * 0.5), 0.0, 0.0], atol=1e-12)
    # coming back fast: spring minus damper < 0, and a contact does not pull: zero
    assert K * over - C * 5.0 < 0
    np.testing.assert_array_equal(_one(56.0, w_B=(-5.0, 0.0, 0.0)), 0.0)
    # the platform's rate counts (relative rate): platform and quadrotor turning together: no damping
    np.testing.assert_allclose(_one(56.0, w_B=(2.0, 0.0, 0.0), w_P=(2.0, 0.0, 0.0)), [-K * over, 0, 0], atol=1e-12)


def _bouncing(stiffness_scale: float = 1.0):
    """Payload and three quadrotors with no thrust, no PX4 torque and no gravity torque (gravity acts at the
    COM), the quadrotors spun towards their stops: only the stops' couples act between the bodies."""
    builder = DiagramBuilder()
    x0 = np.zeros(13)
    x0[3] = 1.0
    x0[10:13] = [0.3, -0.2, 0.1]  # rad/s
    payload = builder.AddSystem(PayloadDynamics(ASM, x0))
    n = ASM.n
    mux = builder.AddSystem(Multiplexer([7] * n))
    stops = builder.AddSystem(JointStops(ASM))
    demux = builder.AddSystem(Demultiplexer(3 * n, 3))
    rates = np.array([[12.0, -4.0, 2.0], [-10.0, 8.0, 0.0], [2.0, 14.0, -6.0]])  # rad/s: each hits a stop
    subs = []
    for i in range(n):
        sub = builder.AddSystem(SubAircraftAttitudeDynamics(ASM, i, np.r_[1.0, 0.0, 0.0, 0.0, rates[i]]))
        zero = builder.AddSystem(ConstantVectorSource(np.zeros(3)))
        builder.Connect(zero.get_output_port(), sub.GetInputPort("torque"))
        builder.Connect(sub.GetOutputPort("sub_state"), mux.get_input_port(i))
        builder.Connect(demux.get_output_port(i), sub.GetInputPort("stop_torque"))
        subs.append(sub)
    no_thrust = builder.AddSystem(ConstantVectorSource(np.zeros(n)))
    builder.Connect(no_thrust.get_output_port(), payload.GetInputPort("thrust"))
    builder.Connect(mux.get_output_port(0), payload.GetInputPort("sub_states"))
    builder.Connect(payload.GetOutputPort("payload_state"), stops.GetInputPort("payload_state"))
    builder.Connect(mux.get_output_port(0), stops.GetInputPort("sub_states"))
    builder.Connect(stops.GetOutputPort("platform_stop_torque"), payload.GetInputPort("platform_stop_torque"))
    builder.Connect(stops.GetOutputPort("stop_torque"), demux.get_input_port(0))
    return builder.Build(), payload, subs, stops


def _bounce() -> tuple[float, float, int, float]:
    """(|L0|, the largest drift of L from L0, samples in contact of 400, the peak couple) over 2 s.

    L = R_WP M_t w_WP_P + Σ R_WB_i J_i w_WB_i (world, about the COM), integrated with error-controlled
    RK5 at 1e-12."""
    diagram, payload, subs, stops = _bouncing()
    sim = Simulator(diagram)
    ResetIntegratorFromFlags(sim, "runge_kutta5", 1e-3)
    sim.get_mutable_integrator().set_target_accuracy(1e-12)
    ctx = sim.get_mutable_context()

    def momentum() -> np.ndarray:
        x = payload.GetOutputPort("payload_state").Eval(payload.GetMyContextFromRoot(ctx))
        L = Rotation.from_quat(x[[4, 5, 6, 3]]).as_matrix() @ ASM.M_t @ x[10:13]
        for i, sub in enumerate(subs):
            s = sub.GetOutputPort("sub_state").Eval(sub.GetMyContextFromRoot(ctx))
            L = L + Rotation.from_quat(s[[1, 2, 3, 0]]).as_matrix() @ ASM.subs[i].inertia @ s[4:7]
        return L

    L0 = momentum()
    drift, contact, peak = 0.0, 0, 0.0
    for t in np.arange(1, 401) * 0.005:  # s
        sim.AdvanceTo(t)
        drift = max(drift, float(np.abs(momentum() - L0).max()))
        tau = stops.GetOutputPort("stop_torque").Eval(stops.GetMyContextFromRoot(ctx)).reshape(-1, 3)
        contact += int(tau.any())
        peak = max(peak, float(np.linalg.norm(tau, axis=1).max()))
    return float(np.linalg.norm(L0)), drift, contact, peak


def test_angular_momentum_is_conserved_while_quadrotors_bounce_on_their_stops():
    """The couple is internal: total angular momentum about the COM stays constant (measured drift
    7.2e-15 N·m·s over 2 s; the bound is 1e-8). The bounce is real: the quadrotors hit their stops again
    and again (in contact at 13 of the 400 samples, measured; peak couple 92 N·m)."""
    L0, drift, contact, peak = _bounce()
    assert L0 > 0.1  # N·m·s: a real momentum to conserve (measured 0.305)
    assert contact >= 6 and peak > 10.0, (contact, peak)
    assert drift < 1e-8, drift


def test_the_momentum_check_sees_a_missing_reaction(monkeypatch):
    """Without −τ on the platform (the stop model before issue 13 had none), the same bounce changes the
    total momentum by far more than 1e-8."""
    monkeypatch.setattr(JointStops, "_calc_platform", lambda self, context, output: output.SetFromVector(np.zeros(3)))
    _, drift, contact, _ = _bounce()
    assert contact >= 6
    assert drift > 1e-3, drift  # measured 0.42 N·m·s


@pytest.mark.slow
@pytest.mark.parametrize("scenario", builtin_scenarios())
def test_no_quadrotor_passes_its_cone_by_more_than_a_degree(scenario):
    """Every built-in scenario, on the prototype with the stops on (the default): the stops hold. A run that
    ends early (the prototype cannot survive a loss, README) is checked up to its end."""
    r = cached_run("prototype", scenario)
    assert r.summary["cone_overrun_max_deg"] <= 1.0, (r.summary["cone_overrun_max_deg"], r.message)
    assert r.summary["physical"]


def test_an_assembly_that_cannot_hover_with_margin_is_refused_with_its_numbers():
    """5 N motors (20 N a quadrotor; planned with the 20 % torque reserve 20 (1 − 0.2/√2) = 17.17 N, 51.5 N for
    61.2 N of weight), or joints that leave the COM outside them."""
    weak = {"base": "prototype", "sub_aircraft_defaults": {"thrust_max": 20.0}}
    with pytest.raises(AssemblyError, match=r"sum to 51\.5 N, below 1\.1 x the weight 61\.2 N \(m_t = 6\.24 kg\)"):
        load_assembly(weak)
    lopsided = {"base": "prototype", "sub_aircraft": [
        {"name": "a", "node_id": 1, "position": [0.45, 0.0, 0.0]},
        {"name": "b", "node_id": 2, "position": [0.3, 0.2, 0.0]},
        {"name": "c", "node_id": 3, "position": [0.3, -0.2, 0.0]},
    ]}  # fmt: skip
    with pytest.raises(AssemblyError, match=r"hover wrench is out of reach .*\(control margin at hover unreachable"):
        load_assembly(lopsided)
    # 28 N quadrotors (planned 24.04 N each, 72.1 N for 61.2 N) still hover with margin: the MPC tests' weak assembly
    assert load_assembly({"base": "prototype", "sub_aircraft_defaults": {"thrust_max": 28.0}}).n == 3
    with pytest.raises(AssemblyError, match=r"sum to 61\.8 N"):  # 24 N ones (planned 20.6 N) no longer do
        load_assembly({"base": "prototype", "sub_aircraft_defaults": {"thrust_max": 24.0}})
