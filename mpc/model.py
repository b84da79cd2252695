"""The MPC's prediction model: eqs. (1)-(2) as CasADi expressions, from ``ava_drake.eom``.

The accelerations come from :func:`ava_drake.eom.payload_accelerations` evaluated with
:class:`ava_drake.eom.CasadiOps` — the same function the Drake plant evaluates with numpy,
so the physics has one source. This module adds only the time discretisation and the
error-state linearisation the MPC needs:

- discrete step over ``dt`` (wrench held): a second-order Lie-group scheme — the angular
  velocity by the midpoint rule, ``R⁺ = R cay(dt w_mid)`` (the Cayley map keeps R on
  SO(3) exactly and is smooth at 0, so CasADi's derivatives exist everywhere), the
  translation by the midpoint rule with the midpoint attitude;
- state ``x = (p, v, R, w)`` (18 numbers: R row-major); error state
  ``δx = (δp, δv, δθ, δw)`` (12) with ``R = R̄ exp(δθ^)`` — attitude as an error state on
  SO(3), never Euler angles;
- ``linearize(x0, U, d=None)``: the nominal rollout from x0 under the input sequence U and, for each
  stage, ``δx_{k+1} = A_k δx_k + B_k δu_k`` (CasADi Jacobians at δ = 0), in one call. ``d`` (6) is a
  disturbance wrench held over the horizon — ``d_f_W`` (N, world) and ``d_tau_P`` (N·m, payload frame), as
  :func:`ava_drake.eom.payload_accelerations` takes them — a parameter of the CasADi function (zero if
  None), so a new value needs no rebuild.

Numerics: the horizon's function is compiled to C with the system compiler and cached by a hash of its
generated source (:mod:`mpc.codegen`; CasADi's VM, with one warning, when there is no compiler). The
expressions, and so the physics, are the same either way.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ava_drake import eom
from ava_drake.params import Assembly
from ava_drake.rotations import cayley_casadi as _cayley
from ava_drake.rotations import hat_casadi as _hat

from .codegen import compiled

NX, NDX, NU, ND = 18, 12, 6, 6


class PayloadModel:
    """Discrete-time payload model of the controller's copy of the assembly."""

    def __init__(self, assembly: Assembly, dt: float, horizon: int):
        self.assembly = assembly
        self.dt = dt
        self.N = horizon
        ops = eom.CasadiOps()
        m_t, M_t, M_t_inv, g = assembly.m_t, ca.DM(assembly.M_t), ca.DM(assembly.M_t_inv), assembly.gravity

        self._accel = (
            lambda R, w, u, d: eom.payload_accelerations(  # noqa: E731
                m_t, M_t, M_t_inv, g, R, w, u[0:3], u[3:6], d[0:3], d[3:6], ops=ops
            )
        )
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", NU)
        d = ca.SX.sym("d", ND)  # disturbance: d_f_W (N, world), d_tau_P (N·m, payload frame)
        p, v, R, w = x[0:3], x[3:6], ca.reshape(x[6:15], 3, 3).T, x[15:18]
        self.step_d = self.make_step(dt)  # one step under the disturbance d
        self.step = ca.Function("step", [x, u], [self.step_d(x, u, ca.DM.zeros(ND))])

        # error-state Jacobians at the nominal (x, u)
        dx = ca.SX.sym("dx", NDX)
        du = ca.SX.sym("du", NU)
        R_pert = ca.mtimes(R, ca.DM.eye(3) + _hat(dx[6:9]))  # first order in δθ: enough for the Jacobian
        x_pert = ca.vertcat(p + dx[0:3], v + dx[3:6], ca.reshape(R_pert.T, 9, 1), w + dx[9:12])
        xn_pert = self.step_d(x_pert, u + du, d)
        xn = self.step_d(x, u, d)
        Rn_pert = ca.reshape(xn_pert[6:15], 3, 3).T
        Rn = ca.reshape(xn[6:15], 3, 3).T
        S = ca.mtimes(Rn.T, Rn_pert)
        dth = 0.5 * ca.vertcat(S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1])
        g_err = ca.vertcat(xn_pert[0:3] - xn[0:3], xn_pert[3:6] - xn[3:6], dth, xn_pert[15:18] - xn[15:18])
        A = ca.substitute(ca.jacobian(g_err, dx), ca.vertcat(dx, du), ca.DM.zeros(NDX + NU))
        B = ca.substitute(ca.jacobian(g_err, du), ca.vertcat(dx, du), ca.DM.zeros(NDX + NU))
        # structural non-zeros of A_k and B_k (the same at every stage): the QP's fixed pattern
        self.A_mask = np.array(ca.DM(A.sparsity(), 1)).astype(bool)
        self.B_mask = np.array(ca.DM(B.sparsity(), 1)).astype(bool)

        # the whole horizon in one call: rollout and Jacobians. mapaccum makes it a loop over one stage's
        # code (24 unrolled copies compile ~15x slower and run no faster)
        roll = ca.Function("stage_acc", [x, u, d], [xn, ca.vertcat(ca.vec(A), ca.vec(B))]).mapaccum("roll", horizon)
        x0 = ca.MX.sym("x0", NX)
        U = ca.MX.sym("U", NU, horizon)
        d0 = ca.MX.sym("d", ND)
        Xs, AB = roll(x0, U, ca.repmat(d0, 1, horizon))
        nA = NDX * NDX
        # one flat output: a single conversion to numpy (DM.full() costs ~65 ns per element)
        flat = ca.densify(ca.vertcat(x0, ca.vec(Xs), ca.vec(AB[:nA, :]), ca.vec(AB[nA:, :])))
        self._lin_fn = ca.Function("ava_mpc_linearize", [x0, U, d0], [flat])
        self._lin = compiled(self._lin_fn)  # C through ctypes, or CasADi's VM without a compiler
        self._d0 = np.zeros(ND)

    def make_step(self, dt: float) -> ca.Function:
        """The discrete step ``x⁺ = step_d(x, u, d)`` over ``dt`` (s), wrench and disturbance held: the MPC
        predicts with it at its ``dt``, the offset-free estimator at the update period."""
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", NU)
        d = ca.SX.sym("d", ND)
        p, v, R, w = x[0:3], x[3:6], ca.reshape(x[6:15], 3, 3).T, x[15:18]
        _, alpha0 = self._accel(R, w, u, d)
        w_mid = w + 0.5 * dt * alpha0
        R_mid = ca.mtimes(R, _cayley(0.5 * dt * w_mid))
        a_mid, alpha_mid = self._accel(R_mid, w_mid, u, d)
        w_next = w + dt * alpha_mid
        R_next = ca.mtimes(R, _cayley(dt * w_mid))
        v_next = v + dt * a_mid
        p_next = p + dt * v + 0.5 * dt * dt * a_mid
        x_next = ca.vertcat(p_next, v_next, ca.reshape(R_next.T, 9, 1), w_next)
        return ca.Function("step_d", [x, u, d], [x_next])

    def linearize(
        self, x0: np.ndarray, U: np.ndarray, d: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nominal states X [N+1, 18], A [N, 12, 12], B [N, 12, 6] for inputs U [N, 6] (N, N·m) from x0 (18),
        under the disturbance ``d`` (6: d_f_W in N, world; d_tau_P in N·m, payload frame; zero if None)."""
        N = self.N
        # U [N, 6] row-major is U.T [6, N] column-major: the flat order CasADi reads
        flat = self._lin(x0, U.reshape(-1), self._d0 if d is None else d).copy()
        nX, nA = NX * (N + 1), NDX * NDX * N
        X = flat[:nX].reshape(N + 1, NX)  # column-major vec of [18, N+1] = rows of X
        A = flat[nX : nX + nA].reshape(N * NDX, NDX).reshape(N, NDX, NDX).transpose(0, 2, 1)
        B = flat[nX + nA :].reshape(N * NU, NDX).reshape(N, NU, NDX).transpose(0, 2, 1)
        return X, A, B

    @staticmethod
    def pack(p: np.ndarray, v: np.ndarray, R: np.ndarray, w: np.ndarray) -> np.ndarray:
        return np.concatenate([p, v, np.asarray(R).reshape(9), w])
