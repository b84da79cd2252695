"""The payload-level LTV-MPC as a Drake system, with the TLC's ports."""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.linalg
from pydrake.systems.framework import BasicVector, LeafSystem

from ava_drake.params import Assembly
from ava_drake.rotations import quat_to_rotmat, quat_to_rotmat_batch, so3_log_batch, so3_right_jacobian_inv_batch
from ava_drake.state import PAYLOAD_STATE_SIZE, REFERENCE_SIZE, P, Q, V, W
from ava_drake.trajectories import Trajectory

from .config import MpcConfig, load_mpc_config
from .model import NDX, NU, PayloadModel
from .qp import LtvMpcQp


class MpcController(LeafSystem):
    """Linear time-varying MPC of the payload (real-time iteration), discrete at ``period``.

    .. pydrake_system::

        name: MpcController
        input_ports:
        - payload_state
        - reference
        output_ports:
        - wrench_command

    Every period: roll the CasADi model (``mpc/model.py``, physics from ``ava_drake.eom``)
    forward from the measured state under the previous plan, linearise it along that
    rollout (error state on SO(3)), update the OSQP problem's values (``mpc/qp.py``: set up
    once, fixed sparsity), warm-start, solve, check the status. Warm start means both halves
    of the previous solution: its plan, shifted, is the new linearisation point (so the QP's
    δ = 0 is the old plan), and its duals seed OSQP. ``warm_start=False`` is a true cold
    start: the reference feedforward as the linearisation point and OSQP from zero. A solution is used
    under the policy shared with the bounded allocator (:func:`ava_drake.osqp_status.usable_solution`:
    ``solved`` only, not ``solved inaccurate``); otherwise
    the previous plan, shifted, is applied instead (a *fallback*, counted in :attr:`fallbacks`).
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

    Statistics (Python attributes, one simulation per instance): :attr:`step_times` (s),
    :attr:`iterations`, :attr:`statuses` (OSQP's own status names), :attr:`fallbacks`.
    """

    def __init__(
        self, assembly: Assembly, trajectory: Trajectory, config: MpcConfig | None = None, warm_start: bool = True
    ):
        super().__init__()
        self.cfg = cfg = config or load_mpc_config()
        self.warm_start = warm_start
        self.assembly = assembly
        self.trajectory = trajectory
        self.model = PayloadModel(assembly, cfg.dt, cfg.horizon)
        self.N = N = cfg.horizon
        self._m_t, self._M_t, self._g = assembly.m_t, assembly.M_t.copy(), assembly.gravity
        self._Tmin, self._Tmax = assembly.thrust_min.copy(), assembly.thrust_max.copy()
        self.qp = LtvMpcQp(
            N,
            assembly.n,
            assembly.N_pinv,
            np.array([s.cone_half_angle for s in assembly.subs]),
            assembly.thrust_max,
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
        self._plan: np.ndarray | None = None
        self._plan_t = 0.0
        self.step_times: list[float] = []
        self.iterations: list[int] = []
        self.statuses: list[str] = []
        self.fallbacks = 0
        self.phase_times: dict[str, list[float]] = {"linearize": [], "cost": [], "qp_update": [], "qp_solve": []}

        self._xd = self.DeclareDiscreteState(BasicVector(np.zeros(NU)))
        self._state_port = self.DeclareVectorInputPort("payload_state", PAYLOAD_STATE_SIZE)
        self._ref_port = self.DeclareVectorInputPort("reference", REFERENCE_SIZE)
        self.DeclarePeriodicDiscreteUpdateEvent(cfg.period, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)
        self.DeclareVectorOutputPort("wrench_command", NU, self._calc, prerequisites_of_calc={self.xd_ticket()})

    # ----------------------------------------------------------------- the step

    def _feedforward(self, refs: np.ndarray, R_nom: np.ndarray) -> np.ndarray:
        """Inverse dynamics of the references [K,19] (eqs. 1-2) with nominal attitudes [K,3,3]: u_ref [K,6], F1."""
        acc = refs[:, 6:9] + np.array([0.0, 0.0, self._g])
        F = self._m_t * np.einsum("kji,kj->ki", R_nom, acc)
        w, alpha = refs[:, 13:16], refs[:, 16:19]
        tau = alpha @ self._M_t.T + np.cross(w, w @ self._M_t.T)  # [K, 3] batch: numpy broadcasts
        return np.concatenate([F, tau], axis=1)

    def compute(self, t: float, x_meas: np.ndarray) -> np.ndarray:
        """One MPC step at time t (s) from the measured ``payload_state``; returns the wrench."""
        N, dt = self.N, self.cfg.dt
        tic = time.perf_counter()
        R = quat_to_rotmat(x_meas[Q])
        x0 = self.model.pack(x_meas[P], x_meas[V], R, x_meas[W])
        refs = self.trajectory.eval_many(t + dt * np.arange(N + 1))
        R_ref = quat_to_rotmat_batch(refs[:, 9:13])
        # the wrench of stage k is held over [t_k, t_k+1): its feedforward is taken at the midpoint
        refs_mid = self.trajectory.eval_many(t + dt * (np.arange(N) + 0.5))
        if self._plan is None or not self.warm_start:
            # cold: linearise about the reference's feedforward (no memory of the last solve)
            U_nom = self._feedforward(refs_mid, quat_to_rotmat_batch(refs_mid[:, 9:13]))
        else:
            s = int(math.floor((t - self._plan_t) / dt + 1e-9))
            U_nom = self._plan[np.minimum(np.arange(N) + s, N - 1)]
            self.qp.shift_duals(s)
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
        z, info = self.qp.solve()
        t5 = time.perf_counter()
        for key, dt_ in zip(self.phase_times, (t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=True):
            self.phase_times[key].append(dt_)
        self.iterations.append(info.iterations)
        self.statuses.append(info.status)
        if info.solved:
            _, dU = self.qp.split(z)
            U = U_nom + dU
        else:
            self.fallbacks += 1
            U = U_nom  # the previous plan, shifted
        self._plan, self._plan_t = U, t
        self.step_times.append(time.perf_counter() - tic)
        return U[0].copy()

    def _update(self, context, discrete_state):
        u = self.compute(context.get_time(), self._state_port.Eval(context))
        discrete_state.get_mutable_vector(self._xd).SetFromVector(u)

    def _calc(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._xd).get_value())

    def stats(self) -> dict[str, float]:
        """Compute time per step (median, p99, s), QP iterations, fallbacks."""
        st = np.array(self.step_times) if self.step_times else np.array([np.nan])
        it = np.array(self.iterations) if self.iterations else np.array([0])
        return {
            "steps": len(self.step_times),
            "step_time_median_s": float(np.median(st)),
            "step_time_p99_s": float(np.percentile(st, 99)),
            "qp_iterations_median": float(np.median(it)),
            "fallbacks": self.fallbacks,
            "variables": self.qp.nz,
            "constraints": self.qp.m,
        }
