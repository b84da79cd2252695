"""``plant="multibody"`` (``diagrams.multibody_plant``): the assembly as a Drake MultibodyPlant in the closed loop.

- The twin: with the joints at the COMs and no damping it describes the reduced plant's physics (eqs. 1-5), so
  the two plant sides fly the same closed loop to integration accuracy (independent-6d; the joint stops and
  the floor in sub-failure).
- What the reduction leaves out, by hand: a joint offset's first effect (a spinning platform tips each
  quadrotor whose COM sits off its joint) and joint damping's (a quadrotor spinning on the platform loses its
  relative rate at c (1/J + 1/M)), then a joint offset in closed loop (linear and odd in the offset).
- Its state in the project's conventions equals Drake's own body kinematics; its forces are the reduced
  plant's inputs; the run loop's envelope checks and ``ava sim --plant multibody`` see it; bad input is
  refused with a message.
"""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np
import pytest
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder

from ava_app.cli import main
from ava_drake.errors import AvaInputError
from ava_drake.params import Assembly, load_assembly
from ava_drake.rotations import quat_to_rotmat, rotmat_to_quat, rpy_to_rotmat
from ava_drake.scenarios import load_scenario
from ava_drake.state import P, Q, V, W, payload_state, sub_state
from diagrams import PLANTS, build_diagram
from diagrams.multibody_plant import AssemblyForces, AssemblyKinematics, add_assembly_multibody_plant
from diagrams.run import ExitStatus, run_simulation, simulator_config

PROTOTYPE = load_assembly("prototype")

# The twin (independent-6d, 10 s, default integrator settings: RK3, fixed steps of 1/512 s). The two plants
# integrate the same physics in different coordinates (quaternion + BallRpyJoint angles and world-frame rates
# vs the reduced plant's quaternions), so they part by the integrators' truncation errors only: measured
# 2.4e-10 m and 1.3e-10 rad (payload), 4e-10 rad (quadrotors) - the defaults are accurate enough for the
# brief's bounds, with a margin of 4e4 x. The bounds stay the brief's: 1e-5 m and 1e-4 rad, max over the log.
TWIN_SCENARIO, TWIN_DURATION = "independent-6d", 10.0  # -, s
TOL_POSITION = 1e-5  # m, |p0_multibody - p0_sim|, the log's AVA COM (for zero offsets: the point at h_c)
TOL_ATTITUDE = 1e-4  # rad, angle of R_simᵀ R_multibody, payload and each quadrotor
# The joint stops (sub-failure): in contact the stops' stiffness (sqrt(k / J_xx) = 343 rad/s, 0.67 rad per
# 1/512 s step) turns the integrators' differences into quadrotor attitude differences of 5.1e-5 rad at the
# default step (payload 4.5e-6 rad, 2.4e-6 m), 2x below TOL_ATTITUDE. Both runs there take steps of 1/1024 s:
# 1.9e-6 rad, 4.7e-7 rad and 4.1e-7 m (26x smaller: integration error, as it must be), a margin of 50x.
STOPS_STEP = 1.0 / 1024.0  # s


def _attitude_difference(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """[...] rad, the angle of Raᵀ Rb from its skew part (acos of the trace cannot resolve below ~1.5e-8 rad)."""
    S = np.einsum("...ji,...jl->...il", Ra, Rb)
    skew = np.stack([S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]], -1)
    return np.arcsin(np.clip(np.linalg.norm(skew, axis=-1) / 2, 0.0, 1.0))


def _differences(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, float]:
    """Max over the logs (same length) of the position (m), payload and quadrotor attitude (rad) differences."""
    assert len(a["t"]) == len(b["t"])
    return {
        "p0": float(np.linalg.norm(a["p0"] - b["p0"], axis=1).max()),
        "R0": float(_attitude_difference(a["R0"], b["R0"]).max()),
        "R_sub": float(_attitude_difference(a["R_sub"], b["R_sub"]).max()),
        "w0": float(np.abs(a["w0"] - b["w0"]).max()),
        "thrust": float(np.abs(a["thrust"] - b["thrust"]).max()),
    }


def _fmt(d: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.2e}" for k, v in d.items())


# --------------------------------------------------------------------------- the twin


def test_multibody_plant_flies_the_reduced_plants_closed_loop() -> None:
    """TLC, prototype, independent-6d, 10 s: plant multibody (zero offsets, no damping) against plant sim."""
    assert PLANTS["multibody"].__name__ == "add_multibody_plant"
    scenario = load_scenario(TWIN_SCENARIO)
    sim = run_simulation(PROTOTYPE, scenario, plant="sim", duration=TWIN_DURATION)
    mb = run_simulation(PROTOTYPE, scenario, plant="multibody", duration=TWIN_DURATION)
    assert sim.ok and mb.ok, (sim.message, mb.message)
    d = _differences(sim.log, mb.log)
    print(f"\ntwin, {TWIN_SCENARIO} {TWIN_DURATION:g} s: max |multibody - sim|: {_fmt(d)}")
    assert d["p0"] < TOL_POSITION, d
    assert d["R0"] < TOL_ATTITUDE, d
    assert d["R_sub"] < TOL_ATTITUDE, d
    # not vacuous: the loop moved (the 1 m circle, attitude sinusoids of 15-30 deg) and the quadrotors tilted
    assert np.ptp(sim.log["p0"][:, 0]) > 1.0 and np.degrees(sim.log["tilt"].max()) > 5.0
    # and the run's summary is the same to its printed digits
    for k in ("pos_rms_m", "pos_max_m", "att_rms_deg", "att_max_deg", "max_tilt_deg"):
        assert mb.summary[k] == pytest.approx(sim.summary[k], rel=1e-6), k


def test_joint_stops_and_the_floor_on_the_multibody_plant() -> None:
    """sub-failure: node 3 stops at 4 s, hangs on its stop, the three-quadrotor AVA cannot hold and hits the floor.

    Both plants at steps of 1/1024 s (STOPS_STEP): the same crash at the same instant, and within the twin's
    bounds while the stops push."""
    scenario = load_scenario("sub-failure")
    config = simulator_config(max_step_size=STOPS_STEP)
    sim = run_simulation(PROTOTYPE, scenario, plant="sim", config=config)
    mb = run_simulation(PROTOTYPE, scenario, plant="multibody", config=config)
    assert sim.status is mb.status is ExitStatus.CRASHED, (sim.message, mb.message)
    assert mb.sim_time == sim.sim_time and mb.message == sim.message
    d = _differences(sim.log, mb.log)
    s, m = sim.summary, mb.summary
    print(
        f"\nsub-failure, steps {STOPS_STEP:g} s: {mb.message}; on the stops {m['stop_contact_s']:.3f} s "
        f"(sim {s['stop_contact_s']:.3f}), peak couple {m['stop_torque_peak_Nm']:.3f} N m "
        f"(sim {s['stop_torque_peak_Nm']:.3f}); max |multibody - sim|: {_fmt(d)}"
    )
    assert s["stop_contact_s"] > 0.3 and s["stop_torque_peak_Nm"] > 10.0  # the stops did work
    assert m["stop_contact_s"] == pytest.approx(s["stop_contact_s"], abs=2 * PROTOTYPE.px4.rate_period)
    assert m["stop_torque_peak_Nm"] == pytest.approx(s["stop_torque_peak_Nm"], rel=1e-3)
    assert d["p0"] < TOL_POSITION, d
    assert d["R0"] < TOL_ATTITUDE, d
    assert d["R_sub"] < TOL_ATTITUDE, d


def test_disturbance_reaches_the_multibody_plant_as_it_reaches_the_reduced_plant() -> None:
    """hover-wind (wind force and torque on the platform, d_i on each quadrotor, sensor noise), 3 s."""
    scenario = load_scenario("hover-wind")
    sim = run_simulation(PROTOTYPE, scenario, plant="sim", duration=3.0)
    mb = run_simulation(PROTOTYPE, scenario, plant="multibody", duration=3.0)
    d = _differences(sim.log, mb.log)
    calm = run_simulation(PROTOTYPE, replace(scenario, disturbance=replace(scenario.disturbance, force_bound=0.0,
                          torque_bound=0.0, sub_bound=0.0)), plant="multibody", duration=3.0)  # fmt: skip
    wind = _differences(mb.log, calm.log)
    print(f"\nhover-wind 3 s: max |multibody - sim|: {_fmt(d)}; the wind's own effect: {_fmt(wind)}")
    assert d["p0"] < TOL_POSITION and d["R0"] < TOL_ATTITUDE and d["R_sub"] < TOL_ATTITUDE, d
    assert wind["p0"] > 1e3 * TOL_POSITION and wind["R_sub"] > 1e2 * TOL_ATTITUDE, wind  # it did blow


# --------------------------------------------------------------------------- state and forces, by hand


def _offset_assembly() -> Assembly:
    """The prototype with joint offsets, headings and damping that differ per quadrotor."""
    subs = tuple(
        replace(s, joint_offset=np.array(off), heading=math.radians(h), joint_damping=c)
        for s, off, h, c in zip(
            PROTOTYPE.subs, ([0.0, 0.0, -0.03], [0.01, -0.02, 0.015], [0.0, 0.0, 0.0]), (0.0, 100.0, -150.0),
            (0.0, 0.01, 0.02), strict=True,
        )
    )  # fmt: skip
    return replace(PROTOTYPE, subs=subs)


def _random_states(asm: Assembly, seed: int = 3) -> tuple[np.ndarray, list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    R_WP = rpy_to_rotmat(rng.uniform(-0.5, 0.5, 3) + [0, 0, 2.0])
    x = payload_state(rng.uniform(-1, 1, 3), rotmat_to_quat(R_WP), rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3))
    subs = []
    for k, s in enumerate(asm.subs):
        R = R_WP @ rpy_to_rotmat([*rng.uniform(-0.6, 0.6, 2), s.heading + rng.uniform(-0.3, 0.3)])
        q = rotmat_to_quat(R) * (-1.0 if k == 1 else 1.0)  # one with w < 0: the sign must survive
        subs.append(sub_state(q, rng.uniform(-2, 2, 3)))
    return x, subs


def test_state_in_the_projects_conventions_is_drakes_body_kinematics() -> None:
    """set_state then AssemblyKinematics returns the states given, and they are Drake's own poses and velocities."""
    asm = _offset_assembly()
    builder = DiagramBuilder()
    mb = add_assembly_multibody_plant(builder, asm)
    kin = builder.AddSystem(AssemblyKinematics(mb))
    builder.Connect(mb.plant.get_state_output_port(), kin.GetInputPort("multibody_state"))
    diagram = builder.Build()
    root = diagram.CreateDefaultContext()
    pc, kc = mb.plant.GetMyMutableContextFromRoot(root), kin.GetMyContextFromRoot(root)
    x, subs = _random_states(asm)
    mb.set_state(pc, x, subs)

    x_out = kin.GetOutputPort("payload_state").Eval(kc)
    s_out = kin.GetOutputPort("sub_states").Eval(kc).reshape(asm.n, 7)
    np.testing.assert_allclose(x_out, x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(s_out, np.array(subs), rtol=0, atol=1e-12)  # q_WB with its sign, and w_WB_B

    # Drake's own: the platform point at h_c, each body's pose and velocity, the joint where the offset puts it
    X_WP = mb.payload.EvalPoseInWorld(pc)
    V_WP = mb.payload.EvalSpatialVelocityInWorld(pc)
    r_W = X_WP.rotation().matrix() @ asm.h_c
    np.testing.assert_allclose(X_WP.translation() + r_W, x[P], rtol=0, atol=1e-12)
    np.testing.assert_allclose(V_WP.Shift(r_W).translational(), x[V], rtol=0, atol=1e-12)
    np.testing.assert_allclose(X_WP.rotation().matrix(), quat_to_rotmat(x[Q]), rtol=0, atol=1e-12)
    for i, (body, s) in enumerate(zip(mb.bodies, asm.subs, strict=True)):
        X_WB = body.EvalPoseInWorld(pc)
        R_WB = X_WB.rotation().matrix()
        np.testing.assert_allclose(R_WB, quat_to_rotmat(subs[i][0:4]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(R_WB.T @ body.EvalSpatialVelocityInWorld(pc).rotational(), subs[i][4:7], atol=1e-12)
        joint_W = X_WP.translation() + X_WP.rotation().matrix() @ s.h_P  # the joint centre, from the platform
        np.testing.assert_allclose(X_WB.translation() + R_WB @ s.joint_offset, joint_W, rtol=0, atol=1e-12)


def test_forces_are_the_reduced_plants_inputs_in_world() -> None:
    """AssemblyForces on fixed inputs: thrust along +z_B, torque and J d_i in world, stops' reaction, wind at h_c."""
    asm = _offset_assembly()
    builder = DiagramBuilder()
    mb = add_assembly_multibody_plant(builder, asm)
    forces = builder.AddSystem(AssemblyForces(mb))
    diagram = builder.Build()
    ctx = forces.GetMyContextFromRoot(diagram.CreateDefaultContext())
    x, subs = _random_states(asm)
    rng = np.random.default_rng(5)
    T, tau, stop, d0, ds = (rng.uniform(1, 20, 3), rng.uniform(-1, 1, 9), rng.uniform(-2, 2, 9),
                            rng.uniform(-5, 5, 6), rng.uniform(-3, 3, 9))  # fmt: skip
    for name, v in (("payload_state", x), ("sub_states", np.concatenate(subs)), ("thrust", T), ("torque", tau),
                    ("stop_torque", stop), ("disturbance_wrench", d0), ("sub_disturbance", ds)):  # fmt: skip
        forces.GetInputPort(name).FixValue(ctx, v)
    out = forces.GetOutputPort("spatial_forces").Eval(ctx)
    assert len(out) == asm.n + 1
    for i, (f, s) in enumerate(zip(out[: asm.n], asm.subs, strict=True)):
        R = quat_to_rotmat(subs[i][0:4])
        assert f.body_index == mb.bodies[i].index()
        np.testing.assert_array_equal(f.p_BoBq_B, np.zeros(3))  # at the COM
        np.testing.assert_allclose(f.F_Bq_W.translational(), T[i] * R[:, 2], rtol=0, atol=1e-12)
        tau_W = R @ (tau[3 * i : 3 * i + 3] + s.inertia @ ds[3 * i : 3 * i + 3]) + stop[3 * i : 3 * i + 3]
        np.testing.assert_allclose(f.F_Bq_W.rotational(), tau_W, rtol=0, atol=1e-12)
    p = out[-1]
    assert p.body_index == mb.payload.index()
    np.testing.assert_allclose(p.p_BoBq_B, asm.h_c, rtol=0, atol=0)  # the wind acts at the nominal AVA COM
    np.testing.assert_allclose(p.F_Bq_W.translational(), d0[0:3], rtol=0, atol=1e-12)
    platform = quat_to_rotmat(x[Q]) @ d0[3:6] - stop.reshape(3, 3).sum(axis=0)
    np.testing.assert_allclose(p.F_Bq_W.rotational(), platform, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- what the reduction leaves out, by hand


def _free_assembly(asm: Assembly) -> tuple:
    """The MultibodyPlant of ``asm`` with its kinematics and nothing applied: (diagram, plant assembly, kinematics)."""
    builder = DiagramBuilder()
    mb = add_assembly_multibody_plant(builder, asm)
    kin = builder.AddSystem(AssemblyKinematics(mb))
    builder.Connect(mb.plant.get_state_output_port(), kin.GetInputPort("multibody_state"))
    return builder.Build(), mb, kin


@pytest.mark.parametrize("d", [0.02, -0.02, 0.0])
def test_joint_offset_tips_a_quadrotor_on_a_spinning_platform(d: float) -> None:
    """Zero g, no thrust: the platform spins at Ω about its normal with the quadrotors; joint at [0, 0, -d] (body).

    A quadrotor whose COM sits d above its joint (d > 0; the joint below the COM) feels the centripetal
    acceleration -Ω² r e_r of its joint at its COM, so it starts to tip outward, about e_φ = e3 × e_r:
    (J_xx + m d²) θ̈ = m d Ω² r (J_xx = J_yy, so about any horizontal axis). At t = 0 nothing else acts: the
    star is symmetric (the platform's joint forces cancel, it keeps spinning uniformly about the AVA COM, which
    stays put), ω ∥ e3 is principal for every body, and the relative rates are zero. With the joint above the
    COM (d < 0) it tips inward; at the COM (d = 0, the paper's reduction) not at all."""
    Omega = 3.0  # rad/s
    subs = tuple(replace(s, joint_offset=np.array([0.0, 0.0, -d])) for s in PROTOTYPE.subs)
    asm = replace(PROTOTYPE, gravity=0.0, subs=subs)
    assert np.allclose(asm.h_c, 0.0, atol=1e-6) and all(s.heading == 0.0 for s in asm.subs)
    diagram, mb, _ = _free_assembly(asm)
    root = diagram.CreateDefaultContext()
    pc = mb.plant.GetMyMutableContextFromRoot(root)
    w = np.array([0.0, 0.0, Omega])
    mb.set_state(pc, payload_state(np.zeros(3), [1, 0, 0, 0], np.zeros(3), w), [sub_state([1, 0, 0, 0], w)] * asm.n)
    vdot = mb.plant.EvalTimeDerivatives(pc).CopyToVector()[mb.plant.num_positions() :]
    fv = mb.floating_joint.velocity_start()
    np.testing.assert_allclose(vdot[fv : fv + 6], 0.0, atol=1e-12)  # the platform: no angular or linear acceleration
    for joint, s in zip(mb.joints, asm.subs, strict=True):
        r = float(np.linalg.norm(s.h_P[0:2]))
        e_r = np.array([*s.h_P[0:2] / r, 0.0])
        e_phi = np.cross([0.0, 0.0, 1.0], e_r)
        theta_ddot = s.mass * d * Omega**2 * r / (s.inertia[0, 0] + s.mass * d**2)  # rad/s²
        got = vdot[joint.velocity_start() : joint.velocity_start() + 3]  # d/dt w_FM_F; F ∥ payload frame here
        print(f"\nd = {d:+g} m, {s.name}: expected {theta_ddot:.6f} rad/s² about e_phi, got {got.round(9).tolist()}")
        np.testing.assert_allclose(got, theta_ddot * e_phi, rtol=0, atol=1e-10 + 1e-9 * abs(theta_ddot))
    if d > 0:
        assert theta_ddot > 7.0  # 7.258 rad/s² for 2 cm: outward


def test_joint_damping_couples_a_spinning_quadrotor_to_the_platform() -> None:
    """Zero g, no thrust: quadrotor 1 spins at ω0 about its z (the platform normal), the platform at rest.

    Only quadrotor 1's joint is damped (c); the others' joints sit at their COMs without damping, so they only
    carry their masses. Then about z, two bodies: the quadrotor (J = J_zz) and the platform with every
    quadrotor as a point mass at its joint (M = M_t,zz about the AVA COM), coupled by the torque −c ω_rel. So
    ω_rel = ω0 e^(−λ t) with λ = c (1/J + 1/M), and the platform takes up J ω0 (1 − e^(−λ t)) / (J + M)
    (angular momentum conserved). Integrated with error-controlled RK5 at accuracy 1e-10: agreement to 1e-7
    relative (measured 2e-15)."""
    c, omega0 = 0.01, 5.0  # N m s/rad, rad/s
    subs = (replace(PROTOTYPE.subs[0], joint_damping=c), *PROTOTYPE.subs[1:])
    asm = replace(PROTOTYPE, gravity=0.0, subs=subs)
    J, M = asm.subs[0].inertia[2, 2], asm.M_t[2, 2]
    assert abs(asm.M_t[0, 2]) + abs(asm.M_t[1, 2]) < 1e-12  # z is principal: the spin stays about it
    lam = c * (1.0 / J + 1.0 / M)  # 1/s
    diagram, mb, kin = _free_assembly(asm)
    sim = Simulator(diagram)
    pc = mb.plant.GetMyMutableContextFromRoot(sim.get_mutable_context())
    level = [1.0, 0.0, 0.0, 0.0]
    spin = [sub_state(level, [0.0, 0.0, omega0])] + [sub_state(level, np.zeros(3))] * (asm.n - 1)
    mb.set_state(pc, payload_state([0.0, 0.0, 1.0], level, np.zeros(3), np.zeros(3)), spin)
    ResetIntegratorFromFlags(sim, "runge_kutta5", 1.0 / 64).set_target_accuracy(1e-10)
    sim.Initialize()
    worst = 0.0
    for t in (0.5, 1.0, 2.0, 4.0):  # s
        sim.AdvanceTo(t)
        kc = kin.GetMyContextFromRoot(sim.get_context())
        w_P = kin.GetOutputPort("payload_state").Eval(kc)[W]
        w_B = kin.GetOutputPort("sub_states").Eval(kc)[4:7]
        rel, plat = w_B[2] - w_P[2], w_P[2]
        e = math.exp(-lam * t)
        worst = max(worst, abs(rel / (omega0 * e) - 1), abs(plat / (J * omega0 * (1 - e) / (J + M)) - 1))
        np.testing.assert_allclose(rel, omega0 * e, rtol=1e-7)
        np.testing.assert_allclose(plat, J * omega0 * (1 - e) / (J + M), rtol=1e-7)
        np.testing.assert_allclose([*w_P[0:2], *w_B[0:2]], 0.0, atol=1e-9)  # nothing else turns
    print(f"\ndamping c = {c} N m s/rad: lambda = {lam:.5f} 1/s; worst relative error {worst:.1e}")
    assert lam * 4.0 > 1.0  # the rate fell by more than e over the run: the damping did its work


# slow: four closed-loop runs of 10 s, ~15 s.
@pytest.mark.slow
def test_joint_offset_in_closed_loop_is_first_order_in_the_offset() -> None:
    """independent-6d, 10 s: the joints 1 and 2 cm below the COMs, and 2 cm above, against the joints at the COMs.

    The offset enters the dynamics first through m d (the lever of each quadrotor's inertial and gravity forces
    about its joint), then through m d² (its inertia about the joint). So for small d the log's departure from
    the d = 0 run is linear and odd in d: twice as large at 2 cm as at 1 cm, and the opposite at −2 cm.
    Measured: the largest position departure 2.80e-4 m at 1 cm, 5.62e-4 m at 2 cm (ratio 2.01; 56 x the twin
    tolerance) and 5.51e-4 m at 2 cm above; the payload attitude 8.6e-5 / 1.74e-4 rad at 1 / 2 cm (1.7 x the
    twin tolerance); the sum of the ±2 cm departures (the part even in d) 2.9e-5 m, 5 % of either."""
    scenario = load_scenario(TWIN_SCENARIO)

    def fly(d: float) -> dict[str, np.ndarray]:
        r = run_simulation(
            PROTOTYPE, scenario, plant="multibody", duration=TWIN_DURATION, plant_options={"joint_offset": [0, 0, -d]}
        )
        assert r.ok, r.message
        return r.log

    base, below1, below2, above2 = fly(0.0), fly(0.01), fly(0.02), fly(-0.02)
    dp1, dp2, dp_above = (log["p0"] - base["p0"] for log in (below1, below2, above2))
    dR1, dR2 = (_attitude_difference(base["R0"], log["R0"]).max() for log in (below1, below2))
    m1, m2, m_above = (float(np.linalg.norm(v, axis=1).max()) for v in (dp1, dp2, dp_above))
    even = float(np.linalg.norm(dp2 + dp_above, axis=1).max())
    print(
        f"\njoint offset, {TWIN_SCENARIO}: max |dp| 1 cm below {m1:.3e} m, 2 cm below {m2:.3e} m, 2 cm above "
        f"{m_above:.3e} m, even part {even:.3e} m; max payload attitude change {dR1:.3e} / {dR2:.3e} rad"
    )
    assert m2 > 10 * TOL_POSITION and dR2 > TOL_ATTITUDE  # beyond the twin's bounds (and 1e6 x its agreement)
    assert m2 / m1 == pytest.approx(2.0, rel=0.05)  # linear
    assert dR2 / dR1 == pytest.approx(2.0, rel=0.05)
    assert m_above == pytest.approx(m2, rel=0.1)  # odd: as large the other way ...
    assert even < 0.1 * m2  # ... and opposite


# --------------------------------------------------------------------------- the run loop, the CLI, bad input


@pytest.mark.parametrize(
    ("envelope", "status"),
    [({"max_position_error": 0.2}, ExitStatus.POSITION_RUNAWAY), ({"max_sub_rate": 0.05}, ExitStatus.SUB_RATE_RUNAWAY)],
)
def test_run_loops_envelope_checks_see_the_multibody_plant(envelope: dict, status: ExitStatus) -> None:
    """hover starts 0.245 m off, and the quadrotors turn at once: both plants stop at the same step, same reason."""
    scenario = load_scenario({"base": "hover", "name": "hover-tight", "envelope": envelope})
    sim = run_simulation(PROTOTYPE, scenario, plant="sim", duration=1.0)
    mb = run_simulation(PROTOTYPE, scenario, plant="multibody", duration=1.0)
    assert sim.status is mb.status is status, (sim.message, mb.message)
    assert mb.message == sim.message and 0.0 < mb.sim_time < 1.0


def test_ava_sim_plant_multibody_prints_the_reduced_plants_summary(monkeypatch, capsys, tmp_path) -> None:
    """``ava sim --plant multibody``: the same summary as ``--plant sim`` (hover, 2 s), the header naming the plant."""

    monkeypatch.chdir(tmp_path)
    out = {}
    for plant in ("sim", "multibody"):
        capsys.readouterr()
        assert main(["sim", "--plant", plant, "--duration", "2", "--quiet"]) == 0
        out[plant] = capsys.readouterr().out.splitlines()
    assert out["sim"][0] == "prototype / hover / tlc: completed 2.00 s"
    assert out["multibody"][0] == "prototype / hover / tlc / plant multibody: completed 2.00 s"
    timing = re.compile(r"^\s+(simulated / wall time|real-time factor)")
    rows = {p: [line for line in lines[1:] if not timing.match(line)] for p, lines in out.items()}
    assert len(rows["sim"]) >= 10 and rows["multibody"] == rows["sim"]


_BAD = "plant 'multibody': option "
_OFFSET, _DAMPING = "must be 3 finite numbers (m, body FLU)", "must be a finite number >= 0 (N m s/rad)"


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (
            {"joint_ofset": [0, 0, -0.02]},
            "plant 'multibody': unknown option(s) ['joint_ofset']; it takes joint_damping, joint_offset",
        ),
        ({"joint_offset": [0, -0.02]}, f"{_BAD}joint_offset = [0, -0.02] {_OFFSET}"),
        ({"joint_offset": "2 cm"}, f"{_BAD}joint_offset = '2 cm' {_OFFSET}"),
        ({"joint_offset": [0, 0, float("inf")]}, f"{_BAD}joint_offset = [0, 0, inf] {_OFFSET}"),
        ({"joint_damping": -0.1}, f"{_BAD}joint_damping = -0.1 {_DAMPING}"),
        ({"joint_damping": float("nan")}, f"{_BAD}joint_damping = nan {_DAMPING}"),
        ({"joint_damping": True}, f"{_BAD}joint_damping = True {_DAMPING}"),
    ],
)
def test_bad_plant_options_are_refused(options: dict, message: str) -> None:
    with pytest.raises(AvaInputError) as err:
        build_diagram(PROTOTYPE, load_scenario("hover"), plant="multibody", plant_options=options)
    assert str(err.value) == message


def test_a_scenario_that_starts_moving_is_refused() -> None:
    scenario = load_scenario({"base": "hover", "name": "hover-moving", "initial": {"velocity": [0.5, 0.0, 0.0]}})
    with pytest.raises(AvaInputError) as err:
        build_diagram(PROTOTYPE, scenario, plant="multibody")
    assert str(err.value) == (
        "plant 'multibody' starts at rest (a MultibodyPlant keeps no default velocities): scenario 'hover-moving' "
        "gives initial velocity [0.5, 0.0, 0.0] m/s and angular velocity [0.0, 0.0, 0.0] rad/s; fly it with plant 'sim'"
    )


def test_plant_options_reach_the_multibody_plant() -> None:
    """plant_options override the assembly's joint_offset and joint_damping in the plant that is built."""
    ava = build_diagram(
        PROTOTYPE, load_scenario("hover"), plant="multibody", plant_options={"joint_offset": [0, 0, -0.02],
                                                                             "joint_damping": 0.05}
    )  # fmt: skip
    mb = ava.plant.systems["multibody"]
    assert ava.plant.systems["plant"] is mb.plant and mb.plant.time_step() == 0.0
    root = ava.diagram.CreateDefaultContext()
    pc = mb.plant.GetMyContextFromRoot(root)
    for joint, body in zip(mb.joints, mb.bodies, strict=True):
        assert joint.GetDampingVector(pc).tolist() == [0.05] * 3
        X_BM = joint.frame_on_child().GetFixedPoseInBodyFrame()
        assert X_BM.translation().tolist() == [0.0, 0.0, -0.02] and joint.child_body() is body
    # the default Context starts where the scenario does: at the AVA COM, level quadrotors, at rest
    x = ava.plant.payload_state.Eval(ava.plant.systems["kinematics"].GetMyContextFromRoot(root))
    np.testing.assert_allclose(x, load_scenario("hover").initial_payload_state(), rtol=0, atol=1e-15)
