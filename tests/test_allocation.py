"""Bounded allocation (issue #7): within thrust limits and joint cones, N⁺ as fallback;
reallocation after losing a sub-aircraft."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ASSEMBLIES

from ava_drake.limits import control_margin, thrust_polytope, tilt_from_normal
from ava_drake.metrics import tracking_errors
from ava_drake.params import load_assembly
from ava_drake.reliability import tolerated_failures
from ava_drake.rotations import rotmat_to_quat, rpy_to_rotmat
from ava_drake.scenarios import load_scenario
from ava_drake.state import payload_state, sub_state
from ava_drake.systems import PayloadDynamics
from ava_drake.systems.allocator import (
    BoundedAllocator,
    PseudoInverseAllocator,
    apply_held,
    held_wrench,
    thrust_vectors_to_setpoints,
)
from ava_drake.systems.faults import SafeModeReference
from diagrams import ExitStatus, run_simulation

ASM = load_assembly("prototype")


def inside(asm, Y, tol=1e-3, avail=None):
    """Within the true limits: |Y_i| <= T_max, tilt from the platform normal <= the joint cone, Y_z >= T_min
    (for each available sub-aircraft)."""
    T = np.linalg.norm(Y, axis=1)
    tilt = tilt_from_normal(Y)
    for i, s in enumerate(asm.subs):
        if avail is not None and avail[i] < 0.5:
            continue
        assert T[i] <= s.thrust_max + tol, (i, Y[i])
        assert tilt[i] <= s.cone_half_angle + 1e-6, (i, np.degrees(tilt[i]))
        assert Y[i, 2] >= s.thrust_min - tol


def test_polytope_is_inscribed():
    P = thrust_polytope(40.0, np.radians(55.0))
    rng = np.random.default_rng(0)
    pts = rng.uniform(-45, 45, size=(20000, 3))
    inner = pts[np.all(pts @ P[:, :3].T <= P[:, 3], axis=1)]
    assert len(inner) > 1000
    assert np.linalg.norm(inner, axis=1).max() <= 40.0 + 1e-9
    assert np.degrees(tilt_from_normal(inner)).max() <= 55.0 + 1e-9


def test_feasible_wrench_is_met_exactly_inside_the_limits():
    alloc = BoundedAllocator(ASM)
    rng = np.random.default_rng(1)
    for _ in range(20):
        u = np.array([*rng.normal(0, 8, 2), ASM.m_t * ASM.gravity + rng.normal(0, 5), *rng.normal(0, 1, 3)])
        res = alloc.solve(u)
        np.testing.assert_allclose(ASM.N @ res.Y.ravel(), u, atol=2e-3)
        inside(ASM, res.Y)
        assert not res.fallback and res.status == "solved"


def test_infeasible_wrench_stays_inside_the_limits_where_pinv_does_not():
    alloc = BoundedAllocator(ASM)
    for u in (np.array([95.0, 0, 61.2, 0, 0, 0]), np.array([0, 0, 125.0, 0, 0, 0]), np.array([0, 0, 61.2, 20, 0, 0])):
        res = alloc.solve(u)
        inside(ASM, res.Y)
        Yp = (ASM.N_pinv @ u).reshape(3, 3)
        assert np.any(np.linalg.norm(Yp, axis=1) > 40.0) or np.any(np.degrees(tilt_from_normal(Yp)) > 55.0)
        assert not res.fallback


def test_solver_failure_falls_back_to_pinv_and_is_counted():
    alloc = BoundedAllocator(ASM, max_iter=1)
    u = np.array([95.0, 0, 61.2, 0, 0, 0])  # N⁺ u leaves the limits, so the start (N⁺ u) is not the answer
    res = alloc.solve(u)
    assert res.fallback and res.status_value == 7  # osqp.SolverStatus.OSQP_MAX_ITER_REACHED
    np.testing.assert_allclose(res.Y.ravel(), ASM.N_pinv @ u, atol=1e-12)


def test_lost_sub_aircraft_carries_nothing_and_the_rest_reallocate():
    hex6 = load_assembly(str(ASSEMBLIES / "hex6.yaml"))
    alloc = BoundedAllocator(hex6)
    avail = np.ones(6)
    avail[2] = 0.0
    u = np.array([3.0, -2.0, hex6.m_t * hex6.gravity, 0.5, -0.3, 0.2])
    Y = alloc.allocate_vectors(u, avail)
    np.testing.assert_allclose(Y[2], 0.0, atol=1e-4)  # OSQP's eps = 1e-5 on a bound row
    np.testing.assert_allclose(hex6.N @ Y.ravel(), u, atol=2e-3)


@pytest.mark.slow
def test_aggressive_manoeuvre_pinv_presses_the_stops_and_completes_bounded_never_touches_them():
    """aggressive-6d: N⁺ asks for tilts past 55°. With the joint stops as physics (a couple on quadrotor and
    platform, issue 13) it presses them and completes; the bounded allocator keeps every quadrotor inside its
    cone and thrust limits, and tracks the position worse. (With the old stop model, the thrust direction
    moved onto the cone and no reaction on the platform, N⁺ ran away at 21.4 s with 174° of tilt.)"""
    sc = load_scenario("aggressive-6d")
    pinv = run_simulation(ASM, sc, "tlc", allocator="pinv")
    bounded = run_simulation(ASM, sc, "tlc", allocator="bounded")
    assert pinv.status is ExitStatus.COMPLETE, pinv.message
    assert pinv.summary["cone_violation_samples"] > 500  # samples x vehicles on a stop: measured 1738
    assert pinv.summary["stop_contact_s"] > 1.0  # measured 2.08 s
    assert 1.0 < pinv.summary["stop_torque_peak_Nm"] < 10.0  # measured 3.3 N·m
    assert pinv.summary["cone_overrun_max_deg"] < 0.5 and pinv.summary["physical"]  # measured 0.037°
    assert pinv.summary["thrust_saturation_samples"] == 0
    e_p, e_R = tracking_errors(pinv.log)
    assert np.sqrt(np.mean(e_p**2)) < 0.12 and e_R.max() < 7.0  # measured 0.056 m, 3.3°
    assert bounded.status is ExitStatus.COMPLETE, bounded.message
    assert bounded.summary["cone_violation_samples"] == 0 and bounded.summary["stop_contact_s"] == 0.0
    assert bounded.summary["thrust_saturation_samples"] == 0
    assert bounded.summary["max_tilt_deg"] < 55.0
    e_pb, e_Rb = tracking_errors(bounded.log)
    assert np.sqrt(np.mean(e_pb**2)) < 0.7 and e_Rb.max() < 1.5  # measured 0.346 m, 0.75 deg
    assert np.sqrt(np.mean(e_pb**2)) > 3 * np.sqrt(np.mean(e_p**2))  # the bounded allocator tracks worse here
    assert bounded.allocation_fallbacks == 0


def test_control_margin_sees_what_rank_misses():
    """rank(N) = 6 after a loss is not enough: the planar square (quad4-ft) keeps rank 6 but cannot even hover
    within its limits once a corner is lost (its COM sits on the edge of the triangle left); the tetrahedron
    (tetra4, planning with a 15 % torque reserve) keeps a margin of 8.9 % of its weight in every direction after
    losing any one vehicle. Margins within the planned thrust limits (measured: 0.426 and 0.653 with all four)."""

    square = load_assembly(str(ASSEMBLIES / "quad4-ft.yaml"))
    tetra = load_assembly(str(ASSEMBLIES / "tetra4.yaml"))
    for asm in (square, tetra):
        assert control_margin(asm).min() > 0.4  # all vehicles: hover with plenty to spare
    for i in range(4):
        lost = np.where(np.arange(4) == i, 0.0, 1.0)
        assert control_margin(square, lost).min() < 0.0
        assert control_margin(tetra, lost).min() > 0.08
    assert tolerated_failures(square, "rank") == 1 and tolerated_failures(square) == 0
    assert tolerated_failures(tetra) == 1
    # a margin is a real capability: push the hover wrench by the margin along +tau_x and the QP meets it
    lost = np.array([1.0, 1.0, 0.0, 1.0])
    m = control_margin(tetra, lost)
    W, ell = tetra.m_t * tetra.gravity, np.mean(np.linalg.norm(tetra.l_P, axis=1))
    u = np.array([0.0, 0.0, W, 0.9 * m[6] * W * ell, 0.0, 0.0])
    Y = BoundedAllocator(tetra, cone_margin=0.0, torque_priority=1.0).allocate_vectors(u, lost)
    np.testing.assert_allclose(tetra.N @ Y.ravel(), u, atol=2e-3)
    inside(tetra, Y, avail=lost)


@pytest.fixture(scope="module")
def tetra_failure_runs():
    """tetra4 loses node 3 at 4 s (seen 0.1 s later), ball joints stopping at their cones: every allocator,
    with and without reallocation."""
    asm = load_assembly(str(ASSEMBLIES / "tetra4.yaml"))
    runs = {}
    for alloc, realloc in (("bounded", True), ("bounded", False), ("pinv", True), ("pinv", False)):
        sc = load_scenario({"base": "sub-failure", "reallocate": realloc})
        runs[alloc, realloc] = run_simulation(asm, sc, "tlc", allocator=alloc)
    return runs


def _after_the_loss(r) -> tuple[float, float, float, float]:  # noqa: ANN001
    """Largest position (m) and attitude (deg) errors from the loss at 4 s, and from 12 s."""
    t = r.log["t"]
    e_p, e_R = tracking_errors(r.log)
    after, late = t >= 4.0, t >= 12.0
    return e_p[after].max(), e_R[after].max(), e_p[late].max(), e_R[late].max()


@pytest.mark.slow
def test_losing_one_of_four_bounded_reallocation_recovers(tetra_failure_runs):
    """Measured (benchmarks/conclusions.py): completes, 0.70 m and 15.1 deg at most over the run, then small
    errors from 12 s; it never touches a stop, and its PX4s clip their motors for 0.02 s. The allocation falls
    back to N⁺ (OSQP not solved) at 4 logged samples."""
    r = tetra_failure_runs["bounded", True]
    assert r.status is ExitStatus.COMPLETE, r.message
    p_after, R_after, p_late, R_late = _after_the_loss(r)
    assert p_after < 1.2 and R_after < 25.0
    assert p_late < 0.1 and R_late < 0.2
    assert r.summary["thrust_saturation_samples"] == 0  # the dead vehicle's zero command is not counted
    assert r.summary["max_tilt_deg"] < 56.0  # the stops hold PX4's overshoot of the 53 deg allocation (54.6)
    assert r.allocation_fallbacks <= 10  # measured 4
    assert r.summary["motor_clip_s"] < 0.2  # measured 0.02 s


@pytest.mark.slow
def test_losing_one_of_four_pinv_falls_against_its_motors(tetra_failure_runs):
    """With the motors and PX4's allocation N⁺ (which plans without limits) no longer recovers: after the loss it
    asks the three left for thrusts past their planned limits, their PX4s clip the motors for about 2 s (the
    torque setpoint not met) and the platform rolls over onto the floor (measured: CRASHED at 6.28 s, 1.96 s
    on the stops, 0.26 deg past the cone, motors clipped 2.01 s). Before the motors it completed on its stops
    (0.48 m, 24.4 deg); the bounded allocator, planning inside the limits, completes (above)."""
    r = tetra_failure_runs["pinv", True]
    assert r.status is ExitStatus.CRASHED, r.message
    assert 5.5 < r.sim_time < 7.0
    assert r.summary["motor_clip_s"] > 1.0 and r.summary["physical"]
    assert r.summary["motor_clip_s"] > 20 * tetra_failure_runs["bounded", True].summary["motor_clip_s"]


@pytest.mark.slow
@pytest.mark.parametrize(
    "case", [("bounded", False), ("pinv", False)], ids=["bounded-no-reallocation", "pinv-no-reallocation"]
)
def test_losing_one_of_four_without_reallocation_falls(tetra_failure_runs, case):
    """Without reallocation the allocator keeps asking the dead vehicle for a quarter of the wrench: the
    platform rolls over and hits the floor (measured: CRASHED at 5.28 s and 5.44 s, 3.1 m/s), against 0.9 m
    at most with reallocation."""
    r = tetra_failure_runs[case]
    assert r.status is ExitStatus.CRASHED, r.message
    assert 4.5 < r.sim_time < 7.0
    assert np.isfinite(r.log["p0"]).all() and r.log["p0"][:, 2].min() > 0.0


@pytest.mark.slow
def test_three_losing_one_cannot_hover_and_stops_with_a_reason():
    """prototype loses node 3: rank(N) = 5 and the safe mode latches at 4.1 s. No allocation can hold it: the
    torque about the line through the two remaining joints is h·F·n (h = 0.225 m from the COM), and every thrust
    inside a 55 deg cone has F·n >= |F| cos 55 deg > 0, so the rate about that line grows while any thrust is on
    (the paper's Remark 8: n = 3 tolerates no failure). The stops' couples (internal torques) make it jerk at
    each impact, so it grows at almost every sample rather than every one. The platform rolls over and the run
    ends CRASHED on the floor, a named status, no NaN."""
    r = run_simulation(ASM, load_scenario("sub-failure"), "tlc")
    safe = r.ava.diagram.GetSubsystemByName("safe_mode")
    assert 4.1 <= safe.engaged_at <= 4.1 + ASM.tlc.period + 1e-9  # failure at 4 s + 0.1 s detection
    assert r.status is ExitStatus.CRASHED, r.message  # measured at 4.91 s, 6.9 m/s
    assert 4.5 < r.sim_time < 6.0 and np.isfinite(r.log["w0"]).all()
    keep = [i for i, s in enumerate(ASM.subs) if s.node_id != 3]
    a = ASM.l_P[keep[1]] - ASM.l_P[keep[0]]
    a /= np.linalg.norm(a)
    h = np.linalg.norm(np.cross(a, ASM.l_P[keep[0]]))
    assert abs(h - 0.225) < 1e-3
    w_a = r.log["w0"] @ a
    after = r.log["t"] >= 4.0
    dw = np.diff(w_a[after]) * np.sign(w_a[-1])
    assert np.mean(dw > 0.0) > 0.95  # it grows at almost every sample: measured 98.9 % (the rest: stop impacts)
    assert abs(w_a[-1]) > 5.0  # rad/s about that line when it hits the floor: measured 9.2
    # the safe mode's reference (SafeModeReference): from the first TLC tick after detection at 4.1 s (the tick
    # 525/128 = 4.1015625 s) it holds the measured x, y and heading of that instant, descends at 0.3 m/s from
    # the measured height, level, at rest otherwise
    t, L = r.log["t"], r.log
    t_e = safe.engaged_at
    k = int(np.argmin(np.abs(t - t_e)))
    assert abs(t[k] - t_e) < 1e-9
    before, on = t < 4.1, t > t_e + 1e-9
    np.testing.assert_allclose(L["p0_ref"][before], np.tile([0.0, 0.0, 1.5], (before.sum(), 1)), atol=1e-12)
    np.testing.assert_allclose(L["p0_ref"][on][:, :2], np.tile(L["p0"][k, :2], (on.sum(), 1)), atol=1e-12)
    np.testing.assert_allclose(L["p0_ref"][on][:, 2], L["p0"][k, 2] - 0.3 * (t[on] - t_e), atol=1e-9)
    np.testing.assert_allclose(L["v0_ref"][on], np.tile([0.0, 0.0, -0.3], (on.sum(), 1)), atol=1e-12)
    np.testing.assert_allclose(L["w0_ref"][on], 0.0, atol=1e-12)
    yaw = np.arctan2(L["R0"][k][1, 0], L["R0"][k][0, 0])
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(L["R0_ref"][on], np.tile(Rz, (on.sum(), 1, 1)), atol=1e-9)
    drop = L["p0_ref"][k + 1, 2] - L["p0_ref"][-1, 2]
    assert drop > 0.2  # measured 0.279 m: the reference does go down before the run stops


def test_the_plant_reports_tilt_and_joint_limit():
    """PayloadDynamics' joint_tilt / joint_at_limit ports: sub 1 tilted 60 deg about x (past the 55 deg cone),
    sub 2 30 deg about y, sub 3 level; the platform itself rolled 10 deg (tilts are from its normal)."""

    R_WP = rpy_to_rotmat(np.radians([10.0, 0.0, 0.0]))
    x0 = np.zeros(13)
    x0[3:7] = rotmat_to_quat(R_WP)
    plant = PayloadDynamics(ASM, x0)
    ctx = plant.CreateDefaultContext()
    rel = [np.radians([60.0, 0, 0]), np.radians([0, 30.0, 0]), np.zeros(3)]
    subs = np.concatenate([sub_state(rotmat_to_quat(R_WP @ rpy_to_rotmat(r)), np.zeros(3)) for r in rel])
    plant.GetInputPort("sub_states").FixValue(ctx, subs)
    plant.GetInputPort("thrust").FixValue(ctx, np.full(3, 20.0))
    tilt = plant.GetOutputPort("joint_tilt").Eval(ctx)
    np.testing.assert_allclose(np.degrees(tilt), [60.0, 30.0, 0.0], atol=1e-6)
    np.testing.assert_array_equal(plant.GetOutputPort("joint_at_limit").Eval(ctx), [1.0, 0.0, 0.0])


# --------------------------------------------------------------------------- eq. (27) with Remark 4's yaw, by hand
def _rot(rpy_deg) -> np.ndarray:
    from pydrake.math import RollPitchYaw, RotationMatrix

    return RotationMatrix(RollPitchYaw(np.radians(rpy_deg))).matrix()


def test_heading_gives_the_desired_attitude_by_hand():
    """R_WP = I, heading h = 30°, thrust tilted by a = 0.4 rad about y: Y = T (sin a, 0, cos a).
    z = (sin a, 0, cos a); the heading direction x_ref = (cos h, sin h, 0) has x_ref·z = cos h sin a, so its
    projection onto the plane normal to z is x_ref − (cos h sin a) z = (cos h cos²a, sin h, −cos h sin a cos a),
    of norm √(cos²h cos²a + sin²h); y = z × x. With the platform turned by R_WP every vector of the construction
    is R_WP times its F1 value (rotations commute with projections and cross products): R_d = R_WP R_d(I)."""

    a, h, T = 0.4, np.radians(30.0), 17.0
    c, s = np.cos(h), np.sin(h)
    z = np.array([np.sin(a), 0.0, np.cos(a)])
    x = np.array([c * np.cos(a) ** 2, s, -c * np.sin(a) * np.cos(a)]) / np.sqrt(c**2 * np.cos(a) ** 2 + s**2)
    R_hand = np.column_stack([x, np.cross(z, x), z])
    Y = np.array([T * z, [0.0, 0.0, 5.0]])  # the 2nd: vertical thrust at heading −120° gives Rz(−120°)
    for R_WP in (np.eye(3), _rot([10.0, -20.0, 70.0])):
        Ts, R_d = thrust_vectors_to_setpoints(Y, R_WP, np.radians([30.0, -120.0]))
        np.testing.assert_allclose(Ts, [T, 5.0], atol=1e-12)
        np.testing.assert_allclose(R_d[0], R_WP @ R_hand, atol=1e-12)
        np.testing.assert_allclose(R_d[1], R_WP @ _rot([0.0, 0.0, -120.0]), atol=1e-12)
    # against heading 0 (x = (cos a, 0, −sin a)) the x-axis turns by φ, cos φ = cos h cos a / √(cos²h cos²a + sin²h):
    # 32.08° for h = 30°, not h itself (the turn is measured in the tilted plane)
    _, R0 = thrust_vectors_to_setpoints(Y[:1], np.eye(3), np.zeros(1))
    cos_phi = c * np.cos(a) / np.sqrt(c**2 * np.cos(a) ** 2 + s**2)
    assert R0[0][:, 0] @ R_hand[:, 0] == pytest.approx(cos_phi, abs=1e-12)
    assert np.degrees(np.arccos(cos_phi)) == pytest.approx(32.08, abs=0.01)


def test_heading_through_the_allocator_system():
    """A prototype with headings (0°, 120°, −45°) hovering level at payload yaw 0.5 rad: N⁺ gives every vehicle
    Ȳ_i = (0, 0, m_t g / 3) = 20.4048 N vertical (the joints sit symmetrically about the COM), so each desired
    attitude is the yaw 0.5 rad + h_i: q = (cos((0.5 + h)/2), 0, 0, sin((0.5 + h)/2)) up to sign."""
    from dataclasses import replace

    heads = np.radians([0.0, 120.0, -45.0])
    asm = replace(ASM, subs=tuple(replace(s, heading=h) for s, h in zip(ASM.subs, heads, strict=True)))
    alloc = PseudoInverseAllocator(asm)
    ctx = alloc.CreateDefaultContext()
    W = asm.m_t * asm.gravity
    alloc.GetInputPort("wrench_command").FixValue(ctx, [0.0, 0.0, W, 0.0, 0.0, 0.0])
    alloc.GetInputPort("payload_state").FixValue(
        ctx, np.r_[0.0, 0.0, 1.0, rotmat_to_quat(_rot([0.0, 0.0, np.degrees(0.5)])), np.zeros(6)]
    )
    T = alloc.GetOutputPort("thrust_command").Eval(ctx)
    np.testing.assert_allclose(T, W / 3, rtol=1e-12)  # 20.4048 N
    q = alloc.GetOutputPort("attitude_command").Eval(ctx).reshape(3, 4)
    for qi, h in zip(q, heads, strict=True):
        want = np.array([np.cos((0.5 + h) / 2), 0.0, 0.0, np.sin((0.5 + h) / 2)])
        np.testing.assert_allclose(qi * np.sign(qi @ want), want, atol=1e-12)


def test_thrust_along_the_heading_direction_uses_the_turned_y_axis():
    """Degenerate branch: the thrust axis along the turned x-axis x_ref = (cos h, sin h, 0) leaves no projection
    (norm 0 < 0.1); the turned y-axis y_ref = (−sin h, cos h, 0) is already normal to z, so y = y_ref and
    x = y × z = (0, 0, −1). Just off it (the projection's norm 0.05, thrust axis leaning towards y_ref and up) the
    same branch gives x = y × z with y the normalised projection of y_ref, which differs from the normalised
    projection of x_ref (what the other branch would return) by a stated angle."""

    h = np.radians(40.0)
    c, s = np.cos(h), np.sin(h)
    x_ref, y_ref = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
    _, R_d = thrust_vectors_to_setpoints(np.array([12.0 * x_ref]), np.eye(3), np.array([h]))
    np.testing.assert_allclose(R_d[0], np.column_stack([[0.0, 0.0, -1.0], y_ref, x_ref]), atol=1e-12)
    # near-degenerate: z = √(1 − 0.05²) x_ref + 0.05 (0.6 y_ref + 0.8 e3), so |x_ref − (x_ref·z) z| = 0.05
    z = np.sqrt(1 - 0.05**2) * x_ref + 0.05 * (0.6 * y_ref + 0.8 * np.array([0.0, 0.0, 1.0]))
    _, R_d = thrust_vectors_to_setpoints(np.array([7.0 * z]), np.eye(3), np.array([h]))
    y = y_ref - (y_ref @ z) * z
    y /= np.linalg.norm(y)
    np.testing.assert_allclose(R_d[0], np.column_stack([np.cross(y, z), y, z]), atol=1e-12)
    x_other = x_ref - (x_ref @ z) * z
    x_other /= np.linalg.norm(x_other)
    assert np.degrees(np.arccos(R_d[0][:, 0] @ x_other)) > 30.0  # measured 53.1 deg: the y branch was taken


def test_zero_thrust_points_along_the_platform_normal():
    """|Ȳ_i| below 1e-6 N has no direction: command the platform normal at the vehicle's heading, R_WP Rz(h)."""

    R_WP = _rot([15.0, 5.0, -30.0])
    Y = np.array([[0.0, 0.0, 0.0], [5e-7, 0.0, 0.0], [2e-6, 0.0, 0.0]])  # the 3rd (2e-6 N) still has a direction
    T, R_d = thrust_vectors_to_setpoints(Y, R_WP, np.radians([0.0, 90.0, 0.0]))
    np.testing.assert_allclose(T, [0.0, 5e-7, 2e-6], atol=0)
    np.testing.assert_allclose(R_d[0], R_WP, atol=1e-12)
    np.testing.assert_allclose(R_d[1], R_WP @ _rot([0.0, 0.0, 90.0]), atol=1e-12)
    np.testing.assert_allclose(R_d[2][:, 2], R_WP[:, 0], atol=1e-12)  # along Y: R_WP e1


def test_safe_mode_reference_latches_and_descends():
    """SafeModeReference by its definition: pass-through while rank(N) = 6; on the first update with rank < 6 it
    latches the time t_e, the measured position p_e and heading ψ_e; then p_d = (x_e, y_e, max(0.3, z_e − 0.3 (t −
    t_e))), v_d = (0, 0, −0.3) until the floor (then 0), level at ψ_e, no acceleration or rate. Latched for good."""

    safe = SafeModeReference(ASM)
    ctx = safe.CreateDefaultContext()
    mission = np.arange(1.0, 20.0)  # any reference: it must pass through unchanged
    safe.GetInputPort("reference").FixValue(ctx, mission)
    safe.GetInputPort("sub_available").FixValue(ctx, np.ones(3))
    p_e, rpy_e = np.array([1.0, -2.0, 3.0]), np.array([0.1, -0.2, 0.7])

    safe.GetInputPort("payload_state").FixValue(ctx, payload_state(p_e, rotmat_to_quat(_rot(np.degrees(rpy_e))),
                                                                    np.ones(3), np.ones(3)))  # fmt: skip

    def update(t: float) -> None:
        ctx.SetTime(t)
        ctx.SetDiscreteState(safe.EvalUniquePeriodicDiscreteUpdate(ctx))

    update(1.0)
    np.testing.assert_array_equal(safe.GetOutputPort("reference").Eval(ctx), mission)
    assert safe.GetOutputPort("safe_mode").Eval(ctx)[0] == 0.0 and safe.engaged_at is None
    hex6 = load_assembly(str(ASSEMBLIES / "hex6.yaml"))  # 5 of 6 keep rank 6: no safe mode
    s6 = SafeModeReference(hex6)
    c6 = s6.CreateDefaultContext()
    s6.GetInputPort("reference").FixValue(c6, mission)
    s6.GetInputPort("sub_available").FixValue(c6, [1.0, 1.0, 0.0, 1.0, 1.0, 1.0])
    s6.GetInputPort("payload_state").FixValue(
        c6, payload_state(p_e, np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3))
    )
    c6.SetDiscreteState(s6.EvalUniquePeriodicDiscreteUpdate(c6))
    assert s6.GetOutputPort("safe_mode").Eval(c6)[0] == 0.0
    np.testing.assert_array_equal(s6.GetOutputPort("reference").Eval(c6), mission)

    safe.GetInputPort("sub_available").FixValue(ctx, [1.0, 1.0, 0.0])  # n = 3 losing one: rank 5
    update(2.0)
    assert safe.engaged_at == 2.0 and safe.GetOutputPort("safe_mode").Eval(ctx)[0] == 1.0
    level = np.array([np.cos(0.35), 0.0, 0.0, np.sin(0.35)])  # Rz(0.7)

    def expect(t: float) -> np.ndarray:
        ref = np.zeros(19)
        z = 3.0 - 0.3 * (t - 2.0)
        ref[0:3] = [1.0, -2.0, max(z, 0.3)]
        ref[5] = -0.3 if z > 0.3 else 0.0
        ref[9:13] = level
        return ref

    for t in (2.0, 3.5, 10.9, 11.5, 30.0):  # the floor 0.3 m is reached at t = 2 + 2.7 / 0.3 = 11 s
        ctx.SetTime(t)
        got = safe.GetOutputPort("reference").Eval(ctx)
        got[9:13] *= np.sign(got[9])
        np.testing.assert_allclose(got, expect(t), atol=1e-12)
    ctx.SetTime(3.5)
    assert safe.GetOutputPort("reference").Eval(ctx)[2] == pytest.approx(2.55, abs=1e-12)  # 3 − 0.3·1.5
    # latched: the vehicle comes back and the platform moves, nothing changes
    safe.GetInputPort("sub_available").FixValue(ctx, np.ones(3))
    safe.GetInputPort("payload_state").FixValue(ctx, payload_state(np.zeros(3), np.array([1.0, 0, 0, 0]),
                                                                    np.zeros(3), np.zeros(3)))  # fmt: skip
    update(5.0)
    assert safe.engaged_at == 2.0
    got = safe.GetOutputPort("reference").Eval(ctx)
    got[9:13] *= np.sign(got[9])
    np.testing.assert_allclose(got, expect(5.0), atol=1e-12)
    # and all lost engages too (no columns left)
    s0 = SafeModeReference(ASM)
    c0 = s0.CreateDefaultContext()
    s0.GetInputPort("reference").FixValue(c0, mission)
    s0.GetInputPort("sub_available").FixValue(c0, np.zeros(3))
    s0.GetInputPort("payload_state").FixValue(
        c0, payload_state(p_e, np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3))
    )
    c0.SetDiscreteState(s0.EvalUniquePeriodicDiscreteUpdate(c0))
    assert s0.GetOutputPort("safe_mode").Eval(c0)[0] == 1.0


def _held_case():
    """tetra4 with headings (0°, 90°, −30°, 180°), platform at yaw 0.3 rad, roll 0.2 rad; node index 1 lost its
    link and holds 10 N level in world (FailureMonitor reports it unavailable and holding)."""
    from dataclasses import replace

    tetra = load_assembly(str(ASSEMBLIES / "tetra4.yaml"))
    heads = np.radians([0.0, 90.0, -30.0, 180.0])
    asm = replace(tetra, subs=tuple(replace(s, heading=h) for s, h in zip(tetra.subs, heads, strict=True)))
    R_WP = _rot([np.degrees(0.2), 0.0, np.degrees(0.3)])
    x = np.r_[0.0, 0.0, 1.0, rotmat_to_quat(R_WP), np.zeros(6)]
    u = np.array([1.0, -2.0, asm.m_t * asm.gravity, 0.3, -0.2, 0.1])
    return asm, heads, R_WP, x, u


@pytest.mark.parametrize("kind", ["pinv", "bounded"])
def test_link_lost_node_is_commanded_what_it_holds_and_the_rest_make_up_the_wrench(kind: str):
    """The held node's thrust vector is 10 N along world up, in F1 R_WPᵀ e3 = 10 (third row of R_WP); its setpoint is
    level at the payload's yaw plus its heading (0.3 rad + 90°); the others meet u − N_1 Y_1, so N Y = u in all
    (tetra4 keeps rank 6 without node 1). For N⁺ the others' share is the minimum-norm solution (numpy lstsq on
    the nine remaining columns)."""

    asm, heads, R_WP, x, u = _held_case()
    alloc = PseudoInverseAllocator(asm) if kind == "pinv" else BoundedAllocator(asm)
    ctx = alloc.CreateDefaultContext()
    alloc.GetInputPort("wrench_command").FixValue(ctx, u)
    alloc.GetInputPort("payload_state").FixValue(ctx, x)
    free = alloc.GetOutputPort("thrust_vectors").Eval(ctx).reshape(4, 3).copy()
    alloc.GetInputPort("sub_available").FixValue(ctx, [1.0, 0.0, 1.0, 1.0])
    alloc.GetInputPort("held_thrust").FixValue(ctx, [0.0, 10.0, 0.0, 0.0])
    Y = alloc.GetOutputPort("thrust_vectors").Eval(ctx).reshape(4, 3)
    T = alloc.GetOutputPort("thrust_command").Eval(ctx)
    q = alloc.GetOutputPort("attitude_command").Eval(ctx).reshape(4, 4)
    np.testing.assert_allclose(Y[1], 10.0 * R_WP[2, :], atol=1e-12)
    assert T[1] == 10.0
    yaw = 0.3 + heads[1]
    want = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    np.testing.assert_allclose(q[1] * np.sign(q[1] @ want), want, atol=1e-12)
    tol = 1e-9 if kind == "pinv" else 2e-3  # OSQP's eps 1e-5
    np.testing.assert_allclose(asm.N @ Y.ravel(), u, atol=tol)
    np.testing.assert_allclose(T[[0, 2, 3]], np.linalg.norm(Y[[0, 2, 3]], axis=1), atol=tol)
    assert np.abs(Y - free).max() > 1.0  # the held node changed everyone's share (measured 4.6 N pinv)
    if kind == "pinv":
        cols = np.r_[0:3, 6:12]
        rest = u - asm.N[:, 3:6] @ Y[1]
        np.testing.assert_allclose(
            Y[[0, 2, 3]].ravel(), np.linalg.lstsq(asm.N[:, cols], rest, rcond=None)[0], atol=1e-9
        )
    # the held thrust alone changes (10 N -> 5 N): the outputs follow (the memo keys on held_thrust)
    alloc.GetInputPort("held_thrust").FixValue(ctx, [0.0, 5.0, 0.0, 0.0])
    assert alloc.GetOutputPort("thrust_command").Eval(ctx)[1] == 5.0
    np.testing.assert_allclose(asm.N @ alloc.GetOutputPort("thrust_vectors").Eval(ctx), u, atol=tol)
    # the node comes back: held 0, available again -> the free allocation (the memo sees the input change)
    alloc.GetInputPort("sub_available").FixValue(ctx, np.ones(4))
    alloc.GetInputPort("held_thrust").FixValue(ctx, np.zeros(4))
    back = alloc.GetOutputPort("thrust_vectors").Eval(ctx).reshape(4, 3)
    if kind == "pinv":
        np.testing.assert_allclose(back, free, atol=1e-12)
    else:
        # every solve starts from N⁺ u, so this is the free allocation again, bit for bit (measured); with the
        # old warm start from the held solution it was 9.1 N away (the null space is fixed only by ε = 1e-6)
        np.testing.assert_allclose(asm.N @ back.ravel(), u, atol=tol)
        inside(asm, back)


@pytest.mark.parametrize("kind", ["pinv", "bounded"])
def test_lost_node_without_hold_gets_nothing_and_setpoints_follow_the_inputs(kind: str):
    """A motor failure (unavailable, nothing held): T = 0 and Y = 0 for it, N Y = u for the rest. Changing
    the wrench or the attitude input changes the outputs (the memo keys on every input)."""

    asm, heads, R_WP, x, u = _held_case()
    alloc = PseudoInverseAllocator(asm) if kind == "pinv" else BoundedAllocator(asm)
    ctx = alloc.CreateDefaultContext()
    alloc.GetInputPort("wrench_command").FixValue(ctx, u)
    alloc.GetInputPort("payload_state").FixValue(ctx, x)
    alloc.GetInputPort("sub_available").FixValue(ctx, [1.0, 1.0, 0.0, 1.0])
    Y = alloc.GetOutputPort("thrust_vectors").Eval(ctx).reshape(4, 3)
    T = alloc.GetOutputPort("thrust_command").Eval(ctx)
    tol = 1e-9 if kind == "pinv" else 2e-3
    np.testing.assert_allclose(Y[2], 0.0, atol=1e-4)
    assert T[2] == 0.0 or kind == "pinv" and T[2] < 1e-9
    np.testing.assert_allclose(asm.N @ Y.ravel(), u, atol=tol)
    if kind == "bounded":
        assert np.all(T[[0, 1, 3]] >= asm.planned_thrust_min[[0, 1, 3]]) and np.all(T <= asm.planned_thrust_max)
    alloc.GetInputPort("sub_available").FixValue(ctx, [1.0, 0.0, 1.0, 1.0])  # availability alone changes
    np.testing.assert_allclose(alloc.GetOutputPort("thrust_vectors").Eval(ctx)[3:6], 0.0, atol=1e-4)
    alloc.GetInputPort("sub_available").FixValue(ctx, [1.0, 1.0, 0.0, 1.0])
    u2 = u - np.array([0.0, 0.0, 5.0, 0.0, 0.0, 0.0])  # (5 N more would pass the planned thrust limits)
    alloc.GetInputPort("wrench_command").FixValue(ctx, u2)
    np.testing.assert_allclose(asm.N @ alloc.GetOutputPort("thrust_vectors").Eval(ctx), u2, atol=tol)
    x2 = x.copy()
    x2[3:7] = [1.0, 0.0, 0.0, 0.0]  # level, yaw 0: the setpoints' x-axes turn back by the payload's yaw
    q_before = alloc.GetOutputPort("attitude_command").Eval(ctx).copy()
    alloc.GetInputPort("payload_state").FixValue(ctx, x2)
    assert np.abs(alloc.GetOutputPort("attitude_command").Eval(ctx) - q_before).max() > 0.05


def test_held_wrench_by_hand():
    """held_wrench: nodes holding T_i level in world push R_WPᵀ e3 T_i in F1; the wrench is N Y =
    (Σ Y_i, Σ l_i × Y_i). Platform rolled by θ about x: R_WPᵀ e3 = (0, sin θ, cos θ)."""

    th = 0.3
    R_WP = _rot([np.degrees(th), 0.0, 0.0])
    u, Y = held_wrench(ASM.N, np.array([0.0, 8.0, 4.0]), R_WP)
    up = np.array([0.0, np.sin(th), np.cos(th)])
    np.testing.assert_allclose(Y, [0.0 * up, 8.0 * up, 4.0 * up], atol=1e-12)
    np.testing.assert_allclose(u[:3], 12.0 * up, atol=1e-12)
    np.testing.assert_allclose(u[3:], np.cross(ASM.l_P[1], 8.0 * up) + np.cross(ASM.l_P[2], 4.0 * up), atol=1e-12)


def test_bounded_allocation_is_a_pure_function_of_its_inputs():
    """Every solve starts from the pseudo-inverse allocation, zero duals and OSQP's initial rho: the same wrench
    gives bit-identical thrust vectors whatever was solved before, and the status output says how it ended."""
    W = ASM.m_t * ASM.gravity
    u = np.array([95.0, 0, 61.2, 0, 0, 0])  # infeasible for N⁺: OSQP iterates from its start
    first = BoundedAllocator(ASM).solve(u)
    alloc = BoundedAllocator(ASM)
    rng = np.random.default_rng(3)
    for _ in range(5):  # other (some infeasible) wrenches in between, so a warm start would differ
        alloc.solve(np.array([*rng.normal(0, 30, 2), W + rng.normal(0, 30), *rng.normal(0, 5, 3)]))
    again = alloc.solve(u)
    np.testing.assert_array_equal(again.Y, first.Y)
    assert again.status == first.status == "solved" and not again.fallback
    # the status port: OSQP's status_val and the fallback flag
    ctx = alloc.CreateDefaultContext()
    alloc.GetInputPort("wrench_command").FixValue(ctx, u)
    alloc.GetInputPort("payload_state").FixValue(ctx, np.r_[0, 0, 0, 1, 0, 0, 0, np.zeros(6)])
    np.testing.assert_array_equal(alloc.GetOutputPort("allocation_status").Eval(ctx), [1.0, 0.0])
    bad = BoundedAllocator(ASM, max_iter=1)
    ctx = bad.CreateDefaultContext()
    bad.GetInputPort("wrench_command").FixValue(ctx, u)
    bad.GetInputPort("payload_state").FixValue(ctx, np.r_[0, 0, 0, 1, 0, 0, 0, np.zeros(6)])
    np.testing.assert_array_equal(bad.GetOutputPort("allocation_status").Eval(ctx), [7.0, 1.0])


def test_bounded_hover_is_the_even_split_and_saturated_magnitudes_are_clipped_exactly():
    """Hover: the ε‖Y‖² term picks the minimum-norm member of the null space, the even vertical split
    m_t g / 3 = 20.4048 N (the start, N⁺ u, is that split already). Infeasible wrenches through the ports, against
    the planned limits (40 N less the 20 % torque reserve: 40 (1 − 0.2/√2) = 34.3431 N; idle 1/40 plus the
    reserve: 40 (0.025 + 0.2/√2) = 6.6569 N): 125 N up asks more than 3 × 34.3431 N (OSQP returns within 1e-4
    below the limit; a value past it would be clipped to exactly the limit); a 20 N·m roll torque drives one
    vehicle to the planned T_min (within OSQP's tolerance above it; below it would be clipped to exactly it).
    A lateral 95 N stays inside the polytope inscribed in the 55 - 2 deg cone."""
    W = ASM.m_t * ASM.gravity
    t_hi, t_lo = 40.0 * (1 - 0.2 / np.sqrt(2)), 40.0 * (0.025 + 0.2 / np.sqrt(2))
    np.testing.assert_allclose([ASM.planned_thrust_max[0], ASM.planned_thrust_min[0]], [t_hi, t_lo], rtol=1e-12)
    alloc = BoundedAllocator(ASM)
    Y = alloc.allocate_vectors(np.array([0.0, 0.0, W, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(Y, np.tile([0.0, 0.0, W / 3], (3, 1)), atol=1e-4)
    Y = BoundedAllocator(ASM).allocate_vectors(np.array([95.0, 0, 61.2, 0, 0, 0]))
    assert np.degrees(tilt_from_normal(Y)).max() < 51.0
    ctx = alloc.CreateDefaultContext()
    alloc.GetInputPort("payload_state").FixValue(ctx, np.r_[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, np.zeros(6)])
    alloc.GetInputPort("wrench_command").FixValue(ctx, [0.0, 0.0, 125.0, 0.0, 0.0, 0.0])
    T = alloc.GetOutputPort("thrust_command").Eval(ctx)
    assert T.max() <= t_hi and np.all(T > t_hi - 1e-4)
    assert alloc.GetOutputPort("allocation_saturated").Eval(ctx)[0] == 1.0  # the wrench is not met
    alloc.GetInputPort("wrench_command").FixValue(ctx, [0.0, 0.0, 61.2, 20.0, 0.0, 0.0])
    T = alloc.GetOutputPort("thrust_command").Eval(ctx)
    assert t_lo <= T.min() < t_lo + 1e-4 and T.max() <= t_hi
    alloc.GetInputPort("wrench_command").FixValue(ctx, [0.0, 0.0, W, 0.0, 0.0, 0.0])
    assert alloc.GetOutputPort("allocation_saturated").Eval(ctx)[0] == 0.0  # hover is met exactly


def test_pinv_cache_keeps_one_inverse_per_availability():
    """Two different losses on one allocator: each gets its own N⁺ (the cache is keyed on the mask)."""

    asm, _, _, x, u = _held_case()
    alloc = PseudoInverseAllocator(asm)
    for lost in (1, 0, 3, 1):
        avail = np.where(np.arange(4) == lost, 0.0, 1.0)
        _, _, Y = alloc.allocate(u, np.eye(3), avail)
        np.testing.assert_allclose(Y[lost], 0.0, atol=1e-12)
        np.testing.assert_allclose(asm.N @ Y.ravel(), u, atol=1e-9)


def test_apply_held_overrides_only_the_holding_nodes():
    """apply_held, in place: a node holding any positive thrust (0.5 N here) gets T = held, Y = Y_held and the
    level setpoint at payload yaw + heading; the others are untouched."""

    R_WP = _rot([0.0, 0.0, 40.0])
    T, q, Y = np.array([5.0, 6.0, 7.0]), np.tile([1.0, 0.0, 0.0, 0.0], (3, 1)), np.ones((3, 3))
    held = np.array([0.0, 0.5, 0.0])
    Y_held = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.5], [0.0, 0.0, 0.0]])
    apply_held(T, q, Y, held, Y_held, R_WP, np.radians([0.0, 20.0, 0.0]))
    np.testing.assert_array_equal(T, [5.0, 0.5, 7.0])
    np.testing.assert_array_equal(Y, [[1.0, 1.0, 1.0], [0.0, 0.0, 0.5], [1.0, 1.0, 1.0]])
    yaw = np.radians(60.0)
    np.testing.assert_allclose(q[1] * np.sign(q[1][0]), [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)], atol=1e-12)
    np.testing.assert_array_equal(q[[0, 2]], [[1.0, 0.0, 0.0, 0.0]] * 2)
