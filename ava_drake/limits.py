"""What a sub-aircraft can push: thrust limits and the joint cone, as sets the controllers share."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["control_margin", "thrust_polytope", "tilt_from_normal"]


def thrust_polytope(T_max: float, half_angle: float, azimuths: int = 6) -> np.ndarray:
    """Rows (a, b) with ``a·Y <= b`` of a polytope inscribed in {|Y| <= T_max, tilt(Y, e3) <= half_angle}.

    The convex hull of the origin, ``T_max e3`` and two rings of ``azimuths`` points on the
    sphere at tilts ½·half_angle and half_angle (the outer ring turned by half a step).
    Returns [m, 4] = [a | b].
    """
    from scipy.spatial import ConvexHull  # scipy.spatial: 0.26 s to import (measured), needed at setup only

    pts = [np.zeros(3), np.array([0.0, 0.0, T_max])]
    for ring, tilt in enumerate((0.5 * half_angle, half_angle)):
        for j in range(azimuths):
            az = 2 * math.pi * (j + 0.5 * ring) / azimuths
            pts.append(T_max * np.array([math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)]))
    eq = np.unique(np.round(ConvexHull(np.array(pts)).equations, 12), axis=0)  # n·Y + c <= 0
    return np.column_stack([eq[:, :3], -eq[:, 3]])


def tilt_from_normal(Y_P: np.ndarray) -> np.ndarray:
    """Angle (rad) of each thrust vector [n, 3] (payload frame) from the platform normal e3."""
    Y = np.asarray(Y_P, dtype=float).reshape(-1, 3)
    T = np.linalg.norm(Y, axis=1)
    return np.arccos(np.clip(Y[:, 2] / np.where(T > 0, T, 1.0), -1.0, 1.0))


def control_margin(assembly: Any, available: np.ndarray | None = None) -> np.ndarray:
    """How far the hover wrench can be pushed, in each of 12 directions, within every limit.

    Full rank of N (6-DoF control in the linear sense) is necessary but not enough: thrusts are
    one-sided (T_min ≤ T ≤ T_max, within the joint cone), so after a loss the remaining vehicles
    may be unable to make even the hover wrench — a planar square that loses a corner has its COM
    on the edge of the triangle left, and its diagonal vehicle would need a negative thrust.

    For each direction d_k = ±W e_j (force, j = x, y, z) and ±W ℓ e_j (torque; W = m_t g the
    weight, ℓ the mean joint distance from the COM), a linear program finds the largest r ≤ 1
    such that u_hover + r d_k is met exactly by thrust vectors inside each vehicle's
    :func:`thrust_polytope` (so the margin is conservative) with Y_z ≥ T_min; lost vehicles
    (``available`` 0) carry nothing. Returns the 12 margins (order +Fx, −Fx, +Fy, …, −τz), as
    fractions of W and Wℓ; −inf where not even the hover wrench is reachable along that line.
    A margin of 0.1 means a tenth of the weight (or of Wℓ) to spare in that direction.
    """
    from scipy.optimize import linprog  # scipy.optimize: 0.41 s to import (measured), for the control margin only

    n = assembly.n
    avail = np.ones(n) if available is None else np.asarray(available, dtype=float)
    if avail.shape != (n,):
        raise ValueError(f"available has shape {avail.shape}; expected ({n},), one entry per sub-aircraft")
    W = assembly.m_t * assembly.gravity
    ell = float(np.mean(np.linalg.norm(assembly.l_P, axis=1)))
    rows, rhs = [], []
    for i, s in enumerate(assembly.subs):
        if avail[i] < 0.5:
            continue
        for a in thrust_polytope(s.planned_thrust_max, s.cone_half_angle):
            r = np.zeros(3 * n + 1)
            r[3 * i : 3 * i + 3] = a[:3]
            rows.append(r)
            rhs.append(a[3])
        r = np.zeros(3 * n + 1)
        r[3 * i + 2] = -1.0
        rows.append(r)
        rhs.append(-s.planned_thrust_min)
    bounds = [(None, None) if avail[i] > 0.5 else (0.0, 0.0) for i in range(n) for _ in range(3)] + [(None, 1.0)]
    u_hover = np.array([0.0, 0.0, W, 0.0, 0.0, 0.0])
    scale = np.array([W] * 3 + [W * ell] * 3)
    cost = np.zeros(3 * n + 1)
    cost[-1] = -1.0  # maximise r
    out = np.empty(12)
    for k in range(12):
        d = np.zeros(6)
        d[k // 2] = scale[k // 2] * (1.0 if k % 2 == 0 else -1.0)
        res = linprog(
            cost, A_ub=np.array(rows) if rows else None, b_ub=np.array(rhs) if rhs else None,
            A_eq=np.hstack([assembly.N, -d[:, None]]), b_eq=u_hover, bounds=bounds, method="highs",
        )  # fmt: skip
        out[k] = res.x[-1] if res.status == 0 else -np.inf
    return out
