"""Software in the loop: the closed loop over the virtual CAN bus, in real time (``ava can sil``).

``parse_faults`` reads the ``--fault`` words; ``run_sil`` flies a scenario against emulated PX4 nodes and returns
the run with its bus statistics (``SimResult.can``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

from ava_drake.errors import AvaInputError
from ava_drake.params import Assembly
from ava_drake.scenarios import Scenario
from diagrams.run import SimResult, run_simulation
from hardware_interface.bus import FaultSpec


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
) -> SimResult:
    """Fly ``scenario`` with the controller talking to emulated PX4 nodes over a virtual CAN bus.

    Returns the :class:`~diagrams.run.SimResult`, with ``.can`` holding the bus
    statistics: bridge (sent, errors, received, rejected by reason, stale counters, restarts,
    link losses), each node (received, rejected, mode changes with their times) and the fault
    injector's counts.
    """
    ids = {s.node_id for s in assembly.subs}
    for node, _ in restarts or []:
        if node not in ids:
            raise AvaInputError(f"--fault restart={node}@...: node {node} is not in the assembly ({sorted(ids)})")
    result = run_simulation(
        assembly,
        scenario,
        controller,
        "can",
        duration=duration,
        realtime_rate=realtime_rate,
        progress=progress,
        chunk=0.25,
        plant_options={"faults": faults, "restarts": list(restarts or [])},
    )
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
    return dataclasses.replace(result, can=can)
