"""The MPC's quadratic program, set up once in OSQP and updated in place every step.

Decision variables ``z = (δx_1 … δx_N, δu_0 … δu_{N−1})`` (12N + 6N): deviations of the
error state and of the wrench from the nominal rollout. Constraints, all rows fixed at
setup (only values change, so OSQP keeps its sparsity and factorisation structure):

- dynamics: ``δx_{k+1} − A_k δx_k − B_k δu_k = 0`` (``δx_0 = 0``: the nominal starts at the
  measured state);
- thrust limits, mapped through the allocator: the pseudo-inverse allocator turns the
  wrench into thrust vectors ``Y_i = N⁺_i u`` (eq. 26), so the limits of what a quadrotor
  can do become linear constraints on u (we constrain the thrust vectors, not a wrench box,
  because the set of feasible wrenches is exactly the image of these sets under N). Per
  stage and sub-aircraft, the set {|Y| <= T_max, tilt from the platform normal <= the joint
  cone} is replaced by an inscribed polytope (:func:`thrust_polytope`: the convex hull of
  the origin and points on the spherical cap, so every point of it is feasible; it gives up
  at most 3 % of T_max near the normal and 9 % at the cone's edge), plus the lower bound
  ``Ŷ_iᵀ Y_i >= T_min`` along the nominal thrust direction Ŷ_i (conservative, since
  |Y| >= ŶᵀY), re-linearised every step.

Cost ``Σ_k ‖r_k + J_k δx_k‖²_Q + ‖ū_k + δu_k − u_ref,k‖²_R`` with a terminal weight; r_k is
the nominal's tracking error (position, velocity, ``log(R_refᵀ R̄)``, angular velocity)
and J_k its Jacobian (the inverse right Jacobian of SO(3) on the attitude block).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from ava_drake.limits import thrust_polytope
from ava_drake.osqp_status import status_name, usable_solution

NDX, NU = 12, 6


def thrust_rows(
    N_pinv: np.ndarray, facets: np.ndarray, U_nom: np.ndarray, T_min: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The thrust rows of the constrained stages, on the wrench deviation δu_k (N, N·m): for each stage k and
    sub-aircraft i, ``C_i = [facets_i; Ŷ_iᵀ] N⁺_i`` with Ŷ_i the nominal thrust direction, and their bounds shifted
    by the nominal ``U_nom`` [Nc, 6]: rows [Nc, n, nf+1, 6], lo and hi [Nc, n, nf+1] (N). ``N_pinv`` [n, 3, 6],
    ``facets`` [n, nf, 4] (unit normals, offsets in N), ``T_min`` [n] (N)."""
    Nc, n, nf = len(U_nom), len(N_pinv), facets.shape[1]
    Y_nom = np.einsum("iab,kb->kia", N_pinv, U_nom)  # [Nc, n, 3]
    norms = np.linalg.norm(Y_nom, axis=2, keepdims=True)
    Yhat = np.where(norms > 1e-6, Y_nom / np.maximum(norms, 1e-12), np.array([0.0, 0.0, 1.0]))
    rows = np.empty((Nc, n, nf + 1, NU))
    rows[:, :, :nf, :] = np.einsum("ifa,iab->ifb", facets[:, :, :3], N_pinv)[None]
    rows[:, :, nf, :] = np.einsum("kia,iab->kib", Yhat, N_pinv)
    nominal = np.einsum("kirj,kj->kir", rows, U_nom)
    lo = np.full((Nc, n, nf + 1), -np.inf)
    hi = np.empty((Nc, n, nf + 1))
    hi[:, :, :nf] = facets[None, :, :, 3] - nominal[:, :, :nf]
    lo[:, :, nf] = T_min[None, :] - nominal[:, :, nf]
    hi[:, :, nf] = np.inf
    return rows, lo, hi


class _Template:
    """A sparse matrix with a fixed pattern, whose values are set from a flat array in entry order."""

    def __init__(self, shape: tuple[int, int], rows: np.ndarray, cols: np.ndarray):
        self.n_entries = len(rows)
        ids = np.arange(1, self.n_entries + 1, dtype=float)
        M = sp.csc_matrix((ids, (rows, cols)), shape=shape)
        if M.nnz != self.n_entries:
            raise ValueError("duplicate entries in a sparse template")
        M.sort_indices()
        self.perm = M.data.astype(int) - 1  # csc position -> entry id
        self.matrix = M

    def data(self, values: np.ndarray) -> np.ndarray:
        return values[self.perm]


@dataclass
class SolveInfo:
    status: str  # OSQP's own name of its status ("solved", "solved inaccurate", ...)
    status_value: int  # OSQP's status_val (osqp.SolverStatus)
    iterations: int
    solved: bool  # the solution is used (ava_drake.osqp_status.usable_solution)
    solve_time: float  # s, OSQP's own setup-free solve time


@dataclass(frozen=True)
class QpStart:
    """Where OSQP starts: primal ``x`` (nz), dual ``y`` (m) and the step size ``rho`` (OSQP adapts it).

    The caller keeps it (the MPC: in its Context) and hands it back; nothing of one solve carries
    over to the next inside the solver, so two Contexts sharing one :class:`LtvMpcQp` never meet."""

    x: np.ndarray
    y: np.ndarray
    rho: float


class StageLayout:
    """The layout both QPs share: z = (δx_1..δx_N, δa_0..δa_{N-1}) and y = (N x 12 dynamics rows, then
    Nc stages of thrust rows). Uses the QP's ``N``, ``Nc``, ``n_dyn``, ``nx`` and input scaling ``S``."""

    N: int
    Nc: int
    n_dyn: int
    nx: int
    S: np.ndarray

    def _layout(
        self,
        N: int,
        n_sub: int,
        N_pinv: np.ndarray,
        cone_half_angles: np.ndarray,
        thrust_max: np.ndarray,
        warm_start: bool,
        input_scale: np.ndarray | None,
        constraint_stages: int | None,
        A_mask: np.ndarray | None,
        B_mask: np.ndarray | None,
    ) -> None:
        """The sizes, input scaling, thrust facets and Jacobian masks both QPs are built on."""
        self.N, self.n = N, n_sub
        self.Nc = N if constraint_stages is None else max(1, min(N, int(constraint_stages)))
        self.nx, self.nu = NDX * N, NU * N
        self.nz = self.nx + self.nu
        self.warm = warm_start
        # the QP's input variables are δa = S⁻¹ δu (accelerations, m/s² and rad/s²): with S =
        # blockdiag(m_t I, M_t) the wrench's newtons and newton-metres do not set the scaling
        self.S = np.eye(NU) if input_scale is None else np.asarray(input_scale, dtype=float)
        self.N_pinv = N_pinv.reshape(n_sub, 3, NU)
        polys = [thrust_polytope(t, a) for t, a in zip(thrust_max, cone_half_angles, strict=True)]
        self.n_facets = max(len(p) for p in polys)
        # pad to one row count per sub-aircraft (a repeated facet is harmless)
        self.facets = np.array([np.vstack([p, np.repeat(p[-1:], self.n_facets - len(p), axis=0)]) for p in polys])
        self.A_mask = np.ones((NDX, NDX), bool) if A_mask is None else np.asarray(A_mask, bool)
        self.B_mask = np.ones((NDX, NU), bool) if B_mask is None else np.asarray(B_mask, bool)

    def shift_duals(self, y: np.ndarray, stages: int) -> np.ndarray:
        """Duals ``y`` moved ``stages`` stages earlier, as the plan they belong to was shifted."""
        if stages <= 0:
            return y
        N, s = self.N, min(stages, self.N)
        dyn = y[: self.n_dyn].reshape(N, -1)
        thr = y[self.n_dyn :].reshape(self.Nc, -1)
        s = min(s, self.Nc)
        dyn = np.concatenate([dyn[s:], np.repeat(dyn[-1:], s, axis=0)])
        thr = np.concatenate([thr[s:], np.repeat(thr[-1:], s, axis=0)])
        return np.concatenate([dyn.reshape(-1), thr.reshape(-1)])

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(δX [N,12], δU [N,6] in N and N·m) from z."""
        return z[: self.nx].reshape(self.N, NDX), z[self.nx :].reshape(self.N, NU) @ self.S.T


class LtvMpcQp(StageLayout):
    """OSQP wrapper for the LTV-MPC: ``setup`` once, then ``update`` + ``solve`` each step."""

    def __init__(
        self,
        N: int,
        n_sub: int,
        N_pinv: np.ndarray,
        cone_half_angles: np.ndarray,
        thrust_max: np.ndarray,
        warm_start: bool = True,
        max_iter: int = 400,
        eps: float = 1e-4,
        input_scale: np.ndarray | None = None,
        osqp_settings: dict | None = None,
        constraint_stages: int | None = None,
        A_mask: np.ndarray | None = None,
        B_mask: np.ndarray | None = None,
    ):
        self._layout(
            N, n_sub, N_pinv, cone_half_angles, thrust_max, warm_start, input_scale, constraint_stages, A_mask, B_mask
        )
        ix = lambda k: NDX * (k - 1)  # noqa: E731  δx_k, k = 1..N
        iu = lambda k: self.nx + NU * k  # noqa: E731  δu_k, k = 0..N-1

        # ---------- P pattern: block diagonal (upper triangle). Stage blocks: J_kᵀ Q J_k with J
        # block-diagonal (I, I, J_r⁻¹, I) and Q diagonal: the diagonal plus the attitude block.
        # The terminal block (Riccati solution) is dense; input blocks 6x6 dense.
        r, c = [], []
        tri12 = [(i, j) for j in range(NDX) for i in range(j + 1)]
        stage12 = [(i, j) for (i, j) in tri12 if i == j or (6 <= i < 9 and 6 <= j < 9)]
        tri6 = [(i, j) for j in range(NU) for i in range(j + 1)]
        for k in range(1, N + 1):
            for i, j in tri12 if k == N else stage12:
                r.append(ix(k) + i)
                c.append(ix(k) + j)
        for k in range(N):
            for i, j in tri6:
                r.append(iu(k) + i)
                c.append(iu(k) + j)
        self._tri12 = np.array(tri12)
        self._stage12 = np.array(stage12)
        self._tri6 = np.array(tri6)
        self.P = _Template((self.nz, self.nz), np.array(r), np.array(c))

        # ---------- A pattern
        r, c = [], []
        row = 0
        # dynamics rows: k = 0..N-1, constraint for δx_{k+1}
        for k in range(N):
            for i in range(NDX):
                r.append(row + i)
                c.append(ix(k + 1) + i)  # +I
            if k >= 1:
                for i, j in zip(*np.nonzero(self.A_mask), strict=True):
                    r.append(row + i)
                    c.append(ix(k) + j)  # −A_k
            for i, j in zip(*np.nonzero(self.B_mask), strict=True):
                r.append(row + i)
                c.append(iu(k) + j)  # −B_k
            row += NDX
        self.n_dyn = row
        # thrust rows: per stage k, sub i: the polytope's facets + the T_min row, each on δu_k (6 entries)
        self.n_thrust_rows = self.Nc * n_sub * (self.n_facets + 1)
        for k in range(self.Nc):
            for _ in range(n_sub):
                for _ in range(self.n_facets + 1):
                    for j in range(NU):
                        r.append(row)
                        c.append(iu(k) + j)
                    row += 1
        self.m = row
        self.A = _Template((self.m, self.nz), np.array(r), np.array(c))

        # set up with valid values (identity cost, unit dynamics), same pattern as every later update
        P0 = self.P.matrix.copy()
        diag = lambda T: (T[:, 0] == T[:, 1]).astype(float)  # noqa: E731
        P0.data = self.P.data(
            np.concatenate([diag(self._stage12)] * (N - 1) + [diag(self._tri12)] + [diag(self._tri6)] * N)
        )
        A0 = self.A.matrix.copy()
        A0.data = np.ones_like(A0.data)
        self.solver = osqp.OSQP()
        self.solver.setup(
            P0,
            np.zeros(self.nz),
            A0,
            -np.ones(self.m),
            np.ones(self.m),
            warm_starting=warm_start,
            verbose=False,
            max_iter=max_iter,
            eps_abs=eps,
            eps_rel=eps,
            polishing=False,
            check_termination=1,
            **(osqp_settings or {}),
        )
        # osqp keeps the current rho (after its adaptation) in its settings; there is no public getter
        self.rho0 = float(self.solver._solver.get_settings().rho)
        self._rho = self.rho0  # the rho the workspace is factorised with now (a cache of the caller's start)

    def problem_size(self) -> dict[str, int]:
        """What OSQP is given: variables, constraint rows, non-zeros of P (upper triangle) and of A."""
        return {"variables": self.nz, "constraints": self.m, "nnz_P": self.P.n_entries, "nnz_A": self.A.n_entries}

    def initial_start(self) -> QpStart:
        """The start of the first solve: zeros, OSQP's initial rho."""
        return QpStart(np.zeros(self.nz), np.zeros(self.m), self.rho0)

    # ----------------------------------------------------------------- per-step data

    def update(
        self,
        A: np.ndarray,
        B: np.ndarray,
        H_x: np.ndarray,
        g_x: np.ndarray,
        H_u: np.ndarray,
        g_u: np.ndarray,
        U_nom: np.ndarray,
        T_min: np.ndarray,
        T_max: np.ndarray,
    ) -> None:
        """New values. ``A`` [N,12,12], ``B`` [N,12,6]; cost Hessians ``H_x`` [N,12,12] (stage k+1),
        ``H_u`` [N,6,6]; linear terms ``g_x`` [N,12], ``g_u`` [N,6]; nominal wrench ``U_nom`` [N,6];
        thrust limits per sub-aircraft (N)."""
        N = self.N
        ti, tj = self._tri12[:, 0], self._tri12[:, 1]
        si, sj = self._stage12[:, 0], self._stage12[:, 1]
        ui, uj = self._tri6[:, 0], self._tri6[:, 1]
        H_u = np.einsum("ji,kjl,lm->kim", self.S, H_u, self.S)
        g_u = g_u @ self.S
        Pv = np.concatenate([H_x[:-1, si, sj].reshape(-1), H_x[-1, ti, tj], H_u[:, ui, uj].reshape(-1)])
        # A values in the pattern's entry order
        parts = []
        for k in range(N):
            parts.append(np.ones(NDX))
            if k >= 1:
                parts.append(-A[k][self.A_mask])
            parts.append(-(B[k] @ self.S)[self.B_mask])
        # thrust rows: C_i = [facets; Ŷᵀ] @ N⁺_i, on δu_k; bounds shifted by the nominal
        rows, lo, hi = thrust_rows(self.N_pinv, self.facets, U_nom[: self.Nc], T_min)
        Av = np.concatenate([*parts, (rows @ self.S).reshape(-1)])
        l = np.concatenate([np.zeros(self.n_dyn), lo.reshape(-1)])
        u = np.concatenate([np.zeros(self.n_dyn), hi.reshape(-1)])
        q = np.concatenate([g_x.reshape(-1), g_u.reshape(-1)])
        # A new P or A makes OSQP unscale everything it stores with the old scaling, recompute the scaling
        # (its cost factor from P and the stored q) and rescale: the stored q would carry the previous
        # step's scaling into this one, a history no Context holds. So q is zeroed first (exact in any
        # scaling), the scaling becomes a function of this step's P and A alone, and q, l, u then enter
        # scaled by it: the workspace after update() depends on this step's data only.
        self.solver.update(q=np.zeros(self.nz))
        self.solver.update(Px=self.P.data(Pv), Ax=self.A.data(Av))
        self.solver.update(q=q, l=l, u=u)

    def solve(self, start: QpStart) -> tuple[np.ndarray | None, SolveInfo, QpStart]:
        """Solve from ``start``; returns (z or None, info, where OSQP ended). The status is checked by
        the caller through ``info.solved``; the returned start holds OSQP's last iterate (finite) and rho.

        Without warm starting OSQP starts from zero (``start.x`` and ``start.y`` are not used), but
        its rho still carries over, as inside one OSQP workspace."""
        if start.rho != self._rho:
            self.solver.update_settings(rho=start.rho)
            self._rho = start.rho
        if self.warm:
            self.solver.warm_start(x=start.x, y=start.y)
        res = self.solver.solve(raise_error=False)
        status = status_name(res)
        solved = usable_solution(res)  # the policy shared with the bounded allocator
        self._rho = float(self.solver._solver.get_settings().rho)
        x = res.x if res.x is not None and np.all(np.isfinite(res.x)) else np.zeros(self.nz)
        y = res.y if res.y is not None and np.all(np.isfinite(res.y)) else np.zeros(self.m)
        info = SolveInfo(status, int(res.info.status_val), int(res.info.iter), solved, float(res.info.solve_time))
        return (res.x if solved else None), info, QpStart(x.copy(), y.copy(), self._rho)
