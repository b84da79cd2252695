"""Wrench allocation by the pseudo-inverse of N, eqs. (26)-(27), with the yaw of Remark 4."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from ..params import Assembly
from ..rotations import cross3, quat_to_rotmat, rotmat_to_quat, rpy_to_rotmat
from ..state import PAYLOAD_STATE_SIZE, Q

# Below this thrust (N) the direction of Ȳ_i is meaningless; command the platform normal.
_MIN_DIRECTION_THRUST = 1e-6


def active_pinv(N: np.ndarray, available: np.ndarray, cache: dict[bytes, np.ndarray]) -> np.ndarray:
    """N⁺ of the available sub-aircraft only (lost ones' columns removed; their rows of the result 0), cached."""
    key = np.asarray(available).tobytes()
    if key not in cache:
        mask = np.repeat(np.asarray(available) > 0.5, 3)
        cache[key] = np.linalg.pinv(N * mask[None, :]) * mask[:, None]
    return cache[key]


def held_wrench(N: np.ndarray, held: np.ndarray, R_WP: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The wrench (F1) that link-lost nodes holding ``held`` N level in world make, and their Y_i [n,3] (F1)."""
    Y = np.outer(held, R_WP.T[:, 2])  # level: thrust along world z, in the payload frame
    return N @ Y.reshape(-1), Y


def level_setpoint(R_WP: np.ndarray, heading: float) -> np.ndarray:
    """q_WB_d level in world at the payload's heading turned by ``heading`` (rad): what PX4's hold flies."""
    yaw = math.atan2(R_WP[1, 0], R_WP[0, 0]) + heading
    return rotmat_to_quat(rpy_to_rotmat(np.array([0.0, 0.0, yaw])))


def apply_held(
    T: np.ndarray, q: np.ndarray, Y: np.ndarray, held: np.ndarray, Y_held: np.ndarray, R_WP: np.ndarray, headings
) -> None:
    """In place: a link-lost node is commanded what it holds anyway (level, its held thrust), in case it hears."""
    for i in np.nonzero(held > 0.0)[0]:
        T[i], Y[i], q[i] = held[i], Y_held[i], level_setpoint(R_WP, headings[i])


def thrust_vectors_to_setpoints(
    Y_P: np.ndarray, R_WP: np.ndarray, headings: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (27) and Remark 4: thrust magnitudes (N) and attitude setpoints R_WB_d, [n,3,3].

    ``Y_P`` [n, 3] are the commanded thrust vectors in F1. Desired z-axis: R_WP Ȳ_i/|Ȳ_i|.
    Yaw (Remark 4, our choice): each quadrotor's heading is tied to the payload's — its
    desired x-axis is the payload's x-axis turned by the quadrotor's ``heading_deg`` about
    the platform normal, projected onto the plane normal to the desired thrust axis. If
    that projection degenerates (thrust axis along that x-axis) the turned y-axis is used.
    """
    n = Y_P.shape[0]
    T = np.linalg.norm(Y_P, axis=1)
    R_d = np.empty((n, 3, 3))
    for i in range(n):
        z = R_WP @ (Y_P[i] / T[i]) if T[i] > _MIN_DIRECTION_THRUST else R_WP[:, 2].copy()
        c, s = np.cos(headings[i]), np.sin(headings[i])
        x_ref = R_WP @ np.array([c, s, 0.0])
        x = x_ref - (x_ref @ z) * z
        nx = np.linalg.norm(x)
        if nx < 0.1:
            y_ref = R_WP @ np.array([-s, c, 0.0])
            y = y_ref - (y_ref @ z) * z
            y /= np.linalg.norm(y)
            x = cross3(y, z)
        else:
            x /= nx
        y = cross3(z, x)
        R_d[i] = np.column_stack([x, y, z])
    return T, R_d


class PseudoInverseAllocator(LeafSystem):
    """Maps the payload wrench command to each sub-aircraft's thrust and attitude setpoint.

    ``Ȳ = N⁺ u_0d`` (eq. 26; N⁺ is the Moore-Penrose pseudo-inverse, DESIGN §3), then
    ``T_i = |Ȳ_i|`` and ``R̄_i e3 = R_0 Ȳ_i / T_i`` in world (eq. 27); the yaw of each
    quadrotor is tied to the payload's heading (Remark 4, see
    :func:`thrust_vectors_to_setpoints`). Limits are not enforced here (Remark 3): the
    PX4 controller clamps the thrust. Direct feedthrough, no state.

    Input ports:
      - ``wrench_command`` (6): u_0d = (F_0d in N, tau_0d in N·m), F1, required.
      - ``payload_state`` (13): measured payload state (only R_WP is used), required.
      - ``sub_available`` (n): 1 for a working sub-aircraft, 0 for a lost one, optional (all 1).
        A lost one is removed from N (its columns zeroed) and the rest reallocate with the
        pseudo-inverse of the remaining N; if their rank is below 6 that is the least-squares wrench.
      - ``held_thrust`` (n): N, what a link-lost node holds level in world (``FailureMonitor``),
        optional (all 0). Its wrench is taken off the others' task and the node is commanded the same.

    Output ports:
      - ``thrust_command`` (n): T_i, N.
      - ``attitude_command`` (4n): q_WB_d of each sub-aircraft, (w, x, y, z) each.
      - ``thrust_vectors`` (3n): Ȳ_i in F1, N.
    """

    def __init__(self, assembly: Assembly):
        super().__init__()
        self._n = assembly.n
        self._N_pinv = assembly.N_pinv.copy()
        self._headings = np.array([s.heading for s in assembly.subs])
        self._u_port = self.DeclareVectorInputPort("wrench_command", 6)
        self._x_port = self.DeclareVectorInputPort("payload_state", PAYLOAD_STATE_SIZE)
        self._avail_port = self.DeclareVectorInputPort("sub_available", self._n)
        self._held_port = self.DeclareVectorInputPort("held_thrust", self._n)
        self._N = assembly.N.copy()
        self._pinv_cache: dict[bytes, np.ndarray] = {}
        self._memo_key: tuple[bytes, bytes] | None = None
        self._memo: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.DeclareVectorOutputPort("thrust_command", self._n, self._calc_thrust)
        self.DeclareVectorOutputPort("attitude_command", 4 * self._n, self._calc_attitude)
        self.DeclareVectorOutputPort("thrust_vectors", 3 * self._n, self._calc_Y)

    def _pinv(self, avail: np.ndarray | None) -> np.ndarray:
        if avail is None or np.all(avail > 0.5):
            return self._N_pinv
        return active_pinv(self._N, avail, self._pinv_cache)

    def allocate(
        self, u: np.ndarray, R_WP: np.ndarray, avail: np.ndarray | None = None, held: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(T [n], q_WB_d [n,4], Ȳ [n,3]) for wrench ``u`` (F1) and payload attitude ``R_WP``."""
        holding = held is not None and held.any()
        if holding:
            u_held, Y_held = held_wrench(self._N, held, R_WP)
            u = u - u_held
        Y = (self._pinv(avail) @ u).reshape(self._n, 3)
        T, R_d = thrust_vectors_to_setpoints(Y, R_WP, self._headings)
        q = np.array([rotmat_to_quat(R) for R in R_d])
        if holding:
            apply_held(T, q, Y, held, Y_held, R_WP, self._headings)
        return T, q, Y

    def _setpoints(self, context):
        u = self._u_port.Eval(context)
        q = self._x_port.Eval(context)[Q]
        avail = self._avail_port.Eval(context) if self._avail_port.HasValue(context) else None
        held = self._held_port.Eval(context) if self._held_port.HasValue(context) else None
        key = (
            u.tobytes(),
            q.tobytes(),
            None if avail is None else avail.tobytes(),
            None if held is None else held.tobytes(),
        )
        if key != self._memo_key:  # the outputs are a pure function of the inputs: compute once
            self._memo_key, self._memo = key, self.allocate(u, quat_to_rotmat(q), avail, held)
        return self._memo

    def _calc_thrust(self, context, output):
        output.SetFromVector(self._setpoints(context)[0])

    def _calc_attitude(self, context, output):
        output.SetFromVector(self._setpoints(context)[1].reshape(-1))

    def _calc_Y(self, context, output):
        output.SetFromVector(self._setpoints(context)[2].reshape(-1))


class BoundedAllocator(LeafSystem):
    """Allocation within each sub-aircraft's thrust limits and joint cone, using N's null space.

    Solves, every time its output is needed, the QP (OSQP, set up once; only q and the bounds
    change)

        min_Y  ½‖N Y − u‖²_W + ½ε‖Y‖²   s.t.  Y_i ∈ P_i (inscribed polytope of {|Y| ≤ T_max,
                                              tilt ≤ joint cone}, ``ava_drake.limits``), Y_i,z ≥ T_min,

    with the cones narrowed by ``cone_margin`` (2° by default: the PX4 attitude loop overshoots a
    commanded tilt by a few degrees), W = diag(I, ρ I/ℓ²) (ℓ the mean joint distance from the COM,
    so that with ρ = 1 torque errors weigh like force errors at the joints) and a small ε: when u is
    feasible the wrench is met exactly and the null space of N (dimension 3n − 6) picks thrust
    vectors inside the limits; when it is not, the wrench error is least squares within the limits.
    ``torque_priority`` ρ (100 by default) puts the torque first when both cannot be met, as PX4's
    mixer puts roll and pitch before collective thrust: a platform that loses attitude loses its
    force direction too (measured on tetra4 losing a vehicle with the joint stops on: ρ = 1 flips
    it and runs away, ρ = 30, 100 and 300 recover with a largest attitude error of 20.5°, 19.2° and
    17.4°). If OSQP does not report ``solved`` the
    pseudo-inverse allocation is used instead and counted (:attr:`fallbacks`).

    Lost sub-aircraft (``sub_available`` = 0) are removed: their Y_i is fixed at 0 and the rest
    reallocate. With the wrench out of reach of the remaining sub-aircraft (rank N < 6) the
    least-squares solution is still the closest achievable wrench.

    Input ports:
      - ``wrench_command`` (6): u_0d = (F_0d in N, tau_0d in N·m), F1, required.
      - ``payload_state`` (13): measured payload state (only R_WP is used), required.
      - ``sub_available`` (n): 1 for a working sub-aircraft, 0 for a lost one; optional (all 1).
      - ``held_thrust`` (n): N, what a link-lost node holds (as :class:`PseudoInverseAllocator`), optional.

    Output ports: ``thrust_command`` (n, N), ``attitude_command`` (4n), ``thrust_vectors`` (3n, N, F1),
    as :class:`PseudoInverseAllocator`.
    """

    def __init__(
        self,
        assembly: Assembly,
        epsilon: float = 1e-6,
        max_iter: int = 4000,
        cone_margin: float = np.radians(2.0),
        torque_priority: float = 100.0,
    ):
        import osqp
        import scipy.sparse as sp

        from ..limits import thrust_polytope

        super().__init__()
        n = assembly.n
        self._n = n
        self._N = assembly.N.copy()
        self._headings = np.array([s.heading for s in assembly.subs])
        ell = float(np.mean(np.linalg.norm(assembly.l_P, axis=1)))
        self._W = np.diag([1.0, 1.0, 1.0] + [torque_priority / ell**2] * 3)
        P = self._N.T @ self._W @ self._N + epsilon * np.eye(3 * n)
        rows, lo, hi, tmin_rows = [], [], [], []
        for i, s in enumerate(assembly.subs):
            # the margin (rad) leaves room for the PX4 loop's overshoot on the way to a commanded tilt
            poly = thrust_polytope(s.thrust_max, s.cone_half_angle - cone_margin)
            for a in poly:
                r = np.zeros(3 * n)
                r[3 * i : 3 * i + 3] = a[:3]
                rows.append(r)
                lo.append(-np.inf)
                hi.append(a[3])
            r = np.zeros(3 * n)
            r[3 * i + 2] = 1.0
            tmin_rows.append(len(rows))
            rows.append(r)
            lo.append(s.thrust_min)
            hi.append(np.inf)
        self._n_limit_rows = len(rows)
        self._tmin_rows = tmin_rows
        rows.extend(np.eye(3 * n))  # Y_i = 0 for a lost sub-aircraft (bounds set per step)
        A = np.array(rows)
        self._lo = np.concatenate([lo, np.full(3 * n, -np.inf)])
        self._hi = np.concatenate([hi, np.full(3 * n, np.inf)])
        self._thrust_min = np.array([s.thrust_min for s in assembly.subs])
        self._thrust_max = np.array([s.thrust_max for s in assembly.subs])
        self._solver = osqp.OSQP()
        self._solver.setup(
            sp.csc_matrix(np.triu(P)), np.zeros(3 * n), sp.csc_matrix(A), self._lo.copy(), self._hi.copy(),
            verbose=False, warm_starting=True, polishing=False, max_iter=max_iter, eps_abs=1e-5, eps_rel=1e-5,
        )  # fmt: skip
        self._pinv_cache: dict[bytes, np.ndarray] = {}
        self.solves = 0
        self.fallbacks = 0
        self.statuses: dict[str, int] = {}
        self._memo_key: tuple | None = None
        self._memo: tuple | None = None
        self._u_port = self.DeclareVectorInputPort("wrench_command", 6)
        self._x_port = self.DeclareVectorInputPort("payload_state", PAYLOAD_STATE_SIZE)
        self._avail_port = self.DeclareVectorInputPort("sub_available", n)
        self._held_port = self.DeclareVectorInputPort("held_thrust", n)
        self.DeclareVectorOutputPort("thrust_command", n, lambda c, o: o.SetFromVector(self._setpoints(c)[0]))
        self.DeclareVectorOutputPort(
            "attitude_command", 4 * n, lambda c, o: o.SetFromVector(self._setpoints(c)[1].reshape(-1))
        )
        self.DeclareVectorOutputPort(
            "thrust_vectors", 3 * n, lambda c, o: o.SetFromVector(self._setpoints(c)[2].reshape(-1))
        )

    def _pinv(self, avail: np.ndarray) -> np.ndarray:
        return active_pinv(self._N, avail, self._pinv_cache)

    def allocate_vectors(self, u: np.ndarray, avail: np.ndarray | None = None) -> np.ndarray:
        """Thrust vectors Y [n, 3] (F1, N) for wrench ``u``; counts a fallback when the QP fails."""
        n = self._n
        avail = np.ones(n) if avail is None else np.asarray(avail, dtype=float)
        lo, hi = self._lo.copy(), self._hi.copy()
        for i in range(n):
            if avail[i] < 0.5:  # lost: Y_i = 0, and its T_min row must not ask for thrust
                k = self._n_limit_rows + 3 * i
                lo[k : k + 3] = hi[k : k + 3] = 0.0
                lo[self._tmin_rows[i]] = -np.inf
        self._solver.update(q=-(self._N.T @ self._W @ u), l=lo, u=hi)
        res = self._solver.solve(raise_error=False)
        self.solves += 1
        self.statuses[str(res.info.status)] = self.statuses.get(str(res.info.status), 0) + 1
        # "solved inaccurate" (OSQP's looser tolerances) still lies inside the limits to ~1e-3 N:
        # better than the pseudo-inverse, which ignores them
        if str(res.info.status) in ("solved", "solved inaccurate") and res.x is not None and np.all(np.isfinite(res.x)):
            return res.x.reshape(n, 3)
        self.fallbacks += 1
        return (self._pinv(avail) @ u).reshape(n, 3)

    def _setpoints(self, context):
        u = self._u_port.Eval(context)
        q = self._x_port.Eval(context)[Q]
        avail = self._avail_port.Eval(context) if self._avail_port.HasValue(context) else np.ones(self._n)
        held = self._held_port.Eval(context) if self._held_port.HasValue(context) else np.zeros(self._n)
        key = (u.tobytes(), q.tobytes(), avail.tobytes(), held.tobytes())
        if key != self._memo_key:
            R_WP = quat_to_rotmat(q)
            holding = held.any()
            if holding:
                u_held, Y_held = held_wrench(self._N, held, R_WP)
                u = u - u_held
            Y = self.allocate_vectors(u, avail)
            T, R_d = thrust_vectors_to_setpoints(Y, R_WP, self._headings)
            # OSQP meets the polytope to its tolerance (1e-5): keep the magnitudes exactly inside the limits
            T = np.where(avail > 0.5, np.clip(T, self._thrust_min, self._thrust_max), 0.0)
            qd = np.array([rotmat_to_quat(R) for R in R_d])
            if holding:
                apply_held(T, qd, Y, held, Y_held, R_WP, self._headings)
            self._memo_key, self._memo = key, (T, qd, Y)
        return self._memo
