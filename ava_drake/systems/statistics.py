"""A payload controller's per-step statistics, kept in its Context and read from Drake's log sink.

Every payload controller (TLC, MPC) declares one discrete-state group of :data:`STATISTICS_SIZE`
values, rewritten by each of its updates, and exports it as the output port
``controller_statistics``. The builder logs that port with a ``VectorLogSink`` at the controller's
period, so the statistics, like the flight log, live in the run's Context: one built diagram run
twice, or under two Contexts, keeps two separate records.

``controller_statistics`` (10), after the latest update:

    [0] steps         updates so far (initialisation included)
    [1] fallbacks     updates whose QP solution was not used, so far (0 for the TLC)
    [2] iterations    OSQP iterations of the latest update (0: no QP)
    [3] status        OSQP's ``status_val`` of the latest update (0: no QP; 1 = solved)
    [4] step_time     s, wall-clock time of the latest update (differs between reruns)
    [5:9] phase times s, of the latest MPC update: linearise, cost, QP update, QP solve (0 for the TLC)
    [9] overruns      updates whose result came too late for their period, so far (the MPC's
                      ``compute_delay``: the previous plan's next input was applied instead)

Drake publishes at t_k before the updates due at t_k, so the sample taken at t_k holds the update of
t_k − period; :func:`statistics_from_samples` keeps one row per update (where ``steps`` grew).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..osqp_status import status_label

STATISTICS_SIZE = 10
STEPS, FALLBACKS, ITERATIONS, STATUS, STEP_TIME = range(5)
PHASES = slice(5, 9)
OVERRUNS = 9
PHASE_NAMES = ("linearize", "cost", "qp_update", "qp_solve")


def declare_statistics(system: LeafSystem) -> int:
    """Declare the statistics' discrete-state group and the ``controller_statistics`` output; returns the index."""
    index = system.DeclareDiscreteState(BasicVector(np.zeros(STATISTICS_SIZE)))
    system.DeclareStateOutputPort("controller_statistics", index)
    return index


def next_statistics(
    previous: np.ndarray,
    step_time: float,
    *,
    iterations: int = 0,
    status: int = 0,
    fallback: bool = False,
    phases: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
    overrun: bool = False,
) -> np.ndarray:
    """The statistics vector after one more update, from the one before it."""
    s = np.zeros(STATISTICS_SIZE)
    s[STEPS] = previous[STEPS] + 1
    s[FALLBACKS] = previous[FALLBACKS] + (1 if fallback else 0)
    s[ITERATIONS], s[STATUS], s[STEP_TIME] = iterations, status, step_time
    s[PHASES] = phases
    s[OVERRUNS] = previous[OVERRUNS] + (1 if overrun else 0)
    return s


@dataclass
class ControllerStatistics:
    """One run's controller statistics: a row per update (arrays) and the totals."""

    steps: int = 0
    fallbacks: int = 0
    overruns: int = 0  # updates too late for their period (MPC compute_delay)
    step_times: np.ndarray = field(default_factory=lambda: np.zeros(0))  # s, one per logged update
    iterations: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    status_values: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # OSQP's status_val
    phase_times: dict[str, np.ndarray] = field(default_factory=dict)  # s, per phase (MPC)

    @property
    def statuses(self) -> list[str]:
        """OSQP's status of each logged update, lower case with spaces (``"solved"``, ``"max iter reached"``)."""
        return [status_label(int(v)) for v in self.status_values]

    def summary(self) -> dict[str, float]:
        """Compute time per step (median, p99, s), OSQP iterations (median) and the totals."""
        st = self.step_times if self.step_times.size else np.array([np.nan])
        it = self.iterations if self.iterations.size else np.array([0])
        return {
            "steps": self.steps,
            "step_time_median_s": float(np.median(st)),
            "step_time_p99_s": float(np.percentile(st, 99)),
            "qp_iterations_median": float(np.median(it)),
            "fallbacks": self.fallbacks,
            "overruns": self.overruns,
        }


def statistics_from_samples(data: np.ndarray, final: np.ndarray | None = None) -> ControllerStatistics:
    """From the log sink's samples [K, 10] (and the final state, which holds updates after the last sample)."""
    data = np.asarray(data, dtype=float).reshape(-1, STATISTICS_SIZE)
    if final is not None:
        data = np.vstack([data, np.asarray(final, dtype=float).reshape(1, STATISTICS_SIZE)])
    steps = data[:, STEPS]
    keep = np.concatenate([[True], np.diff(steps) > 0]) & (steps > 0) if len(data) else np.zeros(0, bool)
    rows = data[keep]
    last = data[-1] if len(data) else np.zeros(STATISTICS_SIZE)
    return ControllerStatistics(
        steps=int(last[STEPS]),
        fallbacks=int(last[FALLBACKS]),
        overruns=int(last[OVERRUNS]),
        step_times=rows[:, STEP_TIME].copy(),
        iterations=rows[:, ITERATIONS].astype(int),
        status_values=rows[:, STATUS].astype(int),
        phase_times={name: rows[:, 5 + j].copy() for j, name in enumerate(PHASE_NAMES)},
    )
