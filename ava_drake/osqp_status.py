"""OSQP's exit status, read through osqp's own constants, and the one policy for using a solution.

Both OSQP users, the MPC (``mpc/qp.py``) and the bounded allocator
(:class:`ava_drake.systems.allocator.BoundedAllocator`), decide through :func:`usable_solution`:

- ``solved`` (``osqp.SolverStatus.OSQP_SOLVED``): used.
- ``solved inaccurate`` (``OSQP_SOLVED_INACCURATE``): OSQP ran out of iterations with its residuals
  only within 10 times the tolerances set (OSQP's documentation, "Status values"). Not used: the caller
  falls back (MPC: the previous plan, shifted; allocator: the pseudo-inverse), as for any other status.
  Why: both users already have a safe fallback, and "inaccurate" is rare here (measured over the test
  suite: the allocator 0 of 23,086 solves, the MPC 11 of 8,342, all at the iteration limit), so
  accepting it would buy little and would change the MPC's published figures (accepting those with a
  primal residual <= 1e-3 was tried: ``ava compare``'s hover-uncertain MPC runs moved by up to 4e-4
  relative and lost their 2 fallbacks each). The MPC's iteration limit, not this policy, is the lever.
- anything else (maximum iterations, infeasible, non-convex, …): not used.

A solution whose ``x`` is missing or not finite is never used.

Measured over the whole test suite (issue 12): the bounded allocator returned ``solved`` 23,083 times,
``maximum iterations reached`` 3 times and never ``solved inaccurate``; the MPC returned ``solved`` 8,304
times, ``maximum iterations reached`` 27 and ``solved inaccurate`` 11 (primal residuals 1.8e-7 to 1.6e-3,
all at the iteration limit).

:func:`status_name` keeps the counters readable: OSQP's own string (``"solved"``,
``"solved inaccurate"``, ``"maximum iterations reached"``, …).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import osqp

SOLVED = osqp.SolverStatus.OSQP_SOLVED
SOLVED_INACCURATE = osqp.SolverStatus.OSQP_SOLVED_INACCURATE


def status_of(result: Any) -> osqp.SolverStatus:
    """The exit status of an ``OSQP.solve`` result as osqp's enum (from ``info.status_val``)."""
    return osqp.SolverStatus(int(result.info.status_val))


def status_name(result: Any) -> str:
    """OSQP's own name of the status (``"solved"``, ``"solved inaccurate"``, ...), for counters and reports."""
    return str(result.info.status)


def status_label(value: int) -> str:
    """A readable label of an OSQP ``status_val`` as kept in a Context (``"solved"``, ``"max iter reached"``,
    ...; ``"none"`` for 0, a step without a QP), from osqp's enum names."""
    if int(value) == 0:
        return "none"
    return osqp.SolverStatus(int(value)).name.removeprefix("OSQP_").replace("_", " ").lower()


def usable_solution(result: Any) -> bool:
    """Whether to use ``result.x``: the policy of this module's docstring (``solved`` and a finite x)."""
    x = result.x
    return status_of(result) is SOLVED and x is not None and bool(np.all(np.isfinite(x)))
