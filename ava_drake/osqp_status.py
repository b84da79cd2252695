"""OSQP's exit status, read through osqp's own constants, and the one policy for using a solution.

Both OSQP users, the MPC (``mpc/qp.py``) and the bounded allocator
(:class:`ava_drake.systems.allocator.BoundedAllocator`), decide through :func:`usable_solution`:

- ``solved`` (``osqp.SolverStatus.OSQP_SOLVED``): used.
- ``solved inaccurate`` (``OSQP_SOLVED_INACCURATE``): OSQP ran out of iterations with its residuals
  only within 10 times the tolerances set (OSQP's documentation, "Status values"). Not used: the caller
  falls back (MPC: the previous plan, shifted; allocator: the pseudo-inverse), as for any other status.
  Why: both users already have a safe fallback, and "inaccurate" is rare here (measured over the test
  suite, below: the allocator 0 of 25,659 solves, the MPC 1 of 8,769, at the iteration limit), so
  accepting it would buy little. Before commit 29b809b, accepting those with a primal residual <= 1e-3
  was tried: ``ava compare``'s hover-uncertain MPC runs moved by up to 4e-4 relative and lost their 2
  fallbacks each. Since 29b809b those runs have no fallback at all (``docs/compare/results.csv``: every
  MPC solve there returned ``solved``), so this policy does not change ``ava compare``'s figures, and
  the test suite's one "inaccurate" MPC solve (primal residual 1.4e-3) would not pass that 1e-3
  threshold either.
  The MPC's iteration limit, not this policy, is the lever.
- anything else (maximum iterations, infeasible, non-convex, …): not used.

A solution whose ``x`` is missing or not finite is never used.

Measured over the whole test suite (issue 12) on 2026-12-15 at commit fc34767 (after 29b809b: the MPC
seeds every solve from its Context, the allocator starts each from the pseudo-inverse), running
``pytest -p no:cacheprovider -n 2 tests/`` with ``osqp.OSQP.solve`` wrapped to record every call's status,
the subprocesses of the CLI, bench, campaign and notebook tests included (run twice: identical counts):
the bounded allocator returned ``solved`` 25,657 times, ``maximum iterations reached`` 2 times (both in
tests that set ``max_iter=1``) and never ``solved inaccurate``; the MPC returned ``solved`` 8,741 times,
``maximum iterations reached`` 27 (26 in a test that sets ``osqp_max_iter=1``) and ``solved inaccurate``
once (primal residual 1.4e-3, at the iteration limit of 400).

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
