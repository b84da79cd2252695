"""The MPC: its model (one source of physics), its QP (OSQP set up once, warm starts, status,
fallback, constraints) and its closed loop against the TLC (Section 4.5)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg
from conftest import ASSEMBLIES, cached_run
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from ava_drake import eom
from ava_drake.metrics import summarize_run, tracking_errors
from ava_drake.params import load_assembly
from ava_drake.rotations import hat, rpy_to_rotmat
from ava_drake.scenarios import load_scenario
from ava_drake.systems.allocator import PseudoInverseAllocator
from diagrams import ExitStatus
from mpc import MpcConfig, MpcController, MpcStepper, PayloadModel, load_mpc_config
from mpc.config import DEFAULT, MpcConfigError

ASM = load_assembly("prototype")


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x)))


# --------------------------------------------------------------------- the model


def test_model_step_agrees_with_the_plant_equations():
    """One prediction step against eqs. (1)-(2) (``ava_drake.eom``, numpy) integrated to 1e-12."""
    m = PayloadModel(ASM, 1 / 32, 4)
    R0 = rpy_to_rotmat([0.3, -0.2, 1.0])
    w0 = np.array([0.5, -0.3, 0.8])
    u = np.array([1.0, -2.0, 65.0, 0.2, -0.1, 0.3])
    x0 = m.pack(np.zeros(3), np.array([0.1, 0.0, 0.0]), R0, w0)

    def f(t, y):
        R, w = y[6:15].reshape(3, 3), y[15:18]
        a, al = eom.payload_accelerations(ASM.m_t, ASM.M_t, ASM.M_t_inv, ASM.gravity, R, w, u[:3], u[3:])
        return np.concatenate([y[3:6], a, (R @ hat(w)).reshape(9), al])

    exact = solve_ivp(f, [0, 1 / 32], x0, rtol=1e-12, atol=1e-12).y[:, -1]
    step = np.array(m.step(x0, u)).ravel()
    # a second-order scheme over 31 ms at |w| ~ 1 rad/s: local error O(dt^3) ~ 3e-5
    assert np.abs(step - exact).max() < 3e-5
    R1 = step[6:15].reshape(3, 3)
    np.testing.assert_allclose(R1.T @ R1, np.eye(3), atol=1e-14)  # Cayley: on SO(3) exactly


def _boxminus(xa, xb):
    Ra, Rb = xa[6:15].reshape(3, 3), xb[6:15].reshape(3, 3)
    return np.concatenate([xa[0:6] - xb[0:6], Rotation.from_matrix(Rb.T @ Ra).as_rotvec(), xa[15:] - xb[15:]])


def _boxplus(x, d):
    R = x[6:15].reshape(3, 3) @ Rotation.from_rotvec(d[6:9]).as_matrix()
    return np.concatenate([x[0:6] + d[0:6], R.reshape(9), x[15:] + d[9:12]])


def test_error_state_jacobians_match_finite_differences():
    m = PayloadModel(ASM, 1 / 32, 5)
    x0 = m.pack(np.zeros(3), np.array([0.1, 0.2, 0]), rpy_to_rotmat([0.3, -0.2, 1.0]), np.array([0.5, -0.3, 0.8]))
    U = np.random.default_rng(0).normal(size=(5, 6)) + [0, 0, 61, 0, 0, 0]
    X, A, B = m.linearize(x0, U)
    for k in range(5):  # the rollout is the model's own
        np.testing.assert_allclose(X[k + 1], np.array(m.step(X[k], U[k])).ravel(), atol=1e-13)
    k, h = 3, 1e-6
    step = lambda x, u: np.array(m.step(x, u)).ravel()  # noqa: E731
    xn = step(X[k], U[k])
    Afd = np.column_stack(
        [
            (_boxminus(step(_boxplus(X[k], e), U[k]), xn) - _boxminus(step(_boxplus(X[k], -e), U[k]), xn)) / (2 * h)
            for e in np.eye(12) * h
        ]
    )
    Bfd = np.column_stack(
        [(_boxminus(step(X[k], U[k] + e), xn) - _boxminus(step(X[k], U[k] - e), xn)) / (2 * h) for e in np.eye(6) * h]
    )
    np.testing.assert_allclose(A[k], Afd, atol=1e-8)
    np.testing.assert_allclose(B[k], Bfd, atol=1e-8)


def test_error_state_jacobians_have_the_hand_derived_sparsity():
    """The QP's fixed pattern is the model's structural sparsity (``A_mask``, ``B_mask``). By hand, from the
    step: δp⁺ depends on δp and δv only through p + h v (diagonal blocks), δv⁺ not on δp, δθ⁺ on neither, and
    δw⁺ only on δw (the rates' midpoint rule never sees R or p); δF enters only δp⁺ and δv⁺; δτ enters all.
    Every numerical non-zero of A_k, B_k at a random state lies inside the pattern."""
    m = PayloadModel(ASM, 1 / 32, 3)
    D, F, Z = np.eye(3, dtype=bool), np.ones((3, 3), bool), np.zeros((3, 3), bool)
    A_hand = np.block([[D, D, F, F], [Z, D, F, F], [Z, Z, F, F], [Z, Z, Z, F]])
    B_hand = np.block([[F, F], [F, F], [Z, F], [Z, F]])
    assert m.A_mask.dtype == bool and m.B_mask.dtype == bool
    np.testing.assert_array_equal(m.A_mask, A_hand)
    np.testing.assert_array_equal(m.B_mask, B_hand)
    rng = np.random.default_rng(1)
    x0 = m.pack(rng.normal(size=3), rng.normal(size=3), rpy_to_rotmat(rng.normal(size=3)), rng.normal(size=3))
    _, A, B = m.linearize(x0, rng.normal(size=(3, 6)) + [0, 0, 61, 0, 0, 0])
    assert np.abs(A[:, ~A_hand]).max() == 0.0 and np.abs(B[:, ~B_hand]).max() == 0.0
    assert np.abs(A[:, A_hand]).min() > 0.0 and np.abs(B[:, B_hand]).min() > 0.0  # the pattern is not padded


def test_bad_mpc_config_is_named():
    with pytest.raises(MpcConfigError, match=r"field 'horizon' = 1\.5: must be a whole number of steps >= 2"):
        load_mpc_config({**_cfg(), "horizon": 1.5})
    with pytest.raises(MpcConfigError, match=r"unknown key 'q_yaw'"):
        load_mpc_config({**_cfg(), "q_yaw": 1.0})


def _cfg() -> dict:
    import yaml

    return yaml.safe_load(DEFAULT.read_text())


# --------------------------------------------------------------------- the QP


def _config(**overrides: object) -> MpcConfig:
    return load_mpc_config({**_cfg(), **overrides})


# The QP tests run for both MPCs (the paper's plain one and the offset-free one) and, where the property
# is the solver's own, for both QP solvers (DAQP on the condensed QP, OSQP on the sparse one).
VARIANTS = ("mpc", "mpc-of")
SOLVERS = ("daqp", "osqp")


def _mpc(variant: str, asm, trajectory, config: MpcConfig | None = None, **kw: object) -> MpcController:  # noqa: ANN001
    return MpcController(asm, trajectory, config, offset_free=variant == "mpc-of", **kw)


def _shifted(rows: np.ndarray, s: int) -> np.ndarray:
    """Row k of the result is row k + s of ``rows``; past the end the last row is repeated."""
    n = len(rows)
    return np.array([rows[min(k + s, n - 1)] for k in range(n)])


def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def _payload_state(p: np.ndarray, R: np.ndarray, v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``payload_state`` (13): p, q (w, x, y, z), v, w (``ava_drake.state``)."""
    return np.concatenate([p, _quat_wxyz(R), v, w])


def _model_step(model: PayloadModel, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The MPC's own model as the plant: one dt step of ``payload_state`` under the wrench u."""
    R = Rotation.from_quat(np.roll(x[3:7], -1)).as_matrix()
    xn = np.array(model.step(model.pack(x[0:3], x[7:10], R, x[10:13]), u)).ravel()
    return _payload_state(xn[0:3], xn[6:15].reshape(3, 3), xn[3:6], xn[15:18])


def _feedforward_by_hand(asm, traj, t: float) -> np.ndarray:  # noqa: ANN001
    """Eqs. (1)-(2) solved for the wrench that makes the reference's own motion at time t (s):
    ``F = m_t R_refᵀ (p̈_ref + g e3)`` (F1, z up) and ``τ = M_t ẇ_ref + w_ref × M_t w_ref``."""
    ref = traj.eval_many(np.array([t]))[0]
    R = Rotation.from_quat(np.roll(ref[9:13], -1)).as_matrix()
    F = asm.m_t * R.T @ (ref[6:9] + np.array([0.0, 0.0, asm.gravity]))
    w, alpha = ref[13:16], ref[16:19]
    return np.concatenate([F, asm.M_t @ alpha + np.cross(w, asm.M_t @ w)])


def _spy(monkeypatch: pytest.MonkeyPatch, ctrl: MpcController) -> dict[str, np.ndarray]:
    """Record, while calling through, the linearisation point (the primal half of the warm start:
    δ = 0 is that plan), OSQP's warm-start vectors and the cost Hessians handed to the QP."""
    seen: dict[str, np.ndarray] = {}
    lin, ws, upd = ctrl.model.linearize, ctrl.qp.solver.warm_start, ctrl.qp.update

    def linearize(x0: np.ndarray, U: np.ndarray, d: np.ndarray | None = None):  # noqa: ANN202
        seen["U"] = U.copy()
        return lin(x0, U, d)

    def warm_start(x: np.ndarray, y: np.ndarray) -> None:
        seen["x"], seen["y"] = x.copy(), y.copy()
        ws(x=x, y=y)

    def update(A, B, H_x, g_x, *rest) -> None:  # noqa: ANN001
        seen["H_x"] = H_x.copy()
        upd(A, B, H_x, g_x, *rest)

    monkeypatch.setattr(ctrl.model, "linearize", linearize)
    monkeypatch.setattr(ctrl.qp.solver, "warm_start", warm_start)
    monkeypatch.setattr(ctrl.qp, "update", update)
    return seen


def _saturating_problem():
    """A weak assembly (thrust_max 28 N, planned 24.04 N; hover at 20.4 N) 4 m from its target: the thrust limits
    are active."""
    weak = load_assembly({"base": "prototype", "sub_aircraft_defaults": {"thrust_max": 28.0}})
    sc = load_scenario({"base": "hover", "reference": {"position": {"center": [3.0, -2.0, 3.0]}}})
    return weak, sc


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("solver", SOLVERS)
def test_warm_start_takes_fewer_iterations_than_cold(variant, solver):
    """With active thrust constraints, the warm start (shifted plan + duals) saves most of the solver's
    iterations. The plain MPC holds the state at the start; mpc-of would read a held state as a disturbance
    that cancels its whole push (its estimate runs to the clip and the QP changes every step), so for it
    the MPC's own model flies the plan (period = dt = 1/32 s), each run its own state."""
    weak, sc = _saturating_problem()
    of = variant == "mpc-of"
    cfg = _config(osqp_max_iter=4000, qp_solver=solver, **({"period": "1/32"} if of else {}))  # cold solves finish
    warm = MpcStepper(_mpc(variant, weak, sc.trajectory, cfg, warm_start=True))
    cold = MpcStepper(_mpc(variant, weak, sc.trajectory, cfg, warm_start=False))
    x_w = x_c = sc.initial_payload_state()
    for k in range(40):
        u_w, u_c = warm.step(k * cfg.period, x_w), cold.step(k * cfg.period, x_c)
        if of:
            x_w, x_c = _model_step(warm.controller.model, x_w, u_w), _model_step(cold.controller.model, x_c, u_c)
    it_w, it_c = np.array(warm.iterations[10:]), np.array(cold.iterations[10:])
    assert set(cold.statuses[10:]) <= {"solved"} and set(warm.statuses[10:]) <= {"solved"}
    assert it_w.mean() < 0.5 * it_c.mean(), (it_w.mean(), it_c.mean())
    # both answer the same question: their first wrench agrees (their linearisation points differ a little)
    plan_w, plan_c = warm.memory.plan, cold.memory.plan
    np.testing.assert_allclose(plan_w[0], plan_c[0], atol=0.05 * np.abs(plan_c[0]).max())


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("solver", SOLVERS)
def test_the_shift_moves_plan_and_duals_one_stage_per_elapsed_prediction_step(monkeypatch, variant, solver):
    """Period = dt, so every update starts one stage (1/32 s) after the last plan: the warm start
    must be that plan shifted by one stage (row k = old row k + 1, the last row repeated) and the
    duals likewise, per block (dynamics rows: N stages x 12; thrust rows: Nc stages x n(facets + 1)).
    A skipped update shifts by two; less than a stage (the default period 1/64) by none."""
    weak, sc = _saturating_problem()
    ctrl = _mpc(variant, weak, sc.trajectory, _config(period="1/32", osqp_max_iter=4000, qp_solver=solver))
    drv = MpcStepper(ctrl)
    N, Nc, dt = ctrl.N, ctrl.qp.Nc, ctrl.cfg.dt
    nd = 12 * N
    x = sc.initial_payload_state()
    for k in range(3):
        drv.step(k * dt, x)
    seen = _spy(monkeypatch, ctrl)
    plan, y, t_plan = drv.memory.plan, drv.memory.start.y, 2 * dt
    # the plan varies along the horizon (so a shift shows) and thrust limits are active (their duals move too)
    assert np.abs(np.diff(plan, axis=0)).max() > 10.0  # N between stages; measured 20.6 N
    assert np.count_nonzero(np.abs(y[nd:]) > 1e-6) >= 13  # measured 27 active thrust rows
    for elapsed in (1, 2, 1):
        t = t_plan + elapsed * dt
        drv.step(t, x)
        assert drv.statuses[-1] == "solved"
        np.testing.assert_array_equal(seen["U"], _shifted(plan, elapsed))
        np.testing.assert_array_equal(seen["x"], np.zeros(ctrl.qp.nz))
        np.testing.assert_array_equal(seen["y"][:nd], _shifted(y[:nd].reshape(N, 12), elapsed).ravel())
        np.testing.assert_array_equal(seen["y"][nd:], _shifted(y[nd:].reshape(Nc, -1), elapsed).ravel())
        plan, y, t_plan = drv.memory.plan, drv.memory.start.y, t
    drv.step(t_plan + 0.5 * dt, x)  # half a stage later: the plan still starts now
    np.testing.assert_array_equal(seen["U"], plan)
    np.testing.assert_array_equal(seen["y"], y)


@pytest.mark.parametrize("variant", VARIANTS)
def test_the_shift_saves_iterations_when_the_state_follows_the_plan(variant):
    """Period = dt and the MPC's own model as the plant (so the plan made at t is what happens): the
    shifted plan and duals are nearly the next solution. Without the shift (the plan taken as made
    now, s = 0) each solve starts one stage off and OSQP pays for it (an OSQP property: DAQP's active set
    changes once a step either way)."""
    sc = load_scenario({"base": "hover", "reference": {"position": {"center": [3.0, -2.0, 3.0]}}})
    cfg = _config(period="1/32", osqp_max_iter=4000, qp_solver="osqp")

    def iterations(shift: bool) -> np.ndarray:
        ctrl = _mpc(variant, ASM, sc.trajectory, cfg)
        drv = MpcStepper(ctrl)
        x = sc.initial_payload_state()
        for k in range(40):
            if not shift and drv.memory.plan is not None:
                drv.memory = replace(drv.memory, plan_t=k * cfg.dt)  # the plan taken as made now: s = 0
            x = _model_step(ctrl.model, x, drv.step(k * cfg.dt, x))
        assert set(drv.statuses) == {"solved"}
        return np.array(drv.iterations[1:])

    it_shift, it_none = iterations(True), iterations(False)
    assert it_shift.mean() < 0.5 * it_none.mean(), (it_shift.mean(), it_none.mean())  # measured 30.3 vs 120.5


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("solver", SOLVERS)
def test_solver_failure_applies_the_shifted_plan_exactly_and_is_counted(variant, solver):
    """An iteration limit too small for the solver (OSQP: 1 iteration; DAQP: 0): every solve fails. The
    first step is cold, so its plan is the reference's feedforward, stage k at t0 + (k + 1/2) dt; each
    fallback applies the previous plan shifted by the elapsed stages, so step j applies the feedforward
    at t0 + (min(j, N-1) + 1/2) dt (the horizon's last stage held once it runs out), derived here from
    the trajectory by hand. mpc-of's first estimate is zero, so its cold plan is the same feedforward."""
    sc = load_scenario("independent-6d")
    ctrl = _mpc(variant, ASM, sc.trajectory, _config(period="1/32", osqp_max_iter=1, qp_solver=solver))
    if solver == "daqp":
        ctrl.qp.solver.update_settings(max_iter=0)  # DAQP solves this one in a single active-set change
    drv = MpcStepper(ctrl)
    N, dt, t0 = ctrl.N, ctrl.cfg.dt, 2.0
    x = sc.initial_payload_state()
    applied, expected = [], []
    for j in range(N + 2):
        applied.append(drv.step(t0 + j * dt, x))
        expected.append(_feedforward_by_hand(ASM, sc.trajectory, t0 + (min(j, N - 1) + 0.5) * dt))
        assert drv.statuses[-1] != "solved"
        assert drv.fallbacks == j + 1
        # the next solve goes on from the unfinished iterate, kept in the Context (OSQP's; DAQP has none)
        assert drv.memory.continue_iterate
        assert solver == "daqp" or np.abs(drv.memory.start.x).max() > 0
    applied, expected = np.array(applied), np.array(expected)
    # every stage differs from the next (F_x by >= 0.19 N, measured): a missing shift shows
    assert np.abs(np.diff(expected[:N], axis=0)).min(axis=0).max() > 0.1
    np.testing.assert_allclose(applied, expected, rtol=1e-12, atol=1e-10)
    # once the solver may finish, the step is solved, not counted, and moves off the held plan
    ctrl.qp.solver.update_settings(max_iter=4000)
    u = drv.step(t0 + (N + 2) * dt, x)
    assert drv.statuses[-1] == "solved"
    assert drv.fallbacks == N + 2
    assert not drv.memory.continue_iterate
    assert np.abs(u - expected[-1]).max() > 6.0  # N; measured 12.4 N (the state is 0.5 m off the reference)


def _thrust_vectors(asm, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """The allocator's Y_i = N⁺_i u (eq. 26) of wrenches U [K,6]: |Y| [K,n] (N) and tilt [K,n] (deg)."""
    Y = (U @ asm.N_pinv.T).reshape(len(U), asm.n, 3)
    T = np.linalg.norm(Y, axis=2)
    return T, np.degrees(np.arccos(np.clip(Y[..., 2] / np.maximum(T, 1e-12), -1.0, 1.0)))


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("solver", SOLVERS)
def test_thrust_and_cone_limits_hold_on_the_allocators_thrust_vectors(variant, solver):
    """Far from the target with a weak assembly: the MPC's wrench stays inside what N⁺ can deliver. The state
    is held at the start: mpc-of reads that as a disturbance against its push, a harder case for the limits
    (its estimate runs to its clip, and the QP changes every step)."""
    weak, sc = _saturating_problem()
    drv = MpcStepper(_mpc(variant, weak, sc.trajectory, _config(qp_solver=solver)))
    x = sc.initial_payload_state()
    T_hover = weak.m_t * weak.gravity / weak.n
    saturated = 0
    for k in range(60):
        u = drv.step(k / 64, x)  # whether solved or a fallback, u is what the allocator receives
        T, tilt = _thrust_vectors(weak, u[None])
        tol = 1e-3  # OSQP's eps = 1e-4 on the constraint residual, in N
        t_hi = weak.planned_thrust_max[0]  # 28 (1 − 0.2/√2) = 24.04 N
        assert np.all(T <= t_hi + tol), (k, T)  # inside the inscribed polytope, hence inside the ball
        assert np.all(T >= weak.planned_thrust_min[0] - tol)
        assert np.all(tilt <= 55.0 + 1e-3)
        saturated += int(np.any(T > 0.9 * t_hi))
    assert saturated > 20  # the limit was active: the test exercised it
    assert T_hover < 24.0
    # the first, far-from-nominal QPs may need more than osqp_max_iter: they fall back, are counted,
    # and the continued iterations converge within a few steps (for the plain MPC, whose QP stops moving)
    assert variant == "mpc-of" or set(drv.statuses[-20:]) == {"solved"}
    # a fallback is every step whose solution is not used (ava_drake.osqp_status): any status but "solved"
    assert drv.fallbacks == sum(s != "solved" for s in drv.statuses)


@pytest.mark.parametrize(
    ("case", "thrust_max", "target", "at_limit_min"),
    [
        # 10.9 m below: the position loop asks ~ w^2 e = 2.25 * 10.9 = 24 m/s^2 down, more than gravity, so
        # every quadrotor idles at T_min; the remaining horizontal error tilts them to the cone edge
        ("T_min", 40.0, [0.0, 0.0, -10.0], 12),  # measured: 22 of 24 constrained entries at T_min
        # 12 m up with thrust_max = 28 N (planned 24.04 N, hover 20.4 N): full planned thrust, straight up (the
        # polytope's pole is T_max e3)
        ("T_max", 28.0, [0.0, 0.0, 13.0], 5),
    ],
)
@pytest.mark.parametrize("solver", SOLVERS)
def test_thrust_limits_bind_when_the_reference_asks_past_them(case, thrust_max, target, at_limit_min, solver):
    """The first ``constraint_stages`` stages of the converged plan (state held at the start) sit at the
    limit the reference pushes against, to OSQP's tolerance, and never past it."""
    asm = load_assembly({"base": "prototype", "sub_aircraft_defaults": {"thrust_max": thrust_max}})
    sc = load_scenario({"base": "hover", "reference": {"position": {"center": target}}})
    ctrl = MpcController(asm, sc.trajectory, _config(osqp_max_iter=4000, qp_solver=solver))
    drv = MpcStepper(ctrl)
    x = sc.initial_payload_state()
    for k in range(10):
        drv.step(k / 64, x)
    assert set(drv.statuses[-3:]) == {"solved"}
    T, tilt = _thrust_vectors(asm, drv.memory.plan[: ctrl.qp.Nc])
    tol = 2e-3  # N: OSQP's eps = 1e-4 (absolute and relative) on rows of size ~ T_max
    T_min, T_max = asm.planned_thrust_min[0], asm.planned_thrust_max[0]  # what the MPC plans against
    assert T.min() >= T_min - tol and T.max() <= T_max + tol, (T.min(), T.max())
    # a constraint residual of tol N turns a T N thrust vector by up to tol / T rad: 0.02° at T_min = 6.66 N
    assert np.all(tilt <= 55.0 + np.degrees(tol / T) + 1e-3), tilt.max()
    bound = T_min if case == "T_min" else T_max
    assert np.count_nonzero(np.abs(T - bound) < tol) >= at_limit_min, T
    if case == "T_min":
        assert np.count_nonzero(tilt > 55.0 - 1e-2) >= 10, tilt  # measured 19 of 24 at the cone edge
    else:
        assert T.min() > 0.9 * T_max  # all near full planned thrust


@pytest.mark.parametrize("solver", SOLVERS)
def test_cone_limit_binds_on_a_strong_assembly_pushed_sideways(solver):
    """T_max = 100 N and a target 20 m to the side: the thrust tilts as far as the inscribed polytope lets it.
    Its side facets are chords between cone-edge points 60° apart in azimuth, so the reachable tilt is at
    least atan(tan 55° cos 30°) = 51.05° in every direction and 55° at the corners."""
    asm = load_assembly({"base": "prototype", "sub_aircraft_defaults": {"thrust_max": 100.0}})
    sc = load_scenario({"base": "hover", "reference": {"position": {"center": [0.0, 20.0, 3.0]}}})
    ctrl = MpcController(asm, sc.trajectory, _config(osqp_max_iter=4000, qp_solver=solver))
    drv = MpcStepper(ctrl)
    x = sc.initial_payload_state()
    for k in range(10):
        drv.step(k / 64, x)
    T, tilt = _thrust_vectors(asm, drv.memory.plan[: ctrl.qp.Nc])
    assert tilt.max() <= 55.0 + 1e-3
    assert tilt.max() > np.degrees(np.arctan(np.tan(np.radians(55.0)) * np.cos(np.radians(30.0))))  # measured 54.05
    assert T.max() < 100.0 and T.min() > 1.0  # the cone binds, not the thrust: measured 50-93 N


# --------------------------------------------------------------------- terminal cost


def _hover_linearisation_by_hand(asm, dt: float) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """The model's step (midpoint rates, R⁺ = R cay(dt w_mid), midpoint translation), linearised by hand in
    hover (R = I, w = 0, F = m_t g e3, τ = 0) in the error state (δp, δv, δθ, δw), δu = (δF, δτ).

    With h = dt, M⁻¹ = M_t⁻¹ and G = -g ê3 (δa = (I + δθ^) g e3 - g e3 = -g e3 × δθ; cay(x) = I + x^ + O(x²);
    the gyroscopic term is quadratic in w):
      δw_mid = δw + h/2 M⁻¹δτ,  δθ_mid = δθ + h/2 δw_mid,  δa_mid = G δθ_mid + δF/m_t,
      δw⁺ = δw + h M⁻¹δτ,  δθ⁺ = δθ + h δw_mid,  δv⁺ = δv + h δa_mid,  δp⁺ = δp + h δv + h²/2 δa_mid.
    """
    h, m, Mi, I3 = dt, asm.m_t, asm.M_t_inv, np.eye(3)
    G = -asm.gravity * hat(np.array([0.0, 0.0, 1.0]))
    Z = np.zeros((3, 3))
    A = np.block(
        [
            [I3, h * I3, h**2 / 2 * G, h**3 / 4 * G],
            [Z, I3, h * G, h**2 / 2 * G],
            [Z, Z, I3, h * I3],
            [Z, Z, Z, I3],
        ]
    )
    B = np.block(
        [
            [h**2 / (2 * m) * I3, h**4 / 8 * G @ Mi],
            [h / m * I3, h**3 / 4 * G @ Mi],
            [Z, h**2 / 2 * Mi],
            [Z, h * Mi],
        ]
    )
    return A, B


def test_terminal_cost_is_the_riccati_solution_of_the_hover_model(monkeypatch):
    """The last stage's state weight is the DARE solution of the hover model (derived by hand above) with
    the stage weights of mpc.yaml, Q = diag(q_pos, q_vel, q_att, q_rate) dt and R = blockdiag(r/m_t² I,
    r M_t⁻²) dt (acceleration units); the other stages carry Q. At the reference (hover, level) the
    attitude Jacobian is I, so the Hessian blocks handed to the QP are these matrices themselves."""
    cfg = load_mpc_config()
    sc = load_scenario("hover")
    ctrl = MpcController(ASM, sc.trajectory, cfg)
    dt, N = cfg.dt, cfg.horizon
    A, B = _hover_linearisation_by_hand(ASM, dt)
    x_h = PayloadModel.pack(np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3))
    u_h = np.array([0.0, 0.0, ASM.m_t * ASM.gravity, 0.0, 0.0, 0.0])
    _, A_m, B_m = ctrl.model.linearize(x_h, np.tile(u_h, (N, 1)))
    np.testing.assert_allclose(A_m[0], A, atol=1e-12)
    np.testing.assert_allclose(B_m[0], B, atol=1e-12)
    Q = np.diag(np.repeat([cfg.q_pos, cfg.q_vel, cfg.q_att, cfg.q_rate], 3)) * dt
    R = scipy.linalg.block_diag(np.eye(3) * cfg.r_acc / ASM.m_t**2, cfg.r_acc * ASM.M_t_inv @ ASM.M_t_inv) * dt
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    assert np.abs(P - Q).max() > 10 * np.abs(Q).max()  # a terminal weight, not one more stage
    seen = _spy(monkeypatch, ctrl)
    ref = sc.trajectory.eval_many(np.array([0.0]))[0]
    MpcStepper(ctrl).step(0.0, np.concatenate([ref[0:3], ref[9:13], ref[3:6], ref[13:16]]))
    np.testing.assert_allclose(seen["H_x"][-1], P, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(seen["H_x"][:-1], np.broadcast_to(Q, (N - 1, 12, 12)), rtol=1e-12, atol=1e-15)


# --------------------------------------------------------------------- a lost sub-aircraft


def _lost_one(asm, u: np.ndarray, lost: int) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """The reallocation of wrench u without sub-aircraft ``lost``: the allocator's (T, Y), and Y by hand.

    The reduced N (6 x 3(n-1)) has full row rank, so its pseudo-inverse is Nᵀ (N Nᵀ)⁻¹ (the minimum-norm
    solution of N Y = u); the lost one's Y is 0."""
    avail = np.ones(asm.n)
    avail[lost] = 0.0
    T, _, Y = PseudoInverseAllocator(asm).allocate(u, np.eye(3), avail)
    keep = np.repeat(avail > 0.5, 3)
    Nr = asm.N[:, keep]
    assert np.linalg.matrix_rank(Nr) == 6
    Y_hand = np.zeros(3 * asm.n)
    Y_hand[keep] = Nr.T @ np.linalg.solve(Nr @ Nr.T, u)
    return T, Y.reshape(-1), Y_hand


@pytest.mark.parametrize("variant", VARIANTS)
def test_a_lost_sub_aircraft_gets_no_thrust_and_the_others_carry_the_mpc_wrench(variant):
    """tetra4 (tolerates any one loss): the MPC's wrench, reallocated without each sub-aircraft in turn."""
    t4 = load_assembly(str(ASSEMBLIES / "tetra4.yaml"))
    sc = load_scenario("hover")
    drv = MpcStepper(_mpc(variant, t4, sc.trajectory))
    x = sc.initial_payload_state()
    for k in range(10):
        u = drv.step(k / 64, x)
    for lost in range(t4.n):
        T, Y, Y_hand = _lost_one(t4, u, lost)
        assert T[lost] == 0.0 and np.all(Y[3 * lost : 3 * lost + 3] == 0.0)
        np.testing.assert_allclose(Y, Y_hand, atol=1e-9)
        np.testing.assert_allclose(t4.N @ Y, u, atol=1e-9)  # the others carry the whole wrench


@pytest.mark.xfail(
    strict=True,
    reason="the MPC has no sub_available input: its thrust and cone rows use the full N⁺, so after a loss "
    "the reallocated thrusts can leave the limits (measured: 54.0 N > 40 N, 62.6° > 55° on tetra4)",
)
def test_after_a_loss_the_mpc_wrench_stays_within_what_the_others_can_push():
    t4 = load_assembly(str(ASSEMBLIES / "tetra4.yaml"))
    sc = load_scenario({"base": "hover", "reference": {"position": {"center": [3.0, -2.0, 3.0]}}})
    drv = MpcStepper(MpcController(t4, sc.trajectory, _config(osqp_max_iter=4000)))
    x = sc.initial_payload_state()
    for k in range(10):
        u = drv.step(k / 64, x)
    T, Y, _ = _lost_one(t4, u, 3)
    tilt = np.degrees(np.arccos(np.clip(Y.reshape(-1, 3)[:, 2] / np.maximum(T, 1e-12), -1, 1)))
    assert np.all(T <= t4.planned_thrust_max + 1e-3)
    assert np.all(np.delete(tilt, 3) <= 55.0 + 1e-3)


# --------------------------------------------------------------------- closed loop: the comparison


@pytest.mark.slow
@pytest.mark.parametrize(("scenario", "duration"), [("hover", 15.0), ("independent-6d", 30.0)])
def test_mpc_is_competent_on_the_nominal_model(scenario, duration):
    """Same plant, initial errors and reference: the MPC's errors within 1.25x of the TLC's (or better)."""
    tlc = cached_run("prototype", scenario, duration, "tlc")
    mpc = cached_run("prototype", scenario, duration, "mpc")
    assert mpc.status is ExitStatus.COMPLETE, mpc.message
    ep_t, eR_t = tracking_errors(tlc.log)
    ep_m, eR_m = tracking_errors(mpc.log)
    assert rms(ep_m) <= 1.25 * rms(ep_t), (rms(ep_m), rms(ep_t))
    assert rms(eR_m) <= 1.25 * rms(eR_t), (rms(eR_m), rms(eR_t))
    assert mpc.controller_statistics.fallbacks == 0
    assert mpc.summary["cone_violation_samples"] == 0
    assert mpc.summary["thrust_saturation_samples"] == 0
    # the 0 is real: every logged thrust command is inside [T_min, T_max] (counted here from the log)
    T_cmd = mpc.log["thrust_command"]
    assert ASM.planned_thrust_min.max() - 2e-3 <= T_cmd.min() and T_cmd.max() <= ASM.planned_thrust_max.min() + 2e-3, (
        T_cmd.min(),
        T_cmd.max(),
    )
    # and the counter counts: with the limits moved to the run's own quartiles, about half the samples are out,
    # and the count must equal the one made here, sample by sample and sub-aircraft by sub-aircraft
    lo, hi = np.percentile(T_cmd, [25.0, 75.0])
    # (built with dataclasses.replace: limits this tight could not hover with margin, so load_assembly refuses them)
    tight = replace(ASM, subs=tuple(replace(s, thrust_min=float(lo), thrust_max=float(hi)) for s in ASM.subs))
    out = sum(1 for row in T_cmd for T in row if T < lo or T > hi)
    assert out > 0.4 * T_cmd.size  # measured 11507 (hover), half of the samples x sub-aircraft
    assert summarize_run(mpc.log, tight)["thrust_saturation_samples"] == out


@pytest.mark.slow
def test_mpc_recovers_from_179_degrees():
    r = cached_run("prototype", "large-attitude-error", 20.0, "mpc")
    assert r.status is ExitStatus.COMPLETE, r.message
    e_p, e_R = tracking_errors(r.log)
    late = r.log["t"] >= 15.0
    assert e_R[late].max() < 1.0 and e_p[late].max() < 0.05


@pytest.mark.slow
@pytest.mark.parametrize(("controller", "pos_bound", "att_bound"), [("tlc", 0.3, 6.0), ("mpc", 1.0, 6.0)])
def test_both_controllers_stay_bounded_under_the_uncertainty_set(controller, pos_bound, att_bound):
    """hover-uncertain: unknown mass (+12 %), inertia (-30 %), COM error, wind, noise, PX4 lag.

    Bounds (m, deg, after 10 s): the TLC's integrators remove the offsets; the MPC has no
    integral action, so it settles at an offset (the next test predicts its size).
    """
    r = cached_run("prototype", "hover-uncertain", 30.0, controller)
    assert r.status is ExitStatus.COMPLETE, r.message
    e_p, e_R = tracking_errors(r.log)
    late = r.log["t"] >= 10.0
    assert e_p[late].max() < pos_bound
    assert e_R[late].max() < att_bound
    # bounded means settled too: the last 10 s vary little around their mean
    assert np.ptp(e_p[r.log["t"] >= 20.0]) < 0.1


@pytest.mark.slow
def test_mpc_offset_under_uncertainty_matches_its_cause():
    """The MPC's steady height error is the unknown weight over its position stiffness m_bel ω²."""
    r = cached_run("prototype", "hover-uncertain", 30.0, "mpc")
    plant, model = r.ava.plant_assembly, r.ava.controller_assembly
    omega = load_mpc_config().q_pos ** 0.25  # rad/s, the position loop's natural frequency (mpc.yaml)
    predicted = -(plant.m_t - model.m_t) * plant.gravity / (model.m_t * omega**2)  # m, below the target
    late = r.log["t"] >= 15.0
    e_z = (r.log["p0"][late, 2] - r.log["p0_ref"][late, 2]).mean()
    assert predicted < -0.4  # the scenario's mass error is large enough to show
    assert e_z == pytest.approx(predicted, rel=0.3), (e_z, predicted)
