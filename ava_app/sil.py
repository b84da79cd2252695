"""Software in the loop: the closed loop over the virtual CAN bus, in real time (``ava can sil``).

``parse_faults`` reads the ``--fault`` words; ``run_sil`` flies a scenario against emulated PX4 nodes and returns
the run with its bus statistics (``SimResult.can``), and can write the bus traffic to a CAN log
(:class:`hardware_interface.bus.CanLog`).
"""

from __future__ import annotations

import dataclasses
import math
import time
import uuid
from collections.abc import Callable
from pathlib import Path

from ava_drake.errors import AvaInputError
from ava_drake.params import Assembly
from ava_drake.scenarios import Scenario
from diagrams.run import SimResult, run_simulation
from hardware_interface.bus import CanLog, FaultSpec, check_can_log_path
from hardware_interface.ids import sent_by_central


def parse_faults(items: list[str] | None) -> tuple[FaultSpec | None, list[tuple[int, float]]]:
    """``--fault`` words: ``drop=P``, ``duplicate=P``, ``reorder=P``, ``delay=S``,
    ``outage=T0:T1[:NODE[,NODE]]``, ``recv-only`` / ``send-only``, ``seed=K``, ``restart=NODE@T``.

    Returns the bus fault spec (None if no bus fault) and the node restarts (node ID, time s).
    """
    if not items:
        return None, []
    spec = FaultSpec()
    restarts: list[tuple[int, float]] = []
    bus_fault = False
    for item in items:
        key, _, val = item.partition("=")
        try:
            if key in ("drop", "duplicate", "reorder", "delay"):
                setattr(spec, key, float(val))
                bus_fault = True
            elif key == "outage":
                parts = val.split(":")
                nodes = tuple(int(x) for x in parts[2].split(",")) if len(parts) > 2 and parts[2] else None
                spec.outages.append((float(parts[0]), float(parts[1]), nodes))
                bus_fault = True
            elif key == "seed":
                spec.seed = int(val)
            elif key in ("recv-only", "send-only"):
                spec.directions = key.split("-")[0]
            elif key == "restart":
                node, _, t = val.partition("@")
                restarts.append((int(node), float(t)))
            else:
                raise AvaInputError(
                    f"--fault '{item}': unknown fault '{key}'; use drop=P, duplicate=P, reorder=P, delay=S, "
                    "outage=T0:T1[:NODES], restart=NODE@T, seed=K, recv-only, send-only"
                )
        except AvaInputError:
            raise
        except (ValueError, IndexError):
            raise AvaInputError(f"--fault '{item}': cannot read its value (see 'ava can sil --help')") from None
    return (spec.validate() if bus_fault else None), restarts


SETTLE_S = 0.05  # s of wall time the bus threads get after the last step, before the diagram is torn down


def _settling(progress: Callable[[float, float], None] | None) -> Callable[[float, float], None]:
    """``progress``, and after the last chunk a pause of :data:`SETTLE_S` that lets the bus threads (the bridge's
    Notifier, the CAN log's) take the frames of the final instant: ``AvaDiagram.close`` shuts the central bus
    down before ``CanBridge.close`` runs (its closers go last-in first-out), so the bridge cannot drain it then."""

    def call(t: float, t_end: float) -> None:
        if progress is not None:
            progress(t, t_end)
        if t >= t_end - 1e-12:
            time.sleep(SETTLE_S)

    return call


def run_sil(
    assembly: Assembly,
    scenario: Scenario,
    controller: str = "tlc",
    *,
    duration: float | None = None,
    faults: FaultSpec | None = None,
    restarts: list[tuple[int, float]] | None = None,
    realtime_rate: float = 1.0,
    progress: Callable[[float, float], None] | None = None,
    can_log: str | Path | None = None,
) -> SimResult:
    """Fly ``scenario`` with the controller talking to emulated PX4 nodes over a virtual CAN bus.

    Returns the :class:`~diagrams.run.SimResult`, with ``.can`` holding the bus
    statistics: bridge (sent, errors, received, rejected by reason, stale counters, restarts,
    link losses, error frames, node identities), each node (received, rejected, mode changes with
    their times), the fault injector's counts and, with ``can_log``, the log's path and frame counts.

    ``can_log``: write every frame on the bus, both ways (``.asc``, ``.blf`` or candump's ``.log``), as
    a tap on the SIL's private virtual channel sees it; the central computer's frames are marked sent.
    """
    ids = {s.node_id for s in assembly.subs}
    for node, _ in restarts or []:
        if node not in ids:
            raise AvaInputError(f"--fault restart={node}@...: node {node} is not in the assembly ({sorted(ids)})")
    if can_log is not None:
        check_can_log_path(can_log)
    channel = f"ava-sil-{uuid.uuid4().hex[:8]}"  # private: parallel runs never cross-talk
    log = CanLog(can_log, "virtual", channel, direction=sent_by_central) if can_log is not None else None
    try:
        result = run_simulation(
            assembly,
            scenario,
            controller,
            "can",
            duration=duration,
            realtime_rate=realtime_rate,
            progress=_settling(progress),
            chunk=0.25,
            plant_options={"faults": faults, "restarts": list(restarts or []), "channel": channel},
        )
    finally:
        if log is not None:
            log.close()
    ava = result.ava
    bridge = ava.plant.systems["bridge"]
    bus = ava.plant.systems["bus"]
    can = {
        "bridge": bridge.stats(),
        "nodes": [
            {
                "node_id": nd.node_id,
                "received": nd.received,
                "rejected": dict(nd.rejects.by_reason),
                "modes": [(round(t, 6), m.name) for t, m in nd.mode_log],
            }
            for nd in ava.plant.systems["nodes"]
        ],
        "faults": dict(getattr(bus, "counts", {})),
        "realtime_rate": result.sim_time / result.wall_time if result.wall_time > 0 else math.inf,
    }
    if log is not None:
        can["can_log"] = {
            "path": str(log.path),
            "frames": log.frames,
            "sent": log.sent,
            "received": log.frames - log.sent,
        }
    return dataclasses.replace(result, can=can)
