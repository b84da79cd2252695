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

from .config import MpcConfig, load_mpc_config
from .dense_qp import CondensedMpcQp
from .model import NDX, NU, PayloadModel
from .qp import LtvMpcQp, QpStart, SolveInfo


class MpcController(LeafSystem):
    """Linear time-varying MPC of the payload (real-time iteration), discrete at ``period``.

    .. pydrake_system::

        name: MpcController
        input_ports:
        - payload_state
        - reference
        output_ports:
        - wrench_command
        - controller_statistics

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
    The reference over the horizon is previewed from the scenario's trajectory. Thrust limits
    and joint cones are enforced on the allocator's thrust vectors ``N⁺ u`` (see ``mpc/qp.py``).
    The model is the controller's copy of the assembly; it leaves out the sub-aircraft attitude
    lag, as the paper's MPC does.

    Input ports:
      - ``payload_state`` (13): measured payload state (``ava_drake.state``), required.
      - ``reference`` (19): the current reference (``ava_drake.state``), required; the
        horizon's preview comes from the same trajectory.

    Output ports:
      - ``wrench_command`` (6): u_0d = (F_0d in N, tau_0d in N·m), F1, held between updates.
      - ``controller_statistics`` (9): steps, fallbacks, OSQP iterations and status of the latest
        update, its wall time (s) and phase times (s) (``ava_drake.systems.statistics``).

    State, all in the Context (discrete): the held wrench; the plan (N×6: N, N·m) and the time it
    was made (s); OSQP's start for the next solve (its duals, the unfinished iterate after a
    fallback, its rho); the statistics. :class:`MpcMemory` is that state as one value. The OSQP
    workspace and the CasADi functions are caches: every solve is seeded from the Context, so
    one built diagram runs twice, or under several Contexts, with identical results.
    """

    def __init__(
        self, assembly: Assembly, trajectory: Trajectory, config: MpcConfig | None = None, warm_start: bool = True
    ):
        super().__init__()
        self.cfg = cfg = config or load_mpc_config()
        self.warm_start = warm_start
        self.period = cfg.period  # s, of the periodic update
        self.assembly = assembly
        self.trajectory = trajectory
        self.model = PayloadModel(assembly, cfg.dt, cfg.horizon)
        self.N = N = cfg.horizon
        self._m_t, self._M_t, self._g = assembly.m_t, assembly.M_t.copy(), assembly.gravity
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
        self._state_port = self.DeclareVectorInputPort("payload_state", PAYLOAD_STATE_SIZE)
        self._ref_port = self.DeclareVectorInputPort("reference", REFERENCE_SIZE)
        self.DeclarePeriodicDiscreteUpdateEvent(cfg.period, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)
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

    def _feedforward(self, refs: np.ndarray, R_nom: np.ndarray) -> np.ndarray:
        """Inverse dynamics of the references [K,19] (eqs. 1-2) with nominal attitudes [K,3,3]: u_ref [K,6], F1."""
        acc = refs[:, 6:9] + np.array([0.0, 0.0, self._g])
        F = self._m_t * np.einsum("kji,kj->ki", R_nom, acc)
        w, alpha = refs[:, 13:16], refs[:, 16:19]
        tau = alpha @ self._M_t.T + np.cross(w, w @ self._M_t.T)  # [K, 3] batch: numpy broadcasts
        return np.concatenate([F, tau], axis=1)

    def step(self, memory: MpcMemory, t: float, x_meas: np.ndarray) -> MpcStep:
        """One MPC step at time t (s) from the measured ``payload_state`` and the memory of the steps
        before; returns the wrench, the new memory and the solve's record. A pure function of its
        arguments (the OSQP workspace is seeded from ``memory``)."""
        N, dt = self.N, self.cfg.dt
        R = quat_to_rotmat(x_meas[Q])
        x0 = self.model.pack(x_meas[P], x_meas[V], R, x_meas[W])
        refs = self.trajectory.eval_many(t + dt * np.arange(N + 1))
        R_ref = quat_to_rotmat_batch(refs[:, 9:13])
        # the wrench of stage k is held over [t_k, t_k+1): its feedforward is taken at the midpoint
        refs_mid = self.trajectory.eval_many(t + dt * (np.arange(N) + 0.5))
        start = memory.start
        if memory.plan is None or not self.warm_start:
            # cold: linearise about the reference's feedforward (no memory of the last solve)
            U_nom = self._feedforward(refs_mid, quat_to_rotmat_batch(refs_mid[:, 9:13]))
        else:
            s = int(math.floor((t - memory.plan_t) / dt + 1e-9))
            U_nom = memory.plan[np.minimum(np.arange(N) + s, N - 1)]
            if not memory.continue_iterate:
                # the nominal is the previous plan (shifted), so δ = 0 is the primal guess; the duals
                # (which constraints are active, at what price) move with it
                start = QpStart(np.zeros(self.qp.nz), self.qp.shift_duals(start.y, s), start.rho)
        t1 = time.perf_counter()
        X, A, B = self.model.linearize(x0, U_nom)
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
        g_u = (U_nom - self._feedforward(refs_mid, Rk[:N])) @ self._Ru.T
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

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        tic = time.perf_counter()
        out = self.step(self.memory_of(context), context.get_time(), self._state_port.Eval(context))
        self._write_memory(discrete_state, out.memory)
        discrete_state.get_mutable_vector(self._xd).SetFromVector(out.wrench)
        stats = next_statistics(
            context.get_discrete_state(self._stats).get_value(),
            time.perf_counter() - tic,
            iterations=out.info.iterations,
            status=out.info.status_value,
            fallback=not out.info.solved,
            phases=out.phases,
        )
        discrete_state.get_mutable_vector(self._stats).SetFromVector(stats)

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

    def __init__(self, controller: MpcController):
        self.controller = controller
        self.context = controller.CreateDefaultContext()
        self._x_port = controller.GetInputPort("payload_state")
        self._ref_port = controller.GetInputPort("reference")
        self.iterations: list[int] = []
        self.statuses: list[str] = []
        self.step_times: list[float] = []  # s
        self.phase_times: dict[str, list[float]] = {name: [] for name in PHASE_NAMES}

    def step(self, t: float, x_meas: np.ndarray) -> np.ndarray:
        """One periodic update at time t (s) from ``payload_state`` x_meas; returns the wrench (N, N·m)."""
        c = self.controller
        self.context.SetTime(t)
        self._x_port.FixValue(self.context, np.asarray(x_meas, dtype=float))
        self._ref_port.FixValue(self.context, c.trajectory.eval_many(np.array([t]))[0])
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
