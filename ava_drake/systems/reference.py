"""Reference source: the desired payload motion as a Drake system."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.systems.framework import LeafSystem

from ..state import REFERENCE_SIZE
from ..trajectories import FlightPlan, Trajectory


class ReferenceSource(LeafSystem):
    """Outputs the desired payload motion of a :class:`~ava_drake.trajectories.Trajectory` or ``FlightPlan``.

    .. pydrake_system::

        name: ReferenceSource
        output_ports:
        - reference
        - reference_preview (optional)

    Input ports: none.

    Output ports:
      - ``reference`` (19): p_d, v_d, a_d (m, m/s, m/s², world ENU), q_WD (w, x, y, z),
        w_WD_D (rad/s), alpha_WD_D (rad/s², desired frame); layout in ``ava_drake.state``.
        Depends on time only.
      - ``reference_preview`` (19·K), only with ``preview_offsets`` (K offsets, s, >= 0): the
        reference at t + each offset, sample after sample: what a predictive controller needs of
        the future (the MPC). On the aircraft a planner could feed the same port.
    """

    def __init__(self, trajectory: Trajectory | FlightPlan, preview_offsets: Sequence[float] | None = None):
        super().__init__()
        self.trajectory = trajectory
        # a setpoint (no axis moves) is computed once and cached for the whole run
        constant = trajectory.constant
        self.DeclareVectorOutputPort(
            "reference",
            REFERENCE_SIZE,
            self._calc,
            prerequisites_of_calc={self.nothing_ticket() if constant else self.time_ticket()},
        )

        if preview_offsets is not None:
            offsets = np.asarray(preview_offsets, dtype=float).reshape(-1)
            if offsets.size == 0 or not np.all(np.isfinite(offsets)) or np.any(offsets < 0):
                raise ValueError(f"preview_offsets {offsets}: give one or more finite offsets >= 0 (s)")
            self.preview_offsets = offsets
            self.DeclareVectorOutputPort(
                "reference_preview",
                REFERENCE_SIZE * offsets.size,
                self._calc_preview,
                prerequisites_of_calc={self.nothing_ticket() if constant else self.time_ticket()},
            )

    def _calc(self, context, output):
        output.SetFromVector(self.trajectory.eval(context.get_time()))

    def _calc_preview(self, context, output):
        output.SetFromVector(self.trajectory.eval_many(context.get_time() + self.preview_offsets).reshape(-1))
