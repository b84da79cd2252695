"""The MPC's QP condensed to the constrained stages and solved by DAQP, a dense dual active-set solver.

The same QP as :class:`mpc.qp.LtvMpcQp` (same variables, cost, dynamics and thrust rows; see that module), solved
another way, exactly (to DAQP's tolerances, 1e-6 on the constraints) rather than by OSQP's first-order ADMM
iterations, whose count grows when noise moves the active set:

1. **Tail elimination.** The stages after the last constrained one (``k >= Nc``) carry no inequality, so
   their inputs are eliminated exactly by a backward Riccati recursion from the terminal cost: the tail's
   optimal cost is ``½ δx_Ncᵀ P δx_Nc + pᵀ δx_Nc`` and its inputs follow ``δa_k = K_k δx_k + k_k``.
2. **Condensing the head.** ``δx_{k+1} = Σ_{j<=k} G_{k+1,j} δa_j`` over the first ``Nc`` stages leaves a
   dense QP in the 6·Nc scaled inputs alone (48 variables for Nc = 8): ``½ δaᵀ H δa + fᵀ δa`` subject to the
   thrust rows, which act on one stage's input each.
3. **DAQP, on the rows that can matter.** DAQP's setup costs O(rows · n²): so it is handed the thrust rows
   whose slack at the nominal (δ = 0) is below ``screen_margin`` (N) plus those active in the warm start;
   after each solve every row is checked, and any violated row is added and the QP solved again from the
   active set reached (``max_rounds`` rounds at most). A solution that satisfies all rows is the optimum of
   the full QP (the rows left out are inactive, with zero multipliers), so this changes the time, not the
   answer.

Its interface is :class:`~mpc.qp.LtvMpcQp`'s (``update``, ``solve``, ``shift_duals``, ``split``, ``initial_start``;
``z`` and ``y`` in the same layout), so the controller, its Context and its tests are solver-blind. What each
solve starts from is a :class:`~mpc.qp.QpStart`: the thrust rows' duals give DAQP's initial active set
(y > 0: the upper bound, y < 0: the lower); the dynamics rows' duals are not needed by this method and are
returned as zero; ``rho`` (OSQP's) is carried through unchanged. Status checked every step: DAQP's exit flag
is mapped onto OSQP's status values (:data:`DAQP_TO_OSQP`) so that the statistics and the shared policy
(:func:`ava_drake.osqp_status.usable_solution` reads ``solved`` only) apply; anything but optimal is a
fallback. Deterministic: the result is a function of this step's data and the ``QpStart`` alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import daqp
import numpy as np
import osqp

from .condense import Condenser
from .qp import NDX, NU, QpStart, SolveInfo, StageLayout, thrust_rows

__all__ = ["DAQP_TO_OSQP", "CondensedMpcQp"]

_S = osqp.SolverStatus
DAQP_TO_OSQP = {  # DAQP exit flag -> OSQP status value (the statistics' and usable_solution's vocabulary)
    1: int(_S.OSQP_SOLVED),  # optimal
    2: int(_S.OSQP_SOLVED),  # optimal with soft constraints (none here)
    -1: int(_S.OSQP_PRIMAL_INFEASIBLE),
    -3: int(_S.OSQP_DUAL_INFEASIBLE),  # unbounded
    -4: int(_S.OSQP_MAX_ITER_REACHED),  # iteration limit (also: rows still violated after max_rounds)
    -5: int(_S.OSQP_NON_CVX),
}
DAQP_NAMES = {1: "solved", 2: "solved", -1: "primal infeasible", -2: "cycling", -3: "unbounded"}
DAQP_NAMES |= {-4: "maximum iterations reached", -5: "non convex", -6: "overdetermined initial active set"}
_ACTIVE, _LOWER = 1, 2  # DAQP's sense bits


@dataclass
class _Result:
    x: np.ndarray  # (nz,) the z layout of LtvMpcQp
    y: np.ndarray  # (m,)
    solved: bool


class DaqpWorkspace:
    """What the controller and its tests reach as ``qp.solver``: OSQP's ``warm_start`` and ``update_settings``
    on the DAQP side (the warm start is held for the next :meth:`CondensedMpcQp.solve`)."""

    def __init__(self, max_iter: int):
        self.max_iter = int(max_iter)
        self.x: np.ndarray | None = None
        self.y: np.ndarray | None = None

    def warm_start(self, x: np.ndarray | None = None, y: np.ndarray | None = None) -> None:
        self.x, self.y = x, y

    def update_settings(self, max_iter: int | None = None, **_: object) -> None:
        if max_iter is not None:
            self.max_iter = int(max_iter)


class CondensedMpcQp(StageLayout):
    """The LTV-MPC's QP: Riccati tail, condensed head, DAQP on the screened thrust rows (module docstring)."""

    def __init__(
        self,
        N: int,
        n_sub: int,
        N_pinv: np.ndarray,
        cone_half_angles: np.ndarray,
        thrust_max: np.ndarray,
        warm_start: bool = True,
        max_iter: int = 400,
        input_scale: np.ndarray | None = None,
        constraint_stages: int | None = None,
        A_mask: np.ndarray | None = None,
        B_mask: np.ndarray | None = None,
        screen_margin: float = 3.0,
        max_rounds: int = 4,
        primal_tol: float = 1e-6,
    ):
        self._layout(
            N, n_sub, N_pinv, cone_half_angles, thrust_max, warm_start, input_scale, constraint_stages, A_mask, B_mask
        )
        self.n_dyn = NDX * N
        self.n_thrust_rows = self.Nc * n_sub * (self.n_facets + 1)
        self.m = self.n_dyn + self.n_thrust_rows
        self.n_red = NU * self.Nc  # variables of the condensed QP
        self.screen_margin = float(screen_margin)  # N: rows with less slack at the nominal go to DAQP
        self.max_rounds = int(max_rounds)
        self.primal_tol = float(primal_tol)
        self.solver = DaqpWorkspace(max_iter)
        self.rho0 = 0.1  # carried in QpStart for OSQP's sake; DAQP has no step size
        # row r of the thrust rows acts on stage r // rows_per_stage
        self._rows_per_stage = n_sub * (self.n_facets + 1)
        self._stage_of_row = np.repeat(np.arange(self.Nc), self._rows_per_stage)
        self.condenser = Condenser(N, self.Nc, self.S, self.A_mask, self.B_mask)

    def initial_start(self) -> QpStart:
        return QpStart(np.zeros(self.nz), np.zeros(self.m), self.rho0)

    def problem_size(self) -> dict[str, int]:
        """The size of what DAQP is given at most: variables, rows, non-zeros of H (upper) and of the rows."""
        n = self.n_red
        return {
            "variables": n,
            "constraints": self.n_thrust_rows,
            "nnz_P": n * (n + 1) // 2,
            "nnz_A": self.n_thrust_rows * NU,
        }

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
        """New values, as :meth:`mpc.qp.LtvMpcQp.update` takes them."""
        Nc, S = self.Nc, self.S
        # 1-2. Riccati tail and condensed head, compiled (mpc/condense.py)
        self.H, self.f, self._K, self._k = self.condenser.condense(A, B, H_x, g_x, H_u, g_u)
        self._A, self._B = A, B
        # 3. thrust rows on δa_k, bounds shifted by the nominal (as LtvMpcQp)
        rows, lo, hi = thrust_rows(self.N_pinv, self.facets, U_nom[:Nc], T_min)
        self.C = (rows @ S).reshape(Nc, self._rows_per_stage, NU)  # [Nc, r, 6]
        self.lo = lo.reshape(Nc, -1)
        self.hi = hi.reshape(Nc, -1)

    # ----------------------------------------------------------------- the solve

    def _rows_values(self, da: np.ndarray) -> np.ndarray:
        """C δa per stage: [Nc, r]."""
        return np.einsum("krj,kj->kr", self.C, da.reshape(self.Nc, NU))

    def solve(self, start: QpStart) -> tuple[np.ndarray | None, SolveInfo, QpStart]:
        """Solve from ``start``; returns (z or None, info, where the solve ended), as :meth:`mpc.qp.LtvMpcQp.solve`."""
        if self.warm:
            self.solver.warm_start(x=start.x, y=start.y)
            y0 = self.solver.y if self.solver.y is not None else start.y
        else:
            y0 = np.zeros(self.m)
        lo, hi = self.lo.reshape(-1), self.hi.reshape(-1)
        y_thr0 = y0[self.n_dyn :]
        # rows near active at the nominal, and those active in the warm start
        slack0 = np.minimum(hi, -lo)
        chosen = (slack0 < self.screen_margin) | (y_thr0 != 0.0)
        sense_all = np.zeros(self.n_thrust_rows, dtype=np.int32)
        sense_all[y_thr0 > 0] = _ACTIVE
        sense_all[y_thr0 < 0] = _ACTIVE | _LOWER
        C_all = self.C.reshape(self.n_thrust_rows, NU)
        iterations, flag, da, lam_sel, sel = 0, -4, None, None, None
        for _ in range(self.max_rounds):
            sel = np.flatnonzero(chosen)
            Asel = np.zeros((len(sel), self.n_red))
            stage = self._stage_of_row[sel]
            cols = NU * stage[:, None] + np.arange(NU)[None, :]
            Asel[np.arange(len(sel))[:, None], cols] = C_all[sel]
            limit = self.solver.max_iter - iterations
            if limit <= 0:
                flag = -4
                break
            da, _, flag, info = daqp.solve(
                self.H,
                self.f,
                Asel,
                hi[sel].copy(),
                lo[sel].copy(),
                sense_all[sel].copy(),
                iter_limit=limit,
                primal_tol=self.primal_tol,
            )
            iterations += int(info["iterations"])
            lam_sel = np.asarray(info["lam"])
            if flag != 1 or not np.all(np.isfinite(da)):
                break
            r = self._rows_values(da).reshape(-1)
            violated = ((r > hi + self.primal_tol) | (r < lo - self.primal_tol)) & ~chosen
            if not violated.any():
                break
            # carry the active set reached, add the violated rows, solve again
            sense_all[:] = 0
            sense_all[sel[lam_sel > 0]] = _ACTIVE
            sense_all[sel[lam_sel < 0]] = _ACTIVE | _LOWER
            chosen |= violated
            flag = -4  # unless the next round ends it
        solved = flag == 1 and da is not None and bool(np.all(np.isfinite(da)))
        res = self._assemble(da, lam_sel, sel, solved)
        status_value = DAQP_TO_OSQP.get(int(flag), int(_S.OSQP_UNSOLVED))
        name = DAQP_NAMES.get(int(flag), f"daqp exit flag {int(flag)}")
        info = SolveInfo(name, status_value, iterations, solved, 0.0)
        return (res.x if solved else None), info, QpStart(res.x.copy(), res.y.copy(), start.rho)

    def _assemble(self, da: np.ndarray | None, lam: np.ndarray | None, sel: np.ndarray | None, ok: bool) -> _Result:
        """The full z (δx_1..δx_N, δa_0..δa_{N-1}) from the head's inputs; y with the thrust rows' duals."""
        y = np.zeros(self.m)
        if da is None or not np.all(np.isfinite(da)):
            return _Result(np.zeros(self.nz), y, False)
        if lam is not None and sel is not None and np.all(np.isfinite(lam)):
            y[self.n_dyn + sel] = lam
        return _Result(self.condenser.expand(da, self._A, self._B, self._K, self._k), y, ok)
