"""Compiled kernels for the closed loop's per-tick work (issue #16): numba, with the project's settings.

- :func:`kernel`: ``numba.njit`` with the machine code cached on disk (``__pycache__``, or numba's user-wide
  cache where the source tree is read only), so a process compiles a kernel once per source change, not per run.
  Python's error model (a division by zero raises) and no fast-math: the kernels do the same float64
  operations in the same order as the Python they replaced, so the closed loop's logs are unchanged.
- :data:`jitable`: ``numba.extending.register_jitable``: a helper that stays plain Python for Python callers
  and is compiled into the kernels that call it, so each equation is written once for both.

``NUMBA_DISABLE_JIT=1`` runs every kernel as the Python it is written in (slower; for a debugger or coverage).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
from numba import njit
from numba.extending import register_jitable

__all__ = ["kernel", "jitable", "readonly"]

F = TypeVar("F", bound=Callable[..., Any])

jitable = register_jitable


def kernel(fn: F) -> F:
    """``fn`` compiled by numba (nopython, cached on disk, Python's error model, no fast-math)."""
    return njit(cache=True, nogil=True, fastmath=False)(fn)  # type: ignore[return-value]


def readonly(a: np.ndarray) -> np.ndarray:
    """A read-only float64 copy of ``a``: a constant input to a kernel (zeros for an unconnected port), of the
    same numba type as what ``get_value()`` returns, so it does not compile a second specialisation."""
    out = np.array(a, dtype=float)
    out.flags.writeable = False
    return out
