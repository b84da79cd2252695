"""Reliability of an assembly of n autopilots (Remark 8, generalised).

With each autopilot failing independently with probability p over a flight, an assembly that
tolerates k failures loses control when more than k fail:

    P_loss(n, k, p) = 1 − Σ_{j=0..k} C(n, j) p^j (1 − p)^(n−j).

The paper's Remark 8 is k = 0, n = 3: P(f2) = 1 − (1 − P(f1))³ (0.01 → 0.029701). Which k an
assembly tolerates follows from its geometry and its limits (:func:`tolerated_failures`): after
removing j sub-aircraft, for every choice of the j removed, the rest must still reach the hover
wrench and push it some way in every direction within their thrust limits and joint cones
(:func:`ava_drake.limits.control_margin`). rank(N) = 6 alone (``criterion="rank"``) is necessary
but optimistic: thrusts are one-sided.
"""

from __future__ import annotations

from itertools import combinations
from math import comb

import numpy as np

from .limits import control_margin
from .params import Assembly

__all__ = ["fault_report", "loss_probability", "tolerated_failures"]


def loss_probability(n: int, p: float | np.ndarray, tolerated: int = 0) -> float | np.ndarray:
    """Probability of losing control: more than ``tolerated`` of ``n`` autopilots fail, each with ``p``."""
    if n < 1 or tolerated < 0:
        raise ValueError(f"n = {n}, tolerated = {tolerated}: need n >= 1 and tolerated >= 0")
    p = np.asarray(p, dtype=float)
    if np.any((p < 0) | (p > 1)):
        raise ValueError("p must be a probability in [0, 1]")
    ok = sum(comb(n, j) * p**j * (1 - p) ** (n - j) for j in range(min(tolerated, n) + 1))
    out = 1.0 - ok
    return float(out) if out.ndim == 0 else out


def tolerated_failures(assembly: Assembly, criterion: str = "margin", min_margin: float = 0.05) -> int:
    """The largest k such that losing ANY k sub-aircraft leaves 6-DoF control.

    ``criterion="margin"`` (default): every :func:`~ava_drake.limits.control_margin` of the
    remaining vehicles is at least ``min_margin`` (a fraction of the weight W in force and of
    W·ℓ in torque). ``criterion="rank"``: rank(N) = 6 only, ignoring the limits.
    """
    if criterion not in ("margin", "rank"):
        raise ValueError(f"criterion '{criterion}': choose 'margin' or 'rank'")
    n = assembly.n
    k = 0
    for j in range(1, n):
        for lost in combinations(range(n), j):
            avail = np.ones(n)
            avail[list(lost)] = 0.0
            if criterion == "rank":
                keep = np.repeat(avail > 0.5, 3)
                ok = np.linalg.matrix_rank(assembly.N[:, keep], tol=1e-9) == 6
            else:
                ok = control_margin(assembly, avail).min() >= min_margin
            if not ok:
                return k
        k = j
    return k


_DIRECTIONS = ["+Fx", "-Fx", "+Fy", "-Fy", "+Fz", "-Fz", "+tau_x", "-tau_x", "+tau_y", "-tau_y", "+tau_z", "-tau_z"]


def fault_report(assembly: Assembly, p: float = 0.01, min_margin: float = 0.05) -> list[str]:
    """Lines for ``ava faults``: the control margin with all vehicles and after each single loss,
    the failures tolerated (by margin and by rank) and the loss-of-control probability at ``p``."""
    n = assembly.n
    lines = [
        f"assembly {assembly.name} (n = {n}), weight W = {assembly.m_t * assembly.gravity:.1f} N",
        f"control margin (fraction of W and W·l; a loss is tolerated at >= {min_margin:g}):",
    ]

    def row(label: str, avail: np.ndarray) -> str:
        m = control_margin(assembly, avail)
        k = int(np.argmin(m))
        if not np.isfinite(m[k]) or m[k] < 0:
            return f"  {label:<28} {'cannot hover':>12}"
        return f"  {label:<28} {m[k]:>12.3f}   weakest: {_DIRECTIONS[k]}"

    lines.append(row("all available", np.ones(n)))
    for i, s in enumerate(assembly.subs):
        avail = np.ones(n)
        avail[i] = 0.0
        lines.append(row(f"without {s.name} (node {s.node_id})", avail))
    k = tolerated_failures(assembly, min_margin=min_margin)
    lines.append(f"tolerated failures: {k} (by rank alone: {tolerated_failures(assembly, 'rank')})")
    lines.append(
        f"P(loss of control) at p = {p:g} per autopilot: {loss_probability(n, p, k):.3g} tolerating {k}; "
        f"{loss_probability(n, p, 0):.3g} tolerating none"
    )
    return lines
