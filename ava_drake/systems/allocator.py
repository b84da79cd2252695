"""Wrench allocation by the pseudo-inverse of N, eqs. (26)-(27), with the yaw of Remark 4."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp
from pydrake.systems.framework import LeafSystem

from ..eom import mv9
from ..jit import jitable, kernel
from ..limits import thrust_polytope
from ..osqp_status import status_name, status_of, usable_solution
from ..params import Assembly
from ..rotations import quat_to_rotmat, rotmat_to_quat, rotmat_to_quat_f, rpy_to_rotmat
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


def outside_limits(Y_P: np.ndarray, lo: np.ndarray, hi: np.ndarray, cos_cone: np.ndarray, avail) -> bool:
    """True if a working sub-aircraft's thrust vector Y_i (F1, N) is outside [lo, hi] N or past its cone
    (angle from the platform normal, which is z of F1): what the payload controller's integrals must not push.
    Scalar code: the TLC asks at every update."""
    live = [True] * len(lo) if avail is None else [a > 0.5 for a in np.asarray(avail).tolist()]
    for (x, y, z), a, b, c, on in zip(Y_P.tolist(), lo.tolist(), hi.tolist(), cos_cone.tolist(), live, strict=True):
        if not on:
            continue
        T = math.sqrt(x * x + y * y + z * z)
        tol = 1e-6 * max(b, 1.0)
        if T > b + tol or T < a - tol or z < c * T - tol:
            return True
    return False


@jitable
def thrust_vectors_to_setpoints(
    Y_P: np.ndarray, R_WP: np.ndarray, headings: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (27) and Remark 4: thrust magnitudes T_i (N) and attitude setpoints R_WB_d (R̄_i), [n,3,3].

    ``Y_P`` [n, 3] are the commanded thrust vectors Ȳ_i in F1 (N); ``R_WP`` is R_0. Desired
    thrust axis ``Bz_W`` = R̄_i e3 = R_0 Ȳ_i/|Ȳ_i| (world). Yaw (Remark 4, our choice): each
    quadrotor's heading is tied to the payload's — its desired x-axis ``Bx_W`` is the payload's
    x-axis turned by the quadrotor's ``heading_deg`` about the platform normal (``Hx_W``, H the
    payload frame so turned), projected onto the plane normal to the desired thrust axis. If
    that projection degenerates (thrust axis along that x-axis) the turned y-axis ``Hy_W`` is used.
    Scalar loops over 3-vectors: compiled into :func:`allocation_setpoints`, plain Python from Python.
    """
    n = Y_P.shape[0]
    T = np.empty(n)
    R_WB_d = np.empty((n, 3, 3))
    R = (R_WP[0, 0], R_WP[0, 1], R_WP[0, 2], R_WP[1, 0], R_WP[1, 1], R_WP[1, 2], R_WP[2, 0], R_WP[2, 1], R_WP[2, 2])
    for i in range(n):
        y0, y1, y2 = Y_P[i, 0], Y_P[i, 1], Y_P[i, 2]
        T[i] = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
        if T[i] > _MIN_DIRECTION_THRUST:
            y0, y1, y2 = y0 / T[i], y1 / T[i], y2 / T[i]
        else:
            y0, y1, y2 = 0.0, 0.0, 1.0  # the platform normal
        z = mv9(R, (y0, y1, y2))
        c, s = math.cos(headings[i]), math.sin(headings[i])
        h = mv9(R, (c, s, 0.0))
        d = h[0] * z[0] + h[1] * z[1] + h[2] * z[2]
        bx = (h[0] - d * z[0], h[1] - d * z[1], h[2] - d * z[2])
        nx = math.sqrt(bx[0] * bx[0] + bx[1] * bx[1] + bx[2] * bx[2])
        if nx < 0.1:
            h = mv9(R, (-s, c, 0.0))
            d = h[0] * z[0] + h[1] * z[1] + h[2] * z[2]
            by = (h[0] - d * z[0], h[1] - d * z[1], h[2] - d * z[2])
            ny = math.sqrt(by[0] * by[0] + by[1] * by[1] + by[2] * by[2])
            by = (by[0] / ny, by[1] / ny, by[2] / ny)
            bx = (by[1] * z[2] - by[2] * z[1], by[2] * z[0] - by[0] * z[2], by[0] * z[1] - by[1] * z[0])
        else:
            bx = (bx[0] / nx, bx[1] / nx, bx[2] / nx)
        by = (z[1] * bx[2] - z[2] * bx[1], z[2] * bx[0] - z[0] * bx[2], z[0] * bx[1] - z[1] * bx[0])
        for r in range(3):
            R_WB_d[i, r, 0], R_WB_d[i, r, 1], R_WB_d[i, r, 2] = bx[r], by[r], z[r]
    return T, R_WB_d


@kernel
def allocation_setpoints(Y_P: np.ndarray, R_WP: np.ndarray, headings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T (n), q_WB_d [n, 4]): :func:`thrust_vectors_to_setpoints` with each R̄_i as a quaternion (compiled)."""
    T, R = thrust_vectors_to_setpoints(Y_P, R_WP, headings)
    q = np.empty((T.shape[0], 4))
    for i in range(T.shape[0]):
        q[i, 0], q[i, 1], q[i, 2], q[i, 3] = rotmat_to_quat_f(
            R[i, 0, 0], R[i, 0, 1], R[i, 0, 2], R[i, 1, 0], R[i, 1, 1], R[i, 1, 2], R[i, 2, 0], R[i, 2, 1], R[i, 2, 2]
        )
    return T, q


class PseudoInverseAllocator(LeafSystem):
    """Maps the payload wrench command to each sub-aircraft's thrust and attitude setpoint.

    .. pydrake_system::

        name: PseudoInverseAllocator
        input_ports:
        - wrench_command
        - payload_state
        - sub_available (optional)
        - held_thrust (optional)
        output_ports:
        - thrust_command
        - attitude_command
        - thrust_vectors
        - allocation_saturated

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
      - ``allocation_saturated`` (1): 1 when a working sub-aircraft's Ȳ_i is outside its planned thrust range
        (``SubAircraft.planned_thrust_min``/``max``) or past its cone, so its PX4 cannot give it; else 0.
    """

    def __init__(self, assembly: Assembly):
        super().__init__()
        self._n = assembly.n
        self._N_pinv = assembly.N_pinv.copy()
        self._headings = np.array([s.heading for s in assembly.subs])
        allocation_setpoints(np.zeros((self._n, 3)), np.eye(3), self._headings)  # load the kernel at build time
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
        self._lim = (
            assembly.planned_thrust_min,
            assembly.planned_thrust_max,
            np.cos([s.cone_half_angle for s in assembly.subs]),
        )
        self.DeclareVectorOutputPort("allocation_saturated", 1, self._calc_saturated)

    def _calc_saturated(self, context, output):
        avail = self._avail_port.Eval(context) if self._avail_port.HasValue(context) else None
        output.SetFromVector([float(outside_limits(self._setpoints(context)[2], *self._lim, avail))])

    def _pinv(self, avail: np.ndarray | None) -> np.ndarray:
        if avail is None or np.all(avail > 0.5):
            return self._N_pinv
        return active_pinv(self._N, avail, self._pinv_cache)

    def allocate(
        self, u: np.ndarray, R_WP: np.ndarray, avail: np.ndarray | None = None, held: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(T [n], q_WB_d [n,4], Ȳ [n,3]) for wrench ``u`` = u_0d (F1) and payload attitude ``R_WP`` = R_0."""
        holding = held is not None and held.any()
        if holding:
            u_held, Y_held = held_wrench(self._N, held, R_WP)
            u = u - u_held
        Y_P = (self._pinv(avail) @ u).reshape(self._n, 3)
        T, q_WB_d = allocation_setpoints(Y_P, np.ascontiguousarray(R_WP), self._headings)
        if holding:
            apply_held(T, q_WB_d, Y_P, held, Y_held, R_WP, self._headings)
        return T, q_WB_d, Y_P

    def _setpoints(self, context):
        u = self._u_port.Eval(context)
        q_WP = self._x_port.Eval(context)[Q]
        avail = self._avail_port.Eval(context) if self._avail_port.HasValue(context) else None
        held = self._held_port.Eval(context) if self._held_port.HasValue(context) else None
        key = (
            u.tobytes(),
            q_WP.tobytes(),
            None if avail is None else avail.tobytes(),
            None if held is None else held.tobytes(),
        )
        if key != self._memo_key:  # the outputs are a pure function of the inputs: compute once
            self._memo_key, self._memo = key, self.allocate(u, quat_to_rotmat(q_WP), avail, held)
        return self._memo

    def _calc_thrust(self, context, output):
        output.SetFromVector(self._setpoints(context)[0])

    def _calc_attitude(self, context, output):
        output.SetFromVector(self._setpoints(context)[1].reshape(-1))

    def _calc_Y(self, context, output):
        output.SetFromVector(self._setpoints(context)[2].reshape(-1))


@dataclass(frozen=True)
class AllocationResult:
    """One bounded allocation: the thrust vectors and how OSQP ended."""

    Y: np.ndarray  # [n, 3] N, F1
    status_value: int  # OSQP's status_val (osqp.SolverStatus; 1 = solved)
    status: str  # OSQP's own name of it
    fallback: bool  # the pseudo-inverse was used (the QP's solution was not usable)


class BoundedAllocator(LeafSystem):
    """Allocation within each sub-aircraft's thrust limits and joint cone, using N's null space.

    .. pydrake_system::

        name: BoundedAllocator
        input_ports:
        - wrench_command
        - payload_state
        - sub_available (optional)
        - held_thrust (optional)
        output_ports:
        - thrust_command
        - attitude_command
        - thrust_vectors
        - allocation_status
        - allocation_saturated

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
    it and runs away, ρ = 30, 100 and 300 recover with a largest attitude error of 20.6°, 19.4° and
    17.5°). A solution is used under the policy shared with the MPC
    (:func:`ava_drake.osqp_status.usable_solution`: ``solved`` only, not ``solved inaccurate``); otherwise
    the pseudo-inverse allocation is used instead, and the output ``allocation_status`` says so.

    The outputs are a pure function of the inputs: every solve starts from the pseudo-inverse
    allocation with zero duals and OSQP's initial rho, not from the previous solve, so the same
    inputs give the same thrusts whatever ran before (in this Context or another).

    Lost sub-aircraft (``sub_available`` = 0) are removed: their Y_i is fixed at 0 and the rest
    reallocate. With the wrench out of reach of the remaining sub-aircraft (rank N < 6) the
    least-squares solution is still the closest achievable wrench.

    Input ports:
      - ``wrench_command`` (6): u_0d = (F_0d in N, tau_0d in N·m), F1, required.
      - ``payload_state`` (13): measured payload state (only R_WP is used), required.
      - ``sub_available`` (n): 1 for a working sub-aircraft, 0 for a lost one; optional (all 1).
      - ``held_thrust`` (n): N, what a link-lost node holds (as :class:`PseudoInverseAllocator`), optional.

    Output ports: ``thrust_command`` (n, N), ``attitude_command`` (4n), ``thrust_vectors`` (3n, N, F1),
    as :class:`PseudoInverseAllocator`; ``allocation_status`` (2): OSQP's ``status_val`` (1 = solved)
    and 1 when the pseudo-inverse was used instead (0 otherwise); ``allocation_saturated`` (1): 1 when the limits
    keep the wrench from being met (the achieved N Y differs from u_0d by more than 1e-3 relative, in the W norm),
    or the pseudo-inverse fallback is outside them; else 0.
    """

    def __init__(
        self,
        assembly: Assembly,
        epsilon: float = 1e-6,
        max_iter: int = 4000,
        cone_margin: float = np.radians(2.0),
        torque_priority: float = 100.0,
    ):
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
            poly = thrust_polytope(s.planned_thrust_max, s.cone_half_angle - cone_margin)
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
            lo.append(s.planned_thrust_min)
            hi.append(np.inf)
        self._n_limit_rows = len(rows)
        self._tmin_rows = tmin_rows
        rows.extend(np.eye(3 * n))  # Y_i = 0 for a lost sub-aircraft (bounds set per step)
        A = np.array(rows)
        self._lo = np.concatenate([lo, np.full(3 * n, -np.inf)])
        self._hi = np.concatenate([hi, np.full(3 * n, np.inf)])
        self._thrust_min = np.array([s.planned_thrust_min for s in assembly.subs])
        self._thrust_max = np.array([s.planned_thrust_max for s in assembly.subs])
        self._solver = osqp.OSQP()
        self._solver.setup(
            sp.csc_matrix(np.triu(P)), np.zeros(3 * n), sp.csc_matrix(A), self._lo.copy(), self._hi.copy(),
            verbose=False, warm_starting=True, polishing=False, max_iter=max_iter, eps_abs=1e-5, eps_rel=1e-5,
        )  # fmt: skip
        # the rho OSQP starts every solve with (it adapts rho within a solve; osqp has no public getter)
        self._rho0 = float(self._solver._solver.get_settings().rho)
        self._pinv_cache: dict[bytes, np.ndarray] = {}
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
        self.DeclareVectorOutputPort("allocation_status", 2, lambda c, o: o.SetFromVector(self._setpoints(c)[3]))
        self.DeclareVectorOutputPort("allocation_saturated", 1, lambda c, o: o.SetFromVector(self._setpoints(c)[4]))
        self._cos_cone = np.cos([s.cone_half_angle for s in assembly.subs])

    def _pinv(self, avail: np.ndarray) -> np.ndarray:
        return active_pinv(self._N, avail, self._pinv_cache)

    def solve(self, u: np.ndarray, avail: np.ndarray | None = None) -> AllocationResult:
        """Thrust vectors Y [n, 3] (F1, N) for wrench ``u``, with the QP's status; a pure function of its
        arguments: every solve starts from the pseudo-inverse allocation (primal), zero duals and OSQP's
        initial rho, whatever was solved before."""
        n = self._n
        avail = np.ones(n) if avail is None else np.asarray(avail, dtype=float)
        lo, hi = self._lo.copy(), self._hi.copy()
        for i in range(n):
            if avail[i] < 0.5:  # lost: Y_i = 0, and its T_min row must not ask for thrust
                k = self._n_limit_rows + 3 * i
                lo[k : k + 3] = hi[k : k + 3] = 0.0
                lo[self._tmin_rows[i]] = -np.inf
        Y_pinv = self._pinv(avail) @ u
        self._solver.update(q=-(self._N.T @ self._W @ u), l=lo, u=hi)
        if float(self._solver._solver.get_settings().rho) != self._rho0:
            self._solver.update_settings(rho=self._rho0)
        self._solver.warm_start(x=Y_pinv, y=np.zeros(len(lo)))
        res = self._solver.solve(raise_error=False)
        status = status_of(res)
        # one policy with the MPC (ava_drake.osqp_status): "solved" only; otherwise the pseudo-inverse
        if usable_solution(res):
            return AllocationResult(res.x.reshape(n, 3), int(status), status_name(res), False)
        return AllocationResult(Y_pinv.reshape(n, 3), int(status), status_name(res), True)

    def allocate_vectors(self, u: np.ndarray, avail: np.ndarray | None = None) -> np.ndarray:
        """Thrust vectors Y [n, 3] (F1, N) for wrench ``u`` (:meth:`solve` without its status)."""
        return self.solve(u, avail).Y

    def _setpoints(self, context):
        u = self._u_port.Eval(context)
        q_WP = self._x_port.Eval(context)[Q]
        avail = self._avail_port.Eval(context) if self._avail_port.HasValue(context) else np.ones(self._n)
        held = self._held_port.Eval(context) if self._held_port.HasValue(context) else np.zeros(self._n)
        key = (u.tobytes(), q_WP.tobytes(), avail.tobytes(), held.tobytes())
        if key != self._memo_key:
            R_WP = quat_to_rotmat(q_WP)
            holding = held.any()
            if holding:
                u_held, Y_held = held_wrench(self._N, held, R_WP)
                u = u - u_held
            result = self.solve(u, avail)
            Y_P = result.Y
            if result.fallback:
                sat = outside_limits(Y_P, self._thrust_min, self._thrust_max, self._cos_cone, avail)
            else:
                r = self._N @ Y_P.reshape(-1) - u
                sat = float(r @ self._W @ r) > 1e-6 * max(float(u @ self._W @ u), 1.0)
            T, q_WB_d = allocation_setpoints(np.ascontiguousarray(Y_P), np.ascontiguousarray(R_WP), self._headings)
            # OSQP meets the polytope to its tolerance (1e-5): keep the magnitudes exactly inside the limits
            T = np.where(avail > 0.5, np.clip(T, self._thrust_min, self._thrust_max), 0.0)
            if holding:
                apply_held(T, q_WB_d, Y_P, held, Y_held, R_WP, self._headings)
            status = np.array([result.status_value, float(result.fallback)])
            self._memo_key, self._memo = key, (T, q_WB_d, Y_P, status, np.array([float(sat)]))
        return self._memo
