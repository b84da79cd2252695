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


def _sparsity(mask: np.ndarray) -> ca.Sparsity:
    rows, cols = np.nonzero(np.asarray(mask, bool).T)  # column-major order, as CasADi stores
    return ca.Sparsity.triplet(mask.shape[0], mask.shape[1], cols.tolist(), rows.tolist())


def _riccati_step(A_sp: ca.Sparsity, B_sp: ca.Sparsity) -> ca.Function:
    """One backward step: (P, p) of stage k+1 and stage k's data -> (P, p) of stage k, K_k, k_k. ``A_sp`` and
    ``B_sp``: the Jacobians' structural non-zeros (the model's masks): the products skip the zeros."""
    P, A, W0 = ca.SX.sym("P", NDX, NDX), ca.SX.sym("A", A_sp), ca.SX.sym("Hx", NDX, NDX)
    p, g = ca.SX.sym("p", NDX), ca.SX.sym("gx", NDX)
    Bs, Hu, gu = ca.SX.sym("B", B_sp), ca.SX.sym("Hu", NU, NU), ca.SX.sym("gu", NU)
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


def _head(Nc: int, A_sp: ca.Sparsity, B_sp: ca.Sparsity) -> ca.Function:
    """The condensed head: H [6Nc, 6Nc], f [6Nc] from stages 0..Nc-1 (A_k, scaled B_k, the weights W_k, w_k on
    δx_{k+1} with the tail's cost-to-go in the last, scaled Hu_k, gu_k). With Φ(k, m) = A_k ⋯ A_m and
    G_i[j] = Φ(i, j+1) B_j (δx_{i+1}'s response to δa_j), ``H_ij = B_iᵀ L_i G_i[j]`` (i >= j) and ``f_i = B_iᵀ l_i +
    gu_i``, where ``L_i = W_i + A_{i+1}ᵀ L_{i+1} A_{i+1}`` and ``l_i = w_i + A_{i+1}ᵀ l_{i+1}`` run backward: O(Nc²)
    small products, with the Jacobians' zeros skipped."""
    A = [ca.SX.sym(f"A{k}", A_sp) for k in range(Nc)]
    B = [ca.SX.sym(f"B{k}", B_sp) for k in range(Nc)]
    W = [ca.SX.sym(f"W{k}", NDX, NDX) for k in range(Nc)]
    w = [ca.SX.sym(f"w{k}", NDX) for k in range(Nc)]
    Hu = [ca.SX.sym(f"Hu{k}", NU, NU) for k in range(Nc)]
    gu = [ca.SX.sym(f"gu{k}", NU) for k in range(Nc)]
    L, l = [None] * Nc, [None] * Nc
    L[Nc - 1], l[Nc - 1] = W[Nc - 1], w[Nc - 1]
    for i in range(Nc - 2, -1, -1):
        L[i] = W[i] + ca.mtimes(ca.mtimes(A[i + 1].T, L[i + 1]), A[i + 1])
        l[i] = w[i] + ca.mtimes(A[i + 1].T, l[i + 1])
    blocks = [[None] * Nc for _ in range(Nc)]
    G: list[ca.SX] = []  # G_i[j], j <= i
    for i in range(Nc):
        G = [ca.mtimes(A[i], Gj) for Gj in G] + [B[i]]
        BL = ca.mtimes(B[i].T, L[i])
        for j in range(i + 1):
            blocks[i][j] = ca.mtimes(BL, G[j]) + (Hu[i] if i == j else 0)
            if j < i:
                blocks[j][i] = blocks[i][j].T
        blocks[i][i] = 0.5 * (blocks[i][i] + blocks[i][i].T)
    H = ca.vertcat(*[ca.horzcat(*row) for row in blocks])
    f = ca.vertcat(*[ca.mtimes(B[i].T, l[i]) + gu[i] for i in range(Nc)])
    return ca.Function("head", [*A, *B, *W, *w, *Hu, *gu], [H, f])


class Condenser:
    """Compiled condensing for horizon ``N`` with ``Nc`` constrained stages and input scaling ``S`` (6x6): the
    Riccati tail (a loop over one stage's code) and the head (:func:`_head`), one call."""

    def __init__(self, N: int, Nc: int, S: np.ndarray, A_mask: np.ndarray, B_mask: np.ndarray):
        self.N, self.Nc = N, Nc
        n = NU * Nc
        self.n = n
        self.S = np.asarray(S, dtype=float)
        S_dm = ca.DM(self.S)
        A_sp, B_sp = _sparsity(A_mask), _sparsity(B_mask)
        A_f = ca.MX.sym("A", N * NDX * NDX)
        B_f = ca.MX.sym("B", N * NDX * NU)
        Hx_f = ca.MX.sym("Hx", N * NDX * NDX)
        gx_f = ca.MX.sym("gx", N * NDX)
        Hu_f = ca.MX.sym("Hu", N * NU * NU)
        gu_f = ca.MX.sym("gu", N * NU)
        A = [ca.project(_rm(A_f[k * 144 : (k + 1) * 144], NDX, NDX), A_sp) for k in range(N)]
        Bs = [ca.project(ca.mtimes(_rm(B_f[k * 72 : (k + 1) * 72], NDX, NU), S_dm), B_sp) for k in range(N)]
        Hx = [_rm(Hx_f[k * 144 : (k + 1) * 144], NDX, NDX) for k in range(N)]
        gx = [gx_f[k * NDX : (k + 1) * NDX] for k in range(N)]
        Hu = [ca.mtimes(ca.mtimes(S_dm.T, _rm(Hu_f[k * 36 : (k + 1) * 36], NU, NU)), S_dm) for k in range(N)]
        gu = [ca.mtimes(S_dm.T, gu_f[k * NU : (k + 1) * NU]) for k in range(N)]
        step = _riccati_step(A_sp, B_sp)
        P, p = ca.MX.zeros(NDX, NDX), ca.MX.zeros(NDX)
        Ks, ks = [], []
        for k in range(N - 1, Nc - 1, -1):
            P, p, K, kff = step(P, p, A[k], Bs[k], Hx[k], gx[k], Hu[k], gu[k])
            Ks.insert(0, K)
            ks.insert(0, kff)
        self._nt = nt = N - Nc
        Wh = [Hx[k] + (P if k == Nc - 1 else 0) for k in range(Nc)]
        wh = [gx[k] + (p if k == Nc - 1 else 0) for k in range(Nc)]
        Hh, fh = _head(Nc, A_sp, B_sp)(*A[:Nc], *Bs[:Nc], *Wh, *wh, *Hu[:Nc], *gu[:Nc])
        outs = [ca.vec(Hh), fh]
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
        self._empty = np.zeros(NU * NDX)

    def condense(
        self, A: np.ndarray, B: np.ndarray, H_x: np.ndarray, g_x: np.ndarray, H_u: np.ndarray, g_u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """H [n, n], f [n] of the condensed QP; the tail's K [N-Nc, 6, 12], k [N-Nc, 6] (flat, for :meth:`expand`)."""
        n, nt = self.n, self._nt
        out = self._cond(*(a.reshape(-1) for a in (A, B, H_x, g_x, H_u, g_u)))
        H = out[: n * n].reshape(n, n).copy()  # symmetric: either order
        f = out[n * n : n * n + n].copy()
        if not nt:
            return H, f, self._empty, self._empty[:NU]
        o = n * n + n
        return H, f, out[o : o + nt * NU * NDX].copy(), out[o + nt * NU * NDX :].copy()

    def expand(self, da: np.ndarray, A: np.ndarray, B: np.ndarray, K: np.ndarray, k: np.ndarray) -> np.ndarray:
        """z = (δx_1..δx_N, δa_0..δa_{N-1}) from the head's δa, the model (A, B) and the tail's law (K, k)."""
        return self._exp(da, A.reshape(-1), B.reshape(-1), K, k).copy()
