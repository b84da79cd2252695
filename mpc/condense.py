"""The condensed QP's numerics as compiled CasADi functions (:mod:`mpc.codegen`): Riccati tail, condensed head,
and the expansion of a solution back to the whole horizon. Linear algebra only (no physics).

Layouts (numpy side, row-major, so arrays pass without transposes): ``A`` [N, 12, 12], ``B`` [N, 12, 6] (wrench
inputs), ``H_x`` [N, 12, 12], ``g_x`` [N, 12], ``H_u`` [N, 6, 6], ``g_u`` [N, 6]. The inputs of the condensed QP
are the scaled inputs ``δa = S⁻¹ δu`` (accelerations) of the first ``Nc`` stages; see :mod:`mpc.dense_qp`.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .codegen import CompiledFunction, VmFunction, compiled

NDX, NU = 12, 6

__all__ = ["Condenser"]


def _rm(v: ca.SX | ca.MX, rows: int, cols: int) -> ca.SX | ca.MX:
    """A [rows, cols] matrix from its row-major flat values."""
    return ca.reshape(v, cols, rows).T


def _chol_solve(M: ca.SX, rhs: ca.SX) -> ca.SX:
    """M⁻¹ rhs for a symmetric positive definite M (Cholesky, written out: SX has no factorisation to generate)."""
    n = M.shape[0]
    L = [[ca.SX(0) for _ in range(n)] for _ in range(n)]
    for j in range(n):
        s = M[j, j] - sum((L[j][k] * L[j][k] for k in range(j)), ca.SX(0))
        L[j][j] = ca.sqrt(s)
        for i in range(j + 1, n):
            L[i][j] = (M[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), ca.SX(0))) / L[j][j]
    cols = []
    for c in range(rhs.shape[1]):
        y = [ca.SX(0)] * n
        for i in range(n):
            y[i] = (rhs[i, c] - sum((L[i][k] * y[k] for k in range(i)), ca.SX(0))) / L[i][i]
        x = [ca.SX(0)] * n
        for i in reversed(range(n)):
            x[i] = (y[i] - sum((L[k][i] * x[k] for k in range(i + 1, n)), ca.SX(0))) / L[i][i]
        cols.append(ca.vertcat(*x))
    return ca.horzcat(*cols)


def _riccati_step() -> ca.Function:
    """One backward step: (P, p) of stage k+1 and stage k's data -> (P, p) of stage k, K_k, k_k."""
    P, A, W0 = ca.SX.sym("P", NDX, NDX), ca.SX.sym("A", NDX, NDX), ca.SX.sym("Hx", NDX, NDX)
    p, g = ca.SX.sym("p", NDX), ca.SX.sym("gx", NDX)
    Bs, Hu, gu = ca.SX.sym("B", NDX, NU), ca.SX.sym("Hu", NU, NU), ca.SX.sym("gu", NU)
    W = W0 + P
    w = g + p
    BW = ca.mtimes(Bs.T, W)
    Quu = Hu + ca.mtimes(BW, Bs)
    Qux = ca.mtimes(BW, A)
    qu = gu + ca.mtimes(Bs.T, w)
    sol = -_chol_solve(Quu, ca.horzcat(Qux, qu))
    K, kff = sol[:, :NDX], sol[:, NDX]
    Pn = ca.mtimes(ca.mtimes(A.T, W), A) + ca.mtimes(Qux.T, K)
    Pn = 0.5 * (Pn + Pn.T)
    pn = ca.mtimes(A.T, w) + ca.mtimes(Qux.T, kff)
    return ca.Function("riccati_step", [P, p, A, Bs, W0, g, Hu, gu], [Pn, pn, K, kff])


class Condenser:
    """Compiled condensing for horizon ``N`` with ``Nc`` constrained stages and input scaling ``S`` (6x6)."""

    def __init__(self, N: int, Nc: int, S: np.ndarray):
        self.N, self.Nc = N, Nc
        n = NU * Nc
        self.n = n
        S_dm = ca.DM(np.asarray(S, dtype=float))
        A_f = ca.MX.sym("A", N * NDX * NDX)
        B_f = ca.MX.sym("B", N * NDX * NU)
        Hx_f = ca.MX.sym("Hx", N * NDX * NDX)
        gx_f = ca.MX.sym("gx", N * NDX)
        Hu_f = ca.MX.sym("Hu", N * NU * NU)
        gu_f = ca.MX.sym("gu", N * NU)
        A = [_rm(A_f[k * 144 : (k + 1) * 144], NDX, NDX) for k in range(N)]
        Bs = [ca.mtimes(_rm(B_f[k * 72 : (k + 1) * 72], NDX, NU), S_dm) for k in range(N)]
        Hx = [_rm(Hx_f[k * 144 : (k + 1) * 144], NDX, NDX) for k in range(N)]
        gx = [gx_f[k * NDX : (k + 1) * NDX] for k in range(N)]
        Hu = [ca.mtimes(ca.mtimes(S_dm.T, _rm(Hu_f[k * 36 : (k + 1) * 36], NU, NU)), S_dm) for k in range(N)]
        gu = [ca.mtimes(S_dm.T, gu_f[k * NU : (k + 1) * NU]) for k in range(N)]
        step = _riccati_step()
        P, p = ca.MX.zeros(NDX, NDX), ca.MX.zeros(NDX)
        Ks, ks = [], []
        for k in range(N - 1, Nc - 1, -1):
            P, p, K, kff = step(P, p, A[k], Bs[k], Hx[k], gx[k], Hu[k], gu[k])
            Ks.insert(0, K)
            ks.insert(0, kff)
        # head: δx_{k+1} = G_k δa, G_k [12, n] with structural zeros past stage k
        H = ca.MX.zeros(n, n)
        f = ca.MX.zeros(n)
        G = None
        for k in range(Nc):
            left = Bs[k] if G is None else ca.horzcat(ca.mtimes(A[k], G), Bs[k])
            G = left
            Gk = ca.horzcat(G, ca.MX.zeros(NDX, n - NU * (k + 1))) if k < Nc - 1 else G
            W = Hx[k] + (P if k == Nc - 1 else 0)
            w = gx[k] + (p if k == Nc - 1 else 0)
            H = H + ca.mtimes(Gk.T, ca.mtimes(W, Gk))
            f = f + ca.mtimes(Gk.T, w)
        H = H + ca.diagcat(*Hu[:Nc])
        f = f + ca.vertcat(*gu[:Nc])
        H = 0.5 * (H + H.T)
        nt = N - Nc
        outs = [ca.vec(H), f]
        if nt:
            outs += [ca.vec(ca.horzcat(*[K.T for K in Ks])), ca.vertcat(*ks)]  # K_k row-major, stage after stage
        self._cond_fn = ca.Function(
            "ava_mpc_condense", [A_f, B_f, Hx_f, gx_f, Hu_f, gu_f], [ca.densify(ca.vertcat(*outs))]
        )
        # expansion: δa of the head -> z = (δx_1..δx_N, δa_0..δa_{N-1}), the tail by its feedback law
        da = ca.MX.sym("da", n)
        K_f = ca.MX.sym("K", max(nt, 1) * NU * NDX)
        k_f = ca.MX.sym("k", max(nt, 1) * NU)
        xs, us = [], []
        x = ca.MX.zeros(NDX)
        for k in range(N):
            if k < Nc:
                u = da[NU * k : NU * (k + 1)]
            else:
                j = k - Nc
                u = ca.mtimes(_rm(K_f[j * 72 : (j + 1) * 72], NU, NDX), x) + k_f[j * NU : (j + 1) * NU]
            x = (ca.mtimes(A[k], x) if k > 0 else 0) + ca.mtimes(Bs[k], u)
            xs.append(x)
            us.append(u)
        self._exp_fn = ca.Function("ava_mpc_expand", [da, A_f, B_f, K_f, k_f], [ca.densify(ca.vertcat(*xs, *us))])
        self._cond: CompiledFunction | VmFunction = compiled(self._cond_fn)
        self._exp: CompiledFunction | VmFunction = compiled(self._exp_fn)
        self._nt = nt
        self._empty = np.zeros(NU * NDX)

    def condense(
        self, A: np.ndarray, B: np.ndarray, H_x: np.ndarray, g_x: np.ndarray, H_u: np.ndarray, g_u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """H [n, n], f [n] of the condensed QP; the tail's K [N-Nc, 6, 12], k [N-Nc, 6] (flat, for :meth:`expand`)."""
        n, nt = self.n, self._nt
        out = self._cond(
            A.reshape(-1), B.reshape(-1), H_x.reshape(-1), g_x.reshape(-1), H_u.reshape(-1), g_u.reshape(-1)
        )
        H = out[: n * n].reshape(n, n).copy()
        f = out[n * n : n * n + n].copy()
        if not nt:
            return H, f, self._empty, self._empty[:NU]
        o = n * n + n
        K = out[o : o + nt * NU * NDX].copy()
        k = out[o + nt * NU * NDX :].copy()
        return H, f, K, k

    def expand(self, da: np.ndarray, A: np.ndarray, B: np.ndarray, K: np.ndarray, k: np.ndarray) -> np.ndarray:
        """z = (δx_1..δx_N, δa_0..δa_{N-1}) from the head's δa, the model (A, B) and the tail's law (K, k)."""
        return self._exp(da, A.reshape(-1), B.reshape(-1), K, k).copy()
