"""A hardware flight (``ava fly``): pre-arm checks, then the closed loop over the bus on absolute deadlines.

:func:`preflight` listens (sending nothing) and checks every node and the FMU; :func:`fly` builds the central
side — the controller, the allocator, the CAN bridge, the FMU's payload-state source and the
:class:`~hardware_interface.supervisor.FlightSupervisor` (``diagrams.build_diagram`` with ``plant="can"``,
``sil=False``) — and steps it in real time with :class:`~hardware_interface.realtime.DeadlineLoop` until the
supervisor is DONE (every node disarmed after landing, or after a failsafe) or ABORTED (arming refused).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator

from ava_drake.errors import AvaInputError
from ava_drake.metrics import tracking_errors
from ava_drake.params import Assembly
from ava_drake.scenarios import Scenario
from diagrams.builder import MPC_CONTROLLERS, build_diagram
from diagrams.can_plant import FLIGHT_LOG_COLUMNS
from hardware_interface.bus import CanLog
from hardware_interface.fmu import FmuStateSource, MavlinkLink
from hardware_interface.fmu.source import ALL_STATE_TYPES
from hardware_interface.ids import sent_by_central
from hardware_interface.preflight import PreflightReport, listen
from hardware_interface.realtime import DeadlineLoop, LoopStats
from hardware_interface.supervisor import FlightLimits, FlightPhase

__all__ = ["FlightResult", "preflight", "fly", "open_fmu", "FMU_FRESH_WITHIN"]

FMU_FRESH_WITHIN = 0.3  # s: pre-arm wants an FMU state message this recent (the estimate is stale after 0.1 s)
SLACK_S = 20.0  # s the loop may run past the plan's end (a failsafe descent from the ceiling takes ~6 s)


def open_fmu(connection: str) -> MavlinkLink:
    """The FMU's MAVLink link (a serial device, a pty's path, or a pymavlink connection string), read in a thread."""
    try:
        return MavlinkLink(connection, threaded=True)
    except AvaInputError as e:  # the transport's own message names the connection and the reason
        raise AvaInputError(f"cannot open the FMU link: {e}") from None
    except (OSError, ValueError) as e:
        raise AvaInputError(f"cannot open the FMU link '{connection}': {e}") from None


def preflight(
    bus: can.BusABC, asm: Assembly, fmu: MavlinkLink | None, wait: float, realtime_rate: float = 1.0
) -> tuple[PreflightReport, bool]:
    """Listen ``wait`` s (nothing sent) and report every node; and whether an FMU state message arrived within
    :data:`FMU_FRESH_WITHIN` s of the end (False without an FMU link). With ``realtime_rate`` below 1 (an emulated
    vehicle slowed down with the central) every time here is the vehicle's: ``wait`` / rate s of wall time, and
    the freshness limits stretched alike (its 1 Hz heartbeat comes every 1 / rate s)."""
    inbox = fmu.subscribe(ALL_STATE_TYPES) if fmu is not None else None
    report = listen(bus, asm, wait / realtime_rate)
    report.heartbeat_timeout /= realtime_rate
    report.telemetry_timeout /= realtime_rate
    fresh = False
    if inbox is not None:
        inbox.drain()  # what came while listening; a fresh estimate must come after it
        time.sleep(FMU_FRESH_WITHIN / realtime_rate)
        fresh = bool(inbox.drain())
    return report, fresh


@dataclass
class FlightResult:
    """What one flight measured."""

    phase: FlightPhase  # where the supervisor ended
    events: list[tuple[float, str, str]]  # (t s, phase, reason)
    timing: LoopStats
    bridge: dict
    log: dict[str, np.ndarray]  # the recorder's arrays (estimate, telemetry, reference, commands)
    flight_log: dict[str, np.ndarray]  # the supervisor's decisions and the nodes' reported modes, per period
    fmu: dict = field(default_factory=dict)
    can_log: dict | None = None
    tracking: dict[str, float] = field(default_factory=dict)  # errors over the plan's track phase (estimate)
    wall_time: float = 0.0

    @property
    def failsafe(self) -> bool:
        """True if a central failsafe or limit acted (CUT or a LANDING the plan did not ask for)."""
        return any(p in (FlightPhase.CUT.name, FlightPhase.LANDING.name) for _, p, _ in self.events)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        if path.suffix != ".npz":
            raise AvaInputError(f"log file '{path}' must end in .npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {
            "phase": self.phase.name, "events": self.events, "timing": self.timing.summary(), "bridge": self.bridge,
            "fmu": self.fmu, "can_log": self.can_log, "tracking": self.tracking, "wall_time_s": self.wall_time,
        }  # fmt: skip
        arrays = {**self.log, **{f"flight_{k}": v for k, v in self.flight_log.items()}}
        arrays["lateness_s"] = np.asarray(self.timing.lateness)
        arrays["work_s"] = np.asarray(self.timing.work)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, **arrays, meta=np.array(json.dumps(meta, default=_json_default)))
        os.replace(tmp, path)
        return path


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.integer, np.floating)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _track_errors(log: dict[str, np.ndarray], scenario: Scenario) -> dict[str, float]:
    phases = getattr(scenario.trajectory, "phases", None)
    if not log or not phases or "track" not in phases:
        return {}
    t0, t1 = phases["track"]
    sel = (log["t"] >= t0) & (log["t"] <= t1)
    if not np.any(sel):
        return {}
    ep, eR = tracking_errors({k: (v[sel] if isinstance(v, np.ndarray) and len(v) == len(sel) else v)
                              for k, v in log.items()})  # fmt: skip
    return {
        "pos_rms_m": float(np.sqrt(np.mean(ep**2))), "att_rms_deg": float(np.sqrt(np.mean(eR**2))),
        "pos_max_m": float(ep.max()), "att_max_deg": float(eR.max()), "t0": t0, "t1": t1,
    }  # fmt: skip


def fly(
    asm: Assembly,
    scenario: Scenario,
    controller: str,
    bus: can.BusABC,
    fmu: MavlinkLink,
    *,
    limits: FlightLimits | None = None,
    meshcat: Meshcat | None = None,
    can_log: tuple[str | Path, str, str | None] | None = None,
    period: float = 1.0 / 256.0,
    on_period: Callable[[float, FlightPhase], None] | None = None,
    realtime_rate: float = 1.0,
) -> FlightResult:
    """Fly ``scenario`` (a flight plan from the ground: ``flight-independent-6d``) over ``bus`` with the FMU
    ``fmu``, until the supervisor is DONE or ABORTED, or the plan's duration + :data:`SLACK_S` has passed.

    ``can_log``: (path, interface, channel) to log every frame with python-can's Logger. ``on_period(t, phase)``:
    called after every period (a test injects its faults from it). ``realtime_rate``: 1 on the aircraft; below 1
    only against an emulated vehicle that runs at the same rate (``ava can vehicle --realtime-rate``).
    """
    src = FmuStateSource(
        fmu, asm, asm.fmu_position_P, period=period, no_estimate_state=scenario.initial_payload_state()
    )
    ava = build_diagram(
        asm, scenario, controller, "can", meshcat,
        plant_options={"sil": False, "state_source": src, "bus": bus, "limits": limits, "supervisor": True,
                       "realtime_rate": realtime_rate},
        # on the aircraft an MPC step's own wall time is its delay: a step past its period is an overrun
        controller_options={"compute_delay": "measured"} if controller in MPC_CONTROLLERS else None,
    )  # fmt: skip
    log_tap = CanLog(can_log[0], can_log[1], can_log[2], direction=sent_by_central) if can_log else None
    sup = ava.plant.systems["supervisor"]
    bridge = ava.plant.systems["bridge"]
    try:
        sim = Simulator(ava.diagram)
        sim.Initialize()
        sup_ctx = sup.GetMyContextFromRoot(sim.get_context())
        loop = DeadlineLoop(sim, period, rate=realtime_rate)

        def check(k: int, t: float) -> bool:
            phase = sup.phase(sup_ctx)
            if on_period is not None:
                on_period(t, phase)
            return phase in (FlightPhase.DONE, FlightPhase.ABORTED)

        wall0 = time.perf_counter()
        loop.run(scenario.duration + SLACK_S, on_period=check)
        wall = time.perf_counter() - wall0
        ctx = sim.get_context()
        phase = sup.phase(sup_ctx)
        log = ava.recorder.log(ctx) if ava.recorder is not None else {}
        fl = ava.plant.systems["flight_log"].FindLog(ctx)
        data = fl.data()
        flight_log = {"t": fl.sample_times().copy()}
        for i, name in enumerate(FLIGHT_LOG_COLUMNS):
            flight_log[name] = data[i].copy()
        flight_log["node_modes"] = data[len(FLIGHT_LOG_COLUMNS) :].T.copy()
    finally:
        ava.close()
        if log_tap is not None:
            log_tap.close()
    events = [(round(t, 6), p.name, why) for t, p, why in sup.events]
    lg = None
    if log_tap is not None:
        lg = {"path": str(log_tap.path), "frames": log_tap.frames, "sent": log_tap.sent}
    return FlightResult(
        phase, events, loop.stats, bridge.stats(), log, flight_log, src.stats(), lg, _track_errors(log, scenario), wall
    )
