"""The payload-level LTV-MPC as a Drake system, with the TLC's ports."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from ava_drake.osqp_status import status_label
from ava_drake.params import Assembly
from ava_drake.rotations import quat_to_rotmat, quat_to_rotmat_batch, so3_log_batch, so3_right_jacobian_inv_batch
from ava_drake.state import PAYLOAD_STATE_SIZE, REFERENCE_SIZE, P, Q, V, W
from ava_drake.systems.statistics import (
    FALLBACKS,
    ITERATIONS,
    PHASE_NAMES,
    PHASES,
    STATUS,
    STEP_TIME,
    declare_statistics,
    next_statistics,
)
from ava_drake.trajectories import Trajectory

from .codegen import compiled
from .config import MpcConfig, MpcConfigError, load_mpc_config
from .dense_qp import CondensedMpcQp
from .model import ND, NDX, NU, PayloadModel
from .qp import LtvMpcQp, QpStart, SolveInfo

DIST_SIZE = ND + PAYLOAD_STATE_SIZE + NU + 1  # the offset-free estimator's state: d̂, x_prev, u_prev, set


class MpcController(LeafSystem):
    """Linear time-varying MPC of the payload (real-time iteration), discrete at ``period``.

    .. pydrake_system::

        name: MpcController
        input_ports:
        - payload_state
        - reference
        - reference_preview
        output_ports:
        - wrench_command
        - controller_statistics
        - disturbance_estimate

    Every period: roll the CasADi model (``mpc/model.py``, physics from ``ava_drake.eom``)
    forward from the measured state under the previous plan, linearise it along that
    rollout (error state on SO(3)), update the OSQP problem's values (``mpc/qp.py``: set up
    once, fixed sparsity), warm-start, solve, check the status. Warm start means both halves
    of the previous solution: its plan, shifted, is the new linearisation point (so the QP's
    δ = 0 is the old plan), and its duals seed OSQP. ``warm_start=False`` is a true cold
    start: the reference feedforward as the linearisation point and OSQP from zero. A solution is used
    under the policy shared with the bounded allocator (:func:`ava_drake.osqp_status.usable_solution`:
    ``solved`` only, not ``solved inaccurate``); otherwise
    the previous plan, shifted, is applied instead (a *fallback*, counted in the statistics). After a
    fallback the next solve starts from OSQP's unfinished iterate, not from the shifted plan's duals:
    the real-time iteration goes on where it stopped.
    The reference over the horizon comes through the ``reference_preview`` port (the reference source
    samples it at :attr:`preview_offsets`); while a safe mode overrides the reference (the
    ``reference`` port then differs from the preview's first sample) the current reference is held
    over the horizon. Thrust limits
    and joint cones are enforced on the allocator's thrust vectors ``N⁺ u`` (see ``mpc/qp.py``).
    The model is the controller's copy of the assembly; it leaves out the sub-aircraft attitude
    lag, as the paper's MPC does.

    **Offset-free** (``offset_free=True``, the controller ``mpc-of``): every update first estimates
    an additive force (world) and torque (payload frame) disturbance d̂ from the one-step prediction
    error of the velocity and the angular rate: the model (the same discrete step, over one period,
    from the last measured state under the wrench applied since) predicts v and ω; with the
    innovation ``e``, ``d̂ ← d̂ + β (m_t e_v, M_t e_ω) / period``, ``β = 1 − exp(−ω_d period)``: a
    first-order estimate of bandwidth ω_d (``disturbance_bandwidth``, rad/s) per axis, clipped to
    ``disturbance_force_max``/``disturbance_torque_max``. d̂ enters the prediction additively
    (``eom.payload_accelerations``' d_f and d_τ: the QP's sparsity does not change) and the input
    cost's target: the steady-state input ``u_ss`` that holds the reference under d̂, so the
    reference with ``u_ss`` is an equilibrium of the model at zero cost and the plan settles on it.

    **Deadline** (``compute_delay``): None (default) applies each step's wrench at its own time, as
    if computed in no time (deterministic). A number (s) or ``"measured"`` (the step's wall time,
    as on the aircraft: runs then differ) applies it that much later, on the PX4 rate grid
    (``assembly.px4.rate_period``); a step whose delay reaches the period overruns: the previous
    plan's next input is applied instead, and the overrun is counted in the statistics. The
    initialisation update (the first plan, made before the clock runs) has no deadline.

    Input ports:
      - ``payload_state`` (13): measured payload state (``ava_drake.state``), required.
      - ``reference`` (19): the current reference (``ava_drake.state``), required.
      - ``reference_preview`` (19·(2N+1)): the reference at t + :attr:`preview_offsets` (s), stacked
        sample by sample (``ReferenceSource(preview_offsets=...)``), required.

    Output ports:
      - ``wrench_command`` (6): u_0d = (F_0d in N, tau_0d in N·m), F1, held between updates.
      - ``controller_statistics`` (10): steps, fallbacks, OSQP iterations and status of the latest
        update, its wall time (s), phase times (s) and overruns (``ava_drake.systems.statistics``).
      - ``disturbance_estimate`` (6): d̂ = (d_f_W in N, d_tau_P in N·m) after the latest update
        (zeros for the plain MPC).

    State, all in the Context (discrete): the held wrench; the plan (N×6: N, N·m) and the time it
    was made (s); OSQP's start for the next solve (its duals, the unfinished iterate after a
    fallback, its rho); the statistics; the disturbance estimate with the last measured state and
    the wrench applied since; a wrench waiting for its application time (``compute_delay``).
    :class:`MpcMemory` is that state as one value. The OSQP workspace and the CasADi functions are
    caches: every solve is seeded from the Context, so
    one built diagram runs twice, or under several Contexts, with identical results.
    """

    def __init__(
        self,
        assembly: Assembly,
        trajectory: Trajectory | None = None,
        config: MpcConfig | None = None,
        warm_start: bool = True,
        *,
        offset_free: bool = False,
        compute_delay: float | str | None = None,
    ):
        """``trajectory``: what :class:`MpcStepper` previews when it drives the controller outside a diagram
        (in a diagram the preview comes through ``reference_preview``)."""
        super().__init__()
        self.cfg = cfg = config or load_mpc_config()
        self.warm_start = warm_start
        self.offset_free = bool(offset_free)
        if compute_delay is not None and compute_delay != "measured":
            if isinstance(compute_delay, bool) or not isinstance(compute_delay, (int, float)):
                raise MpcConfigError(
                    f"compute_delay {compute_delay!r}: give None, a delay in seconds >= 0, or 'measured'"
                )
            if not math.isfinite(compute_delay) or compute_delay < 0:
                raise MpcConfigError(f"compute_delay {compute_delay}: a delay must be a finite number of seconds >= 0")
        self.compute_delay = compute_delay
        self.period = cfg.period  # s, of the periodic update
        self.assembly = assembly
        self.trajectory = trajectory
        self.model = PayloadModel(assembly, cfg.dt, cfg.horizon)
        self.N = N = cfg.horizon
        self.preview_offsets = 0.5 * cfg.dt * np.arange(2 * N + 1)  # s: the stages t + k dt and their midpoints
        self._m_t, self._M_t, self._g = assembly.m_t, assembly.M_t.copy(), assembly.gravity
        # the offset-free estimator: the model's own step over one period, its gain and its clip
        self._predict = compiled(self.model.make_step(cfg.period)) if offset_free else None  # C, as the horizon's
        self._beta = 1.0 - math.exp(-cfg.disturbance_bandwidth * cfg.period)
        arm = max(float(np.linalg.norm(sub.h_P)) for sub in assembly.subs)  # m
        weight = assembly.m_t * assembly.gravity  # N
        self._d_max = np.concatenate(
            [np.full(3, cfg.disturbance_force_max * weight), np.full(3, cfg.disturbance_torque_max * weight * arm)]
        )
        self._Tmin, self._Tmax = assembly.planned_thrust_min.copy(), assembly.planned_thrust_max.copy()
        qp_args = (N, assembly.n, assembly.N_pinv, np.array([s.cone_half_angle for s in assembly.subs]))
        if cfg.qp_solver == "daqp":
            self.qp = CondensedMpcQp(
                *qp_args,
                assembly.planned_thrust_max,
                warm_start=warm_start,
                max_iter=cfg.osqp_max_iter,
                constraint_stages=cfg.constraint_stages,
                A_mask=self.model.A_mask,
                B_mask=self.model.B_mask,
                screen_margin=cfg.daqp_screen_margin,
            )
        else:
            self.qp = LtvMpcQp(
                *qp_args,
                assembly.planned_thrust_max,
                warm_start=warm_start,
                max_iter=cfg.osqp_max_iter,
                eps=cfg.osqp_eps,
                constraint_stages=cfg.constraint_stages,
                A_mask=self.model.A_mask,
                B_mask=self.model.B_mask,
            )
        dt = cfg.dt
        self._Qx = np.diag(np.repeat([cfg.q_pos, cfg.q_vel, cfg.q_att, cfg.q_rate], 3)) * dt
        Minv = assembly.M_t_inv
        Ru = np.zeros((NU, NU))
        Ru[0:3, 0:3] = np.eye(3) * cfg.r_acc / self._m_t**2
        Ru[3:6, 3:6] = cfg.r_acc * Minv @ Minv
        self._Ru = Ru * dt
        # terminal cost: discrete Riccati solution of the model linearised in hover
        x_h = self.model.pack(np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3))
        u_h = np.array([0, 0, self._m_t * self._g, 0, 0, 0.0])
        _, A_h, B_h = self.model.linearize(x_h, np.tile(u_h, (N, 1)))
        self._P_N = scipy.linalg.solve_discrete_are(A_h[0], B_h[0], self._Qx, self._Ru)
        start = self.qp.initial_start()
        # discrete-state groups (the Context's copy of MpcMemory, plus the held wrench and statistics)
        self._xd = self.DeclareDiscreteState(BasicVector(np.zeros(NU)))  # wrench, N and N·m
        self._meta = self.DeclareDiscreteState(BasicVector(np.array([0.0, 0.0, 0.0, start.rho])))
        self._plan_index = self.DeclareDiscreteState(BasicVector(np.zeros(NU * N)))
        self._x_index = self.DeclareDiscreteState(BasicVector(start.x))
        self._y_index = self.DeclareDiscreteState(BasicVector(start.y))
        self._stats = declare_statistics(self)
        # d̂ (6: N, N·m), the last measured state (13), the wrench applied since (6), and whether they are set
        self._dist = self.DeclareDiscreteState(BasicVector(np.zeros(DIST_SIZE)))
        # a wrench waiting for its time (compute_delay): [waiting, apply at (s), wrench (6)]
        self._pending = self.DeclareDiscreteState(BasicVector(np.zeros(2 + NU)))
        self._state_port = self.DeclareVectorInputPort("payload_state", PAYLOAD_STATE_SIZE)
        self._ref_port = self.DeclareVectorInputPort("reference", REFERENCE_SIZE)
        self._preview_port = self.DeclareVectorInputPort("reference_preview", REFERENCE_SIZE * (2 * N + 1))
        self.DeclarePeriodicDiscreteUpdateEvent(cfg.period, 0.0, self._update)
        # the first plan is made before the clock runs (on the aircraft: before arming): no deadline
        self.DeclareInitializationDiscreteUpdateEvent(lambda ctx, state: self._update(ctx, state, deadline=False))
        if compute_delay is not None:
            # a delayed wrench reaches the output on the PX4 rate grid (the nodes' setpoint tick)
            self._apply_period = assembly.px4.rate_period
            self.DeclarePeriodicDiscreteUpdateEvent(self._apply_period, 0.0, self._apply)
        self.DeclareVectorOutputPort(
            "disturbance_estimate",
            ND,
            lambda ctx, out: out.SetFromVector(ctx.get_discrete_state(self._dist).get_value()[0:ND]),
            prerequisites_of_calc={self.discrete_state_ticket(self._dist)},
        )
        self.DeclareVectorOutputPort(
            "wrench_command", NU, self._calc, prerequisites_of_calc={self.discrete_state_ticket(self._xd)}
        )

    # ----------------------------------------------------------------- the memory

    def initial_memory(self) -> MpcMemory:
        """The memory before the first step: no plan, OSQP from zero at its initial rho."""
        start = self.qp.initial_start()
        return MpcMemory(None, 0.0, start, False)

    def memory(self, root_context: Context) -> MpcMemory:
        """The controller's memory as kept in ``root_context`` (a diagram's root Context, or its own): a copy."""
        m = self.memory_of(self.GetMyContextFromRoot(root_context))
        plan = None if m.plan is None else m.plan.copy()
        return MpcMemory(plan, m.plan_t, QpStart(m.start.x.copy(), m.start.y.copy(), m.start.rho), m.continue_iterate)

    def set_memory(self, root_context: Context, memory: MpcMemory) -> None:
        """Write ``memory`` into ``root_context`` (tests: a plan taken as made at another time, say)."""
        ctx = self.GetMyContextFromRoot(root_context)
        state = ctx.get_mutable_discrete_state()
        self._write_memory(state, memory)

    def _write_memory(self, state: DiscreteValues, memory: MpcMemory) -> None:
        has_plan = memory.plan is not None
        state.get_mutable_vector(self._meta).SetFromVector(
            [float(has_plan), memory.plan_t, float(memory.continue_iterate), memory.start.rho]
        )
        if has_plan:
            state.get_mutable_vector(self._plan_index).SetFromVector(np.asarray(memory.plan).reshape(-1))
        state.get_mutable_vector(self._x_index).SetFromVector(memory.start.x)
        state.get_mutable_vector(self._y_index).SetFromVector(memory.start.y)

    # ----------------------------------------------------------------- the step

    def _feedforward(self, refs: np.ndarray, R_nom: np.ndarray, d: np.ndarray | None = None) -> np.ndarray:
        """Inverse dynamics of the references [K,19] (eqs. 1-2) with nominal attitudes [K,3,3] under the
        disturbance d (6; None: none): u_ref [K,6], F1 — with d, the steady-state input that holds the
        reference."""
        acc = refs[:, 6:9] + np.array([0.0, 0.0, self._g])
        f_W = self._m_t * acc if d is None else self._m_t * acc - d[0:3]
        F = np.einsum("kji,kj->ki", R_nom, f_W)
        w, alpha = refs[:, 13:16], refs[:, 16:19]
        tau = alpha @ self._M_t.T + np.cross(w, w @ self._M_t.T)  # [K, 3] batch: numpy broadcasts
        if d is not None:
            tau = tau - d[3:6]
        return np.concatenate([F, tau], axis=1)

    def preview(self, trajectory: Trajectory, t: float) -> np.ndarray:
        """What ``reference_preview`` carries at time t (s) for ``trajectory``: [2N+1, 19]."""
        return trajectory.eval_many(t + self.preview_offsets)

    def step(
        self,
        memory: MpcMemory,
        t: float,
        x_meas: np.ndarray,
        preview: np.ndarray | None = None,
        d: np.ndarray | None = None,
    ) -> MpcStep:
        """One MPC step at time t (s) from the measured ``payload_state``, the reference ``preview``
        [2N+1, 19] (None: from the controller's trajectory), the disturbance estimate d (6; None: none)
        and the memory of the steps before; returns the wrench, the new memory and the solve's record.
        A pure function of its arguments (the OSQP workspace is seeded from ``memory``)."""
        N = self.N
        R = quat_to_rotmat(x_meas[Q])
        x0 = self.model.pack(x_meas[P], x_meas[V], R, x_meas[W])
        if preview is None:
            if self.trajectory is None:
                raise MpcConfigError("MpcController.step: no preview given and no trajectory to preview from")
            preview = self.preview(self.trajectory, t)
        refs = preview[0::2]  # t + k dt, k = 0..N
        R_ref = quat_to_rotmat_batch(refs[:, 9:13])
        # the wrench of stage k is held over [t_k, t_k+1): its feedforward is taken at the midpoint
        refs_mid = preview[1::2]
        start = memory.start
        if memory.plan is None or not self.warm_start:
            # cold: linearise about the reference's feedforward (no memory of the last solve)
            U_nom = self._feedforward(refs_mid, quat_to_rotmat_batch(refs_mid[:, 9:13]), d)
        else:
            s = int(math.floor((t - memory.plan_t) / self.cfg.dt + 1e-9))
            U_nom = memory.plan[np.minimum(np.arange(N) + s, N - 1)]
            if not memory.continue_iterate:
                # the nominal is the previous plan (shifted), so δ = 0 is the primal guess; the duals
                # (which constraints are active, at what price) move with it
                start = QpStart(np.zeros(self.qp.nz), self.qp.shift_duals(start.y, s), start.rho)
        t1 = time.perf_counter()
        X, A, B = self.model.linearize(x0, U_nom, d)
        t2 = time.perf_counter()
        Rk = X[:, 6:15].reshape(N + 1, 3, 3)
        # stage errors r_k and their Jacobians J_k, k = 1..N
        E = np.einsum("kji,kjl->kil", R_ref[1:], Rk[1:])  # R_refᵀ R̄
        phi = so3_log_batch(E)
        w_ref_body = np.einsum("kji,kj->ki", E, refs[1:, 13:16])  # R̄ᵀ R_ref w_ref
        r = np.concatenate(
            [X[1:, 0:3] - refs[1:, 0:3], X[1:, 3:6] - refs[1:, 3:6], phi, X[1:, 15:18] - w_ref_body], axis=1
        )
        J = np.broadcast_to(np.eye(NDX), (N, NDX, NDX)).copy()
        J[:, 6:9, 6:9] = so3_right_jacobian_inv_batch(phi)
        Qk = np.broadcast_to(self._Qx, (N, NDX, NDX)).copy()
        Qk[-1] = self._P_N
        JQ = np.einsum("kji,kjl->kil", J, Qk)
        H_x = JQ @ J
        g_x = np.einsum("kij,kj->ki", JQ, r)
        g_u = (U_nom - self._feedforward(refs_mid, Rk[:N], d)) @ self._Ru.T
        H_u = np.broadcast_to(self._Ru, (N, NU, NU))
        t3 = time.perf_counter()
        self.qp.update(A, B, H_x, g_x, H_u, g_u, U_nom, self._Tmin, self._Tmax)
        t4 = time.perf_counter()
        z, info, end = self.qp.solve(start)
        t5 = time.perf_counter()
        if info.solved:
            _, dU = self.qp.split(z)
            U = U_nom + dU
            # the next solve starts from this solution's duals (shifted then)
            new = MpcMemory(U, t, QpStart(np.zeros(self.qp.nz), end.y, end.rho), False)
        else:
            U = U_nom  # the previous plan, shifted
            # the next solve goes on from OSQP's unfinished iterate (real-time iteration)
            new = MpcMemory(U, t, end, True)
        return MpcStep(U[0].copy(), new, info, (t2 - t1, t3 - t2, t4 - t3, t5 - t4))

    def estimate_disturbance(self, dist: np.ndarray, x_meas: np.ndarray) -> np.ndarray:
        """The offset-free estimate after one more period: d̂ (6) from the estimator's state ``dist``
        (:data:`DIST_SIZE`: d̂, the last measured state, the wrench applied since, set or not) and the
        measured ``payload_state`` now. The model predicts v and ω over the period; the innovation moves
        d̂ by β of the disturbance that explains it."""
        d = dist[0:ND]
        if dist[DIST_SIZE - 1] == 0.0:
            return d.copy()
        x_prev, u_prev = dist[ND : ND + PAYLOAD_STATE_SIZE], dist[ND + PAYLOAD_STATE_SIZE : DIST_SIZE - 1]
        x0 = self.model.pack(x_prev[P], x_prev[V], quat_to_rotmat(x_prev[Q]), x_prev[W])
        x1 = self._predict(x0, u_prev, d)  # a view of the function's buffer: read here, not kept
        T = self.cfg.period
        innovation = np.concatenate([self._m_t * (x_meas[V] - x1[3:6]), self._M_t @ (x_meas[W] - x1[15:18])]) / T
        return np.clip(d + self._beta * innovation, -self._d_max, self._d_max)

    def _update(self, context: Context, discrete_state: DiscreteValues, deadline: bool = True) -> None:
        tic = time.perf_counter()
        t = context.get_time()
        x_meas = self._state_port.Eval(context)
        dist = context.get_discrete_state(self._dist).get_value()
        d = self.estimate_disturbance(dist, x_meas) if self.offset_free else None
        preview = self._preview_port.Eval(context).reshape(2 * self.N + 1, REFERENCE_SIZE)
        reference = self._ref_port.Eval(context)
        if np.max(np.abs(reference - preview[0])) > 1e-9:
            # a safe mode overrides the reference: its current sample is held over the horizon
            preview = np.broadcast_to(reference, preview.shape)
        memory = self.memory_of(context)
        out = self.step(memory, t, x_meas, preview, d)
        self._write_memory(discrete_state, out.memory)
        step_time = time.perf_counter() - tic
        held = context.get_discrete_state(self._xd).get_value()
        pending = discrete_state.get_mutable_vector(self._pending)
        overrun = False
        applied = out.wrench
        if self.compute_delay is not None and deadline:
            delay = step_time if self.compute_delay == "measured" else float(self.compute_delay)
            if delay >= self.period:
                # too late for this period: the previous plan's next input, now (the solution is kept for the next step)
                overrun = True
                applied = self._previous_plan_input(memory, t, held)
                discrete_state.get_mutable_vector(self._xd).SetFromVector(applied)
                pending.SetAtIndex(0, 0.0)
            else:
                # the nodes get it on the first rate tick at or after t + delay; until then the held wrench stays
                ticks = math.ceil(delay / self._apply_period - 1e-9)
                apply_at = t + ticks * self._apply_period
                if ticks == 0:
                    discrete_state.get_mutable_vector(self._xd).SetFromVector(out.wrench)
                    pending.SetAtIndex(0, 0.0)
                else:
                    pending.SetFromVector(np.concatenate([[1.0, apply_at], out.wrench]))
                # over the coming period the plant gets the held wrench, then this one
                share = min(1.0, ticks * self._apply_period / self.period)
                applied = share * held + (1.0 - share) * out.wrench
        else:
            discrete_state.get_mutable_vector(self._xd).SetFromVector(out.wrench)
        if self.offset_free:
            discrete_state.get_mutable_vector(self._dist).SetFromVector(np.concatenate([d, x_meas, applied, [1.0]]))
        stats = next_statistics(
            context.get_discrete_state(self._stats).get_value(),
            step_time,
            iterations=out.info.iterations,
            status=out.info.status_value,
            fallback=not out.info.solved,
            phases=out.phases,
            overrun=overrun,
        )
        discrete_state.get_mutable_vector(self._stats).SetFromVector(stats)

    def _previous_plan_input(self, memory: MpcMemory, t: float, held: np.ndarray) -> np.ndarray:
        """The input the previous plan gives for time t (the held wrench if there is no plan)."""
        if memory.plan is None:
            return held.copy()
        s = int(math.floor((t - memory.plan_t) / self.cfg.dt + 1e-9))
        return np.array(memory.plan[min(max(s, 0), self.N - 1)])

    def _apply(self, context: Context, discrete_state: DiscreteValues) -> None:
        pending = context.get_discrete_state(self._pending).get_value()
        if pending[0] and context.get_time() >= pending[1] - 1e-12:
            discrete_state.get_mutable_vector(self._xd).SetFromVector(pending[2:])
            discrete_state.get_mutable_vector(self._pending).SetAtIndex(0, 0.0)

    def memory_of(self, context: Context) -> MpcMemory:
        """The memory in this system's own (sub)context (views of the Context's vectors: read, do not keep)."""
        meta = context.get_discrete_state(self._meta).get_value()
        plan = context.get_discrete_state(self._plan_index).get_value().reshape(self.N, NU) if meta[0] else None
        x = context.get_discrete_state(self._x_index).get_value()
        y = context.get_discrete_state(self._y_index).get_value()
        return MpcMemory(plan, float(meta[1]), QpStart(x, y, float(meta[3])), bool(meta[2]))

    def _calc(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._xd).get_value())


@dataclass(frozen=True)
class MpcMemory:
    """What one MPC step hands the next (kept in the Context's discrete state)."""

    plan: np.ndarray | None  # [N, 6] N and N·m, the last plan (None before the first step)
    plan_t: float  # s, when it was made
    start: QpStart  # OSQP's start for the next solve (duals of the last solution, or its unfinished iterate)
    continue_iterate: bool  # the last solve failed: go on from its iterate, unshifted


@dataclass(frozen=True)
class MpcStep:
    """One step's result: the wrench to apply, the memory for the next step, the solve's record."""

    wrench: np.ndarray  # (6,) N and N·m, F1
    memory: MpcMemory
    info: SolveInfo
    phases: tuple[float, float, float, float]  # s: linearise, cost, QP update, QP solve


class MpcStepper:
    """Drives one :class:`MpcController` step by step outside a diagram, through its own Context.

    Each :meth:`step` fixes the inputs, sets the time and applies the controller's periodic update
    to the Context, exactly as a simulator would (no initialisation event: the first step is the
    first periodic one). For tests and benchmarks: the statistics come from the Context as well.
    """

    def __init__(self, controller: MpcController, trajectory: Trajectory | None = None):
        self.controller = controller
        self.trajectory = trajectory if trajectory is not None else controller.trajectory
        if self.trajectory is None:
            raise MpcConfigError("MpcStepper: give the trajectory to preview (the controller has none)")
        self.context = controller.CreateDefaultContext()
        self._x_port = controller.GetInputPort("payload_state")
        self._ref_port = controller.GetInputPort("reference")
        self._preview_port = controller.GetInputPort("reference_preview")
        self.iterations: list[int] = []
        self.statuses: list[str] = []
        self.step_times: list[float] = []  # s
        self.phase_times: dict[str, list[float]] = {name: [] for name in PHASE_NAMES}

    def step(self, t: float, x_meas: np.ndarray) -> np.ndarray:
        """One periodic update at time t (s) from ``payload_state`` x_meas; returns the wrench (N, N·m)."""
        c = self.controller
        self.context.SetTime(t)
        self._x_port.FixValue(self.context, np.asarray(x_meas, dtype=float))
        preview = c.preview(self.trajectory, t)
        self._ref_port.FixValue(self.context, preview[0])
        self._preview_port.FixValue(self.context, preview.reshape(-1))
        update = c.EvalUniquePeriodicDiscreteUpdate(self.context)
        self.context.SetDiscreteState(update)
        s = self.statistics
        self.iterations.append(int(s[ITERATIONS]))
        self.statuses.append(status_label(int(s[STATUS])))
        self.step_times.append(float(s[STEP_TIME]))
        for j, name in enumerate(PHASE_NAMES):
            self.phase_times[name].append(float(s[PHASES][j]))
        return c.GetOutputPort("wrench_command").Eval(self.context).copy()

    @property
    def statistics(self) -> np.ndarray:
        """The ``controller_statistics`` vector (``ava_drake.systems.statistics``) now."""
        return self.controller.GetOutputPort("controller_statistics").Eval(self.context)

    @property
    def fallbacks(self) -> int:
        return int(self.statistics[FALLBACKS])

    @property
    def memory(self) -> MpcMemory:
        return self.controller.memory(self.context)

    @memory.setter
    def memory(self, memory: MpcMemory) -> None:
        self.controller.set_memory(self.context, memory)
