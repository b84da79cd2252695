"""The central computer's flight supervisor: arming, the flight's phases, the central limits and failsafes.

One :class:`FlightSupervisor` (a Drake system) runs beside the CAN bridge at the bridge's rate. It decides what
the bridge does: which mode it asks the nodes for (``arm_request``: the bridge's :class:`~.arming.CentralArming`
sends ``ARM_MODE`` and waits for the heartbeats' acknowledgement) and whether it sends setpoints
(``send_enable``). Its phases (:class:`FlightPhase`, the ``flight_status`` output):

=========  =====================================================================================================
PREARM     before ``arm_at`` (s): nothing is asked, no setpoint goes out.
ARMING     ``ARM_MODE`` ARMED to every node until every heartbeat acknowledges (all-or-none: the bridge's
           :class:`~.arming.CentralArming` disarms every node again if one does not within its timeout → ABORTED).
FLYING     setpoints out, every period. Checked every period, in this order:
           - **FMU loss**: the FMU's estimate not fresh for ``fmu_timeout`` → CUT;
           - **a lost node** (``link_health`` 0, or its heartbeat reporting DISARMED): if the others can fly
             without it (``reallocatable``: a control margin after any one loss,
             ``ava_drake.reliability.tolerated_failures``) → LANDING, the controller having taken it out of
             the allocation; else (n = 3) → CUT;
           - **geofence / ceiling** (:class:`FlightLimits`): horizontal distance from home > ``radius``, or
             height > ``ceiling`` → LANDING;
           - **the plan's end**: from the plan's ``descend`` phase on, landed (below ``land_height`` above the
             rest height, speed < ``land_speed``, for ``land_time``) → DISARMING.
LANDING    the central flies a descent at its current position and heading (``trajectory.land_from``: the
           reference changes, the controller keeps flying every node); landed → DISARMING; FMU loss → CUT.
CUT        setpoints stop: every node holds its last setpoint for ``COM_OF_LOSS_T`` and then runs its own
           failsafe descent on its own vertical-speed estimate (``hardware_interface.node``), lands and disarms
           itself. The central keeps listening; DONE when every node reports DISARMED. The central cannot fly the
           assembly without its estimate (FMU loss), nor with two of three quadrotors; every node failing safe
           by the same law brings it down level together.
DISARMING  ``ARM_MODE`` DISARMED to every node until acknowledged; DONE then.
DONE       every node reports DISARMED (after a cut: every node still heard; the reason names the unheard).
ABORTED    arming was refused (a node did not acknowledge): every node disarmed, nothing flew.
=========  =====================================================================================================

Every transition is kept in :attr:`FlightSupervisor.events` as (time s, phase, reason), which ``ava fly`` prints.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ava_drake.errors import AvaInputError
from ava_drake.params import Assembly
from ava_drake.rotations import quat_to_rotmat, rotmat_to_rpy
from ava_drake.state import PAYLOAD_STATE_SIZE, P, Q, V

from .ids import Mode

__all__ = ["FlightPhase", "FlightLimits", "FlightSupervisor"]


class FlightPhase(enum.IntEnum):
    """The supervisor's phase (``flight_status``)."""

    PREARM = 0
    ARMING = 1
    FLYING = 2
    LANDING = 3
    CUT = 4
    DISARMING = 5
    DONE = 6
    ABORTED = 7


# the CentralArming status codes the bridge reports on ``arming_status`` (hardware_interface.arming)
ARMING_ARMED, ARMING_ABORTED = "ARMED", "ABORTED"


@dataclass(frozen=True)
class FlightLimits:
    """The central's limits and timeouts (m, s, m/s)."""

    radius: float = 4.0  # m, horizontal geofence around home (the start position): a room-sized flight area
    ceiling: float = 3.0  # m, world z the COM may not exceed (an indoor ceiling of 3.5 m less the assembly)
    fmu_timeout: float = 0.2  # s without a fresh estimate: the FMU link is lost (2 x the estimate's 0.1 s staleness)
    arm_at: float = 0.5  # s after the loop starts: ask the nodes to arm (the heartbeats have been heard by then)
    land_height: float = 0.05  # m above the rest height: on the ground
    land_speed: float = 0.1  # m/s: still (PX4's land detector uses 0.1 m/s too, LNDMC_Z_VEL_MAX ~ 0.25)
    land_time: float = 1.0  # s of both: landed (PX4: LNDMC_TRIG_TIME 1 s)
    landing_speed: float = 0.5  # m/s, the central's commanded descent on LANDING

    def validate(self) -> FlightLimits:
        for name in ("radius", "ceiling", "fmu_timeout", "land_height", "land_speed", "land_time", "landing_speed"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise AvaInputError(f"flight limit {name} = {v!r}: must be a finite number > 0")
        if not (math.isfinite(self.arm_at) and self.arm_at >= 0):
            raise AvaInputError(f"flight limit arm_at = {self.arm_at!r}: must be a finite number of seconds >= 0")
        return self


# discrete state: phase, t_phase (when it was entered), t_fmu_ok (last time the estimate was fresh), t_still
_PH, _TPH, _TFMU, _TSTILL = 0, 1, 2, 3
_SIZE = 4


class FlightSupervisor(LeafSystem):
    """The central's flight phases, limits and failsafes (module docstring).

    .. pydrake_system::

        name: FlightSupervisor
        input_ports:
        - payload_state
        - estimate_status (optional)
        - link_health
        - node_modes
        - arming_status
        output_ports:
        - arm_request
        - send_enable
        - flight_status

    Input ports:
      - ``payload_state`` (13): the estimated payload state (``ava_drake.state``), required.
      - ``estimate_status`` (2): the FMU source's [age s, fresh 0/1], optional (without it the FMU is never lost).
      - ``link_health`` (n): the bridge's 1 while a node's telemetry is fresh, required.
      - ``node_modes`` (n): each node's mode from its newest heartbeat (``ids.Mode``; −1 before one), required.
      - ``arming_status`` (1): the bridge's :class:`~.arming.CentralArming` status code, required.

    Output ports:
      - ``arm_request`` (1): the mode the bridge asks every node for (``ids.Mode``: 0 DISARMED, 1 ARMED; −1 in
        PREARM: nothing asked).
      - ``send_enable`` (1): 1 while the bridge sends setpoints.
      - ``flight_status`` (1): :class:`FlightPhase`.

    ``trajectory``: the flight's reference (its ``phases`` and ``land_from`` are used when it has them: a
    ``FlightPlan``); ``home``: the start position (m, world) the geofence is centred on and the rest height
    landings are detected against; ``reallocatable``: whether the controller flies on without any one node;
    ``arming_codes``: the bridge's status names by code (``CentralArming``'s).
    """

    def __init__(
        self,
        assembly: Assembly,
        trajectory: Any,
        home: np.ndarray,
        *,
        period: float,
        reallocatable: bool,
        arming_codes: dict[int, str],
        limits: FlightLimits | None = None,
    ):
        super().__init__()
        self.limits = (limits or FlightLimits()).validate()
        self.trajectory = trajectory
        self.home = np.asarray(home, dtype=float).copy()
        self.reallocatable = bool(reallocatable)
        self.arming_codes = dict(arming_codes)
        self.period = period
        n = assembly.n
        self.names = [f"{s.node_id} ({s.name})" for s in assembly.subs]
        self.events: list[tuple[float, FlightPhase, str]] = []
        x0 = np.array([float(FlightPhase.PREARM), 0.0, 0.0, -math.inf])
        self._xd = self.DeclareDiscreteState(BasicVector(x0))
        self._x_port = self.DeclareVectorInputPort("payload_state", PAYLOAD_STATE_SIZE)
        self._est_port = self.DeclareVectorInputPort("estimate_status", 2)
        self._link_port = self.DeclareVectorInputPort("link_health", n)
        self._modes_port = self.DeclareVectorInputPort("node_modes", n)
        self._arming_port = self.DeclareVectorInputPort("arming_status", 1)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        xd = {self.xd_ticket()}
        self.DeclareVectorOutputPort("arm_request", 1, self._calc_arm, prerequisites_of_calc=xd)
        self.DeclareVectorOutputPort("send_enable", 1, self._calc_send, prerequisites_of_calc=xd)
        self.DeclareVectorOutputPort("flight_status", 1, self._calc_status, prerequisites_of_calc=xd)

    # ------------------------------------------------------------------ helpers

    def phase(self, context) -> FlightPhase:
        return FlightPhase(int(context.get_discrete_state(self._xd).get_value()[_PH]))

    def _plan_phase_start(self, name: str) -> float:
        phases = getattr(self.trajectory, "phases", None)
        return phases[name][0] if phases and name in phases else math.inf

    def _landed(self, t: float, x: np.ndarray, s: np.ndarray) -> bool:
        """Still on the ground for ``land_time`` (updates the timer in ``s``)."""
        L = self.limits
        on_ground = x[P.start + 2] - self.home[2] < L.land_height and float(np.linalg.norm(x[V])) < L.land_speed
        if not on_ground:
            s[_TSTILL] = -math.inf
            return False
        if s[_TSTILL] == -math.inf:
            s[_TSTILL] = t
        return t - s[_TSTILL] >= L.land_time

    def _land_here(self, t: float, x: np.ndarray) -> None:
        yaw = float(rotmat_to_rpy(quat_to_rotmat(x[Q]))[2])
        land = getattr(self.trajectory, "land_from", None)
        if land is not None:
            land(t, x[P].copy(), yaw, self.limits.landing_speed)

    # ------------------------------------------------------------------ the periodic step

    def _update(self, context, discrete_state) -> None:
        t = context.get_time()
        s = context.get_discrete_state(self._xd).get_value().copy()
        phase = FlightPhase(int(s[_PH]))
        new, reason = phase, ""
        x = self._x_port.Eval(context)
        fresh = True
        if self._est_port.HasValue(context):
            fresh = self._est_port.Eval(context)[1] > 0.5
        if fresh or phase in (FlightPhase.PREARM, FlightPhase.ARMING):
            s[_TFMU] = t
        fmu_lost = t - s[_TFMU] > self.limits.fmu_timeout
        arming = self.arming_codes.get(int(round(self._arming_port.Eval(context)[0])), "")
        modes = self._modes_port.Eval(context)
        links = self._link_port.Eval(context)
        unheard = [self.names[i] for i in range(len(links)) if links[i] < 0.5]
        # after a cut a node whose link is gone cannot report its landing: every node heard is DISARMED
        all_disarmed = all(m == int(Mode.DISARMED) or links[i] < 0.5 for i, m in enumerate(modes))

        if phase == FlightPhase.PREARM and t >= self.limits.arm_at:
            new, reason = FlightPhase.ARMING, "asking every node to arm"
        elif phase == FlightPhase.ARMING:
            if arming == ARMING_ARMED:
                new, reason = FlightPhase.FLYING, "every node acknowledged ARMED"
            elif arming == ARMING_ABORTED:
                new, reason = FlightPhase.ABORTED, "arming refused: not every node acknowledged, all disarmed"
        elif phase in (FlightPhase.FLYING, FlightPhase.LANDING):
            # a node is lost when its telemetry went stale, or when its heartbeat says it is DISARMED in the air (a
            # reboot, or its own auto-disarm): either way it no longer flies what the central commands
            lost = [self.names[i] for i in range(len(links)) if links[i] < 0.5 or modes[i] == int(Mode.DISARMED)]
            p = x[P]
            dist = float(math.hypot(p[0] - self.home[0], p[1] - self.home[1]))
            if fmu_lost:
                new, reason = (
                    FlightPhase.CUT,
                    (f"FMU estimate lost for {self.limits.fmu_timeout:g} s: setpoints cut, every node fails safe"),
                )
            elif lost and not self.reallocatable:
                new, reason = (
                    FlightPhase.CUT,
                    (
                        f"node {', '.join(lost)} lost and the others cannot fly without it: setpoints cut, "
                        "every node fails safe"
                    ),
                )
            elif phase == FlightPhase.FLYING and lost:
                self._land_here(t, x)
                new, reason = FlightPhase.LANDING, f"node {', '.join(lost)} lost: landing on the others"
            elif phase == FlightPhase.FLYING and (dist > self.limits.radius or p[2] > self.limits.ceiling):
                self._land_here(t, x)
                what = (
                    f"geofence: {dist:.2f} m from home > {self.limits.radius:g} m"
                    if dist > self.limits.radius
                    else f"ceiling: z = {p[2]:.2f} m > {self.limits.ceiling:g} m"
                )
                new, reason = FlightPhase.LANDING, f"{what}: landing here"
            elif (phase == FlightPhase.LANDING or t >= self._plan_phase_start("descend")) and self._landed(t, x, s):
                new, reason = FlightPhase.DISARMING, "landed: disarming"
        elif phase in (FlightPhase.CUT, FlightPhase.DISARMING) and all_disarmed:
            new, reason = FlightPhase.DONE, "every node reports DISARMED"
            if unheard:
                reason = f"every node heard reports DISARMED; node {', '.join(unheard)} unheard: its state unknown"
        if new != phase:
            s[_PH], s[_TPH] = float(new), t
            self.events.append((t, new, reason))
        discrete_state.get_mutable_vector(self._xd).SetFromVector(s)

    # ------------------------------------------------------------------ outputs

    def _calc_arm(self, context, output) -> None:
        phase = self.phase(context)
        if phase == FlightPhase.PREARM:
            output.SetAtIndex(0, -1.0)  # nothing asked yet
            return
        armed = phase in (FlightPhase.ARMING, FlightPhase.FLYING, FlightPhase.LANDING, FlightPhase.CUT)
        output.SetAtIndex(0, float(Mode.ARMED if armed else Mode.DISARMED))

    def _calc_send(self, context, output) -> None:
        output.SetAtIndex(0, 1.0 if self.phase(context) in (FlightPhase.FLYING, FlightPhase.LANDING) else 0.0)

    def _calc_status(self, context, output) -> None:
        output.SetAtIndex(0, float(self.phase(context)))
