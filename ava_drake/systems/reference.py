"""Reference source: the desired payload motion as a Drake system."""

from __future__ import annotations

from pydrake.systems.framework import LeafSystem

from ..state import REFERENCE_SIZE
from ..trajectories import FlightPlan, Trajectory


class ReferenceSource(LeafSystem):
    """Outputs the desired payload motion of a :class:`~ava_drake.trajectories.Trajectory` or ``FlightPlan``.

    .. pydrake_system::

        name: ReferenceSource
        output_ports:
        - reference

    Input ports: none.

    Output ports:
      - ``reference`` (19): p_d, v_d, a_d (m, m/s, m/s², world ENU), q_WD (w, x, y, z),
        w_WD_D (rad/s), alpha_WD_D (rad/s², desired frame); layout in ``ava_drake.state``.
        Depends on time only.
    """

    def __init__(self, trajectory: Trajectory | FlightPlan):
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

    def _calc(self, context, output):
        output.SetFromVector(self.trajectory.eval(context.get_time()))
