"""The hardware loop's clock: absolute deadlines on a monotonic clock, missed periods skipped and counted.

Drake's ``Simulator.set_target_realtime_rate`` only sleeps when the loop is ahead of the wall clock; after a
stall it replays the missed periods back to back (DESIGN.md §9), which on a real bus is a burst of stale
setpoints. :class:`DeadlineLoop` instead steps the diagram one period at a time against deadlines
``t0 + k·period`` of a monotonic clock:

- it sleeps until the start of period k, then advances the diagram to the end of period k;
- if it wakes up one or more whole periods late, it skips those periods: the diagram's clock jumps to the
  current period (``Context.SetTime``), so their events never run — at most one setpoint per node per period,
  never a catch-up burst — and the skipped periods are counted;
- every period's lateness (start − deadline, s) and work time (s) are kept, so a run reports p50 / p99 / max
  and the share of the period the loop used (:meth:`DeadlineLoop.stats`).

The clock and the sleep are arguments, so tests drive it with a fake clock and inject stalls exactly.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import Simulator


@dataclass
class LoopStats:
    """What a :class:`DeadlineLoop` measured (s unless stated)."""

    period: float
    periods_run: int = 0
    periods_skipped: int = 0
    skips: int = 0  # times the loop woke up late by a whole period or more
    periods_late: int = 0  # without skipping (a plant's loop): periods run a whole period or more late
    lateness: list[float] = field(default_factory=list)  # per period run: its start − its deadline
    work: list[float] = field(default_factory=list)  # per period run: the time advancing the diagram took

    def summary(self) -> dict[str, float]:
        """p50 / p99 / max of lateness and work (ms), the work's share of the period, periods run / skipped."""

        def q(v: list[float], p: float) -> float:
            return float(np.percentile(v, p)) * 1e3 if v else math.nan

        return {
            "periods_run": self.periods_run,
            "periods_skipped": self.periods_skipped,
            "skips": self.skips,
            "periods_late": self.periods_late,
            "lateness_p50_ms": q(self.lateness, 50),
            "lateness_p99_ms": q(self.lateness, 99),
            "lateness_max_ms": max(self.lateness) * 1e3 if self.lateness else math.nan,
            "work_p50_ms": q(self.work, 50),
            "work_p99_ms": q(self.work, 99),
            "work_max_ms": max(self.work) * 1e3 if self.work else math.nan,
            "work_share_p50": q(self.work, 50) / (self.period * 1e3) if self.work else math.nan,
            "work_share_p99": q(self.work, 99) / (self.period * 1e3) if self.work else math.nan,
        }

    def histogram(self, edges_ms: tuple[float, ...] = (0.1, 0.5, 1.0, 2.0, 4.0)) -> list[tuple[str, int]]:
        """Periods by lateness bin (ms): what ``ava fly`` prints."""
        late = np.asarray(self.lateness) * 1e3
        out, lo = [], 0.0
        for hi in edges_ms:
            out.append((f"{lo:g}-{hi:g} ms", int(np.count_nonzero((late >= lo) & (late < hi)))))
            lo = hi
        out.append((f">= {lo:g} ms", int(np.count_nonzero(late >= lo))))
        return out


class DeadlineLoop:
    """Steps ``simulator``'s diagram in real time, one ``period`` (s) per deadline; see the module docstring.

    ``clock``: a monotonic clock in s (``time.monotonic``); ``sleep``: sleeps s (``time.sleep``);
    ``on_period(k, t)``: called after period k's work (e.g. to check a stop condition; return True to stop).
    ``rate``: the real-time rate, diagram seconds per wall second, in (0, 1]: 1 on the aircraft; below 1 when an
    emulated vehicle in another process cannot keep real time on this machine and both sides slow down together
    (every deadline is ``period / rate`` of wall time apart; the statistics are in wall time).
    ``skip_missed``: True (the central's loop) skips missed periods; False (an emulated *plant*, whose physics must
    not jump) runs them late, back to back, until it has caught up, and counts them in ``periods_late``.
    """

    def __init__(
        self,
        simulator: Simulator,
        period: float,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        skip_missed: bool = True,
        rate: float = 1.0,
    ):
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period {period} s: give a positive, finite period")
        if not (math.isfinite(rate) and 0 < rate <= 1):
            raise ValueError(f"real-time rate {rate}: give a rate in (0, 1] (1: real time)")
        self.simulator = simulator
        self.period = period
        self.rate = float(rate)
        self.clock = clock
        self.sleep = sleep
        self.stats = LoopStats(period / self.rate)  # its figures are per wall-clock period
        self.skip_missed = skip_missed

    def run(self, duration: float, on_period: Callable[[int, float], bool] | None = None) -> LoopStats:
        """Run for ``duration`` s of the diagram's time (whole periods; wall time ``duration / rate``), from the
        diagram's current time."""
        P = self.period / self.rate  # s of wall time per period
        context = self.simulator.get_mutable_context()
        t_sim0 = context.get_time()
        n_periods = int(round(duration / self.period))
        t0 = self.clock()
        k = 0
        st = self.stats
        while k < n_periods:
            deadline = t0 + k * P
            now = self.clock()
            if now < deadline:
                self.sleep(deadline - now)
                now = self.clock()
            late = now - deadline
            if late >= P and not self.skip_missed:
                st.periods_late += 1
            elif late >= P:  # woke up whole periods late: skip them, never replay them
                skip = int(late // P)
                if k + skip >= n_periods:
                    st.periods_skipped += n_periods - k
                    st.skips += 1
                    break
                k += skip
                st.periods_skipped += skip
                st.skips += 1
                deadline = t0 + k * P
                late = now - deadline
                # the diagram's clock jumps to this period's start; the events of the skipped ones never run
                context.SetTime(t_sim0 + k * self.period)
                self.simulator.Initialize()  # Drake asks for it after a time change (initialization events rerun)
            tic = self.clock()
            self.simulator.AdvanceTo(t_sim0 + (k + 1) * self.period)
            st.work.append(self.clock() - tic)
            st.lateness.append(late)
            st.periods_run += 1
            k += 1
            if on_period is not None and on_period(k, context.get_time()):
                break
        return st
