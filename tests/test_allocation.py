"""Bounded allocation (issue #7): within thrust limits and joint cones, N⁺ as fallback;
reallocation after losing a sub-aircraft."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ASSEMBLIES

from ava_drake.limits import thrust_polytope, tilt_from_normal
from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from ava_drake.simulation import ExitStatus, run_simulation, tracking_errors
from ava_drake.systems.allocator import BoundedAllocator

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
        Y = alloc.allocate_vectors(u)
        np.testing.assert_allclose(ASM.N @ Y.ravel(), u, atol=2e-3)
        inside(ASM, Y)
    assert alloc.fallbacks == 0


def test_infeasible_wrench_stays_inside_the_limits_where_pinv_does_not():
    alloc = BoundedAllocator(ASM)
    for u in (np.array([95.0, 0, 61.2, 0, 0, 0]), np.array([0, 0, 125.0, 0, 0, 0]), np.array([0, 0, 61.2, 20, 0, 0])):
        Y = alloc.allocate_vectors(u)
        inside(ASM, Y)
        Yp = (ASM.N_pinv @ u).reshape(3, 3)
        assert np.any(np.linalg.norm(Yp, axis=1) > 40.0) or np.any(np.degrees(tilt_from_normal(Yp)) > 55.0)
    assert alloc.fallbacks == 0


def test_solver_failure_falls_back_to_pinv_and_is_counted():
    alloc = BoundedAllocator(ASM, max_iter=1)
    u = np.array([20.0, -10, 61.2, 2, -1, 1.5])
    Y = alloc.allocate_vectors(u)
    assert alloc.fallbacks == 1
    np.testing.assert_allclose(Y.ravel(), ASM.N_pinv @ u, atol=1e-12)


def test_lost_sub_aircraft_carries_nothing_and_the_rest_reallocate():
    hex6 = load_assembly(str(ASSEMBLIES / "hex6.yaml"))
    alloc = BoundedAllocator(hex6)
    avail = np.ones(6)
    avail[2] = 0.0
    u = np.array([3.0, -2.0, hex6.m_t * hex6.gravity, 0.5, -0.3, 0.2])
    Y = alloc.allocate_vectors(u, avail)
    np.testing.assert_allclose(Y[2], 0.0, atol=1e-4)  # OSQP's eps = 1e-5 on a bound row
    np.testing.assert_allclose(hex6.N @ Y.ravel(), u, atol=2e-3)


def test_aggressive_manoeuvre_pinv_breaks_the_joints_bounded_does_not():
    """aggressive-6d with joint stops: N⁺ asks for tilts past 55°, loses thrust at the stops and runs away;
    the bounded allocator keeps every quadrotor inside its cone and thrust limits and keeps tracking."""
    sc = load_scenario("aggressive-6d")
    pinv = run_simulation(ASM, sc, "tlc", allocator="pinv")
    bounded = run_simulation(ASM, sc, "tlc", allocator="bounded")
    assert pinv.summary["cone_violation_samples"] > 1000
    assert pinv.status is not ExitStatus.COMPLETE or tracking_errors(pinv.log)[0].max() > 2.0
    assert bounded.status is ExitStatus.COMPLETE, bounded.message
    assert bounded.summary["cone_violation_samples"] == 0
    assert bounded.summary["thrust_saturation_samples"] == 0
    assert bounded.summary["max_tilt_deg"] < 55.0
    e_p, e_R = tracking_errors(bounded.log)
    assert np.sqrt(np.mean(e_p**2)) < 0.4 and e_R.max() < 5.0  # measured 0.285 m, 3.74 deg
    assert bounded.ava.allocator.fallbacks == 0


def test_control_margin_sees_what_rank_misses():
    """rank(N) = 6 after a loss is not enough: the planar square (quad4-ft) keeps rank 6 but cannot even hover
    within its limits once a corner is lost (its COM sits on the edge of the triangle left); the tetrahedron
    (tetra4) keeps a margin of about a fifth of its weight in every direction after losing any one vehicle."""
    from ava_drake.limits import control_margin
    from ava_drake.reliability import tolerated_failures

    square = load_assembly(str(ASSEMBLIES / "quad4-ft.yaml"))
    tetra = load_assembly(str(ASSEMBLIES / "tetra4.yaml"))
    for asm in (square, tetra):
        assert control_margin(asm).min() > 0.6  # all vehicles: hover with plenty to spare
    for i in range(4):
        lost = np.where(np.arange(4) == i, 0.0, 1.0)
        assert control_margin(square, lost).min() < 0.0
        assert control_margin(tetra, lost).min() > 0.2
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
    for alloc, realloc in (("bounded", True), ("bounded", False), ("pinv", True)):
        sc = load_scenario({"base": "sub-failure", "reallocate": realloc})
        runs[alloc, realloc] = run_simulation(asm, sc, "tlc", allocator=alloc)
    return runs


def test_losing_one_of_four_bounded_reallocation_recovers(tetra_failure_runs):
    """Measured: largest errors after the loss 0.89 m and 19.2 deg, then 0.05 m and 0.05 deg after 12 s."""
    r = tetra_failure_runs["bounded", True]
    assert r.status is ExitStatus.COMPLETE, r.message
    t = r.log["t"]
    e_p, e_R = tracking_errors(r.log)
    after, late = t >= 4.0, t >= 12.0
    assert e_p[after].max() < 1.2 and e_R[after].max() < 25.0
    assert e_p[late].max() < 0.1 and e_R[late].max() < 0.2
    assert r.summary["thrust_saturation_samples"] == 0  # the dead vehicle's zero command is not counted
    assert r.summary["max_tilt_deg"] < 60.0  # the PX4 loop overshoots the 53 deg allocation by a few deg
    assert r.ava.allocator.fallbacks == 0


@pytest.mark.parametrize("case", [("bounded", False), ("pinv", True)], ids=["bounded-no-reallocation", "pinv"])
def test_losing_one_of_four_without_bounded_reallocation_runs_away(tetra_failure_runs, case):
    """Without reallocation the allocator keeps asking the dead vehicle for a quarter of the wrench; the
    pseudo-inverse reallocates but asks the others to tilt past their joint stops. Both run away
    (measured: stopped at 6.0 s and 6.7 s by the 6 m position envelope), against 0.89 m at most above."""
    r = tetra_failure_runs[case]
    assert r.status is ExitStatus.POSITION_RUNAWAY, r.message
    assert r.sim_time < 8.0
    assert np.isfinite(r.log["p0"]).all()


def test_three_losing_one_cannot_hover_and_stops_with_a_reason():
    """prototype loses node 3: rank(N) = 5 and the safe mode latches at 4.1 s. No allocation can hold it: the
    torque about the line through the two remaining joints is h·F·n (h = 0.225 m from the COM), and every thrust
    inside a 55 deg cone has F·n >= |F| cos 55 deg > 0, so the rate about that line only grows while any thrust
    is on (the paper's Remark 8: n = 3 tolerates no failure). The run stops with a named status, no NaN."""
    r = run_simulation(ASM, load_scenario("sub-failure"), "tlc")
    safe = r.ava.diagram.GetSubsystemByName("safe_mode")
    assert 4.1 <= safe.engaged_at <= 4.1 + ASM.tlc.period + 1e-9  # failure at 4 s + 0.1 s detection
    assert r.status is ExitStatus.ANGULAR_RATE_RUNAWAY, r.message
    assert 4.5 < r.sim_time < 6.0 and np.isfinite(r.log["w0"]).all()
    keep = [i for i, s in enumerate(ASM.subs) if s.node_id != 3]
    a = ASM.l_P[keep[1]] - ASM.l_P[keep[0]]
    a /= np.linalg.norm(a)
    h = np.linalg.norm(np.cross(a, ASM.l_P[keep[0]]))
    assert abs(h - 0.225) < 1e-3
    w_a = r.log["w0"] @ a
    after = r.log["t"] >= 4.0
    dw = np.diff(w_a[after]) * np.sign(w_a[-1])
    assert np.all(dw > 0.0)  # one-sided: it never slows
    # and at least as fast as the analytic bound: I_a dw/dt >= h · sum(T) · cos 55 deg
    I_a = a @ ASM.M_t @ a
    T_sum = r.log["thrust"][after][:-1].sum(axis=1)
    dt = np.diff(r.log["t"][after])
    assert np.all(dw / dt >= 0.9 * h * T_sum * np.cos(np.radians(55.0)) / I_a)


def test_the_plant_reports_tilt_and_joint_limit():
    """PayloadDynamics' joint_tilt / joint_at_limit ports: sub 1 tilted 60 deg about x (past the 55 deg cone),
    sub 2 30 deg about y, sub 3 level; the platform itself rolled 10 deg (tilts are from its normal)."""
    from ava_drake.rotations import rotmat_to_quat, rpy_to_rotmat
    from ava_drake.state import sub_state
    from ava_drake.systems import PayloadDynamics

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
