"""OSQP's exit status, read through osqp's own constants, and the one policy for using a solution.

Both OSQP users, the MPC (``mpc/qp.py``) and the bounded allocator
(:class:`ava_drake.systems.allocator.BoundedAllocator`), decide through :func:`usable_solution`:

- ``solved`` (``osqp.SolverStatus.OSQP_SOLVED``): used.
- ``solved inaccurate`` (``OSQP_SOLVED_INACCURATE``): OSQP ran out of iterations with its primal and
  dual residuals within 10 times the tolerances set (OSQP's documentation, "Status values"). Used
  only if it meets the constraints to ``CONSTRAINT_TOLERANCE``: OSQP's primal residual
  ``info.prim_res`` = ‖Ax − z‖∞ (unscaled: ``scaled_termination`` is off) with z inside [l, u],
  so every row of ``A x`` lies within ``prim_res`` of its bounds. The cost is then only as
  optimal as OSQP's looser stopping test says, but the constraints (the thrust limits and joint
  cones, and the MPC's dynamics rows) hold to the stated tolerance; otherwise the caller falls
  back (MPC: the previous plan, shifted; allocator: the pseudo-inverse), as for any other status.
- anything else (maximum iterations, infeasible, non-convex, …): not used.

A solution whose ``x`` is missing or not finite is never used.

Why one tolerance for both: the allocator's rows are in newtons (unit-normal facets of the thrust
polytope, T_min on Y_z) and the MPC's rows are newtons (the same facets through N⁺) or the error
state's units (m, m/s, rad, rad/s); 1e-3 of each is a millinewton of thrust (the allocator then
clips the magnitudes into [T_min, T_max] anyway), a millimetre or a milliradian of model
mismatch, far below what either loop can feel. Measured over the whole test suite (issue 12, before
this policy): the bounded allocator returned ``solved`` 23,083 times, ``maximum iterations reached`` 3
times and never ``solved inaccurate``; the MPC returned ``solved`` 8,304 times, ``maximum iterations
reached`` 27 and ``solved inaccurate`` 11 (primal residuals 1.8e-7 to 9.6e-4, all at the iteration
limit). Under this policy one of the MPC's (1.6e-3, in the 179° recovery) is still refused.

:func:`status_name` keeps the counters readable: OSQP's own string (``"solved"``,
``"solved inaccurate"``, ``"maximum iterations reached"``, …).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import osqp

SOLVED = osqp.SolverStatus.OSQP_SOLVED
SOLVED_INACCURATE = osqp.SolverStatus.OSQP_SOLVED_INACCURATE

# ‖Ax − z‖∞ allowed for a "solved inaccurate" solution, in each constraint row's own units (see above)
CONSTRAINT_TOLERANCE = 1e-3


def status_of(result: Any) -> osqp.SolverStatus:
    """The exit status of an ``OSQP.solve`` result as osqp's enum (from ``info.status_val``)."""
    return osqp.SolverStatus(int(result.info.status_val))


def status_name(result: Any) -> str:
    """OSQP's own name of the status (``"solved"``, ``"solved inaccurate"``, ...), for counters and reports."""
    return str(result.info.status)


def usable_solution(result: Any, constraint_tolerance: float = CONSTRAINT_TOLERANCE) -> bool:
    """Whether to use ``result.x``: the policy of this module's docstring."""
    x = result.x
    if x is None or not np.all(np.isfinite(x)):
        return False
    status = status_of(result)
    if status is SOLVED:
        return True
    if status is SOLVED_INACCURATE:
        return bool(float(result.info.prim_res) <= constraint_tolerance)
    return False
