"""The MPC's step time, next to the MPC: median and p99 per step, the problem size, and where the time goes.

:func:`step_times` drives an :class:`~mpc.controller.MpcController` with given payload states (a closed-loop
run's, from :func:`diagrams.bench.closed_loop_states`: ``mpc/`` sits below ``diagrams/`` and runs no loop
itself). ``ava bench`` (:mod:`ava_app.bench`) and ``benchmarks/mpc_step.py`` report it.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ava_drake.params import Assembly
from ava_drake.trajectories import Trajectory

from .config import MpcConfig
from .controller import MpcController, MpcStepper

__all__ = ["WARMUP_STEPS", "step_times"]

WARMUP_STEPS = 5  # the first steps (CasADi and OSQP warming up) are left out of the statistics


def step_times(
    assembly: Assembly,
    trajectory: Trajectory,
    cfg: MpcConfig,
    ts: np.ndarray,
    x: np.ndarray,
    offset_free: bool = False,
) -> dict[str, Any]:
    """Step times (ms) of an MPC built for ``assembly`` and ``trajectory`` (``offset_free``: mpc-of), computing
    once per state ``x[k]`` at time ``ts[k]``: median, p99, the median of each phase, the QP's size, the solver's
    iterations, fallbacks."""
    t0 = time.perf_counter()
    ctrl = MpcController(assembly, trajectory, cfg, offset_free=offset_free)
    setup = time.perf_counter() - t0
    stepper = MpcStepper(ctrl)  # the controller's own Context, updated as a simulator would
    for t, xk in zip(ts, x, strict=True):
        stepper.step(float(t), xk)
    w = WARMUP_STEPS
    st = np.array(stepper.step_times[w:]) * 1e3
    return {
        "steps": int(len(st)),
        "horizon": cfg.horizon,
        "dt_s": cfg.dt,
        "period_s": cfg.period,
        **ctrl.qp.problem_size(),  # variables, constraints, nnz_P, nnz_A of what the solver is given
        "qp_solver": cfg.qp_solver,
        "controller": "mpc-of" if offset_free else "mpc",
        "setup_s": setup,
        "step_median_ms": float(np.median(st)),
        "step_p99_ms": float(np.percentile(st, 99)),
        "phase_median_ms": {k: float(np.median(np.array(v[w:]) * 1e3)) for k, v in stepper.phase_times.items()},
        "osqp_iterations_median": float(np.median(stepper.iterations[w:])),
        "fallbacks": stepper.fallbacks,  # over every step, the warm-up ones included
        "total_steps": len(ts),
    }
