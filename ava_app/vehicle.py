"""The emulated vehicle in its own process (``ava can vehicle``): what ``ava fly`` flies against without hardware.

:func:`run_vehicle` builds ``diagrams.vehicle.add_emulated_vehicle`` — the simulated assembly, one emulated PX4 node
per quadrotor on a python-can bus (``unixdgram`` between processes on this machine), and the FMU writing MAVLink v2
``ODOMETRY`` into a pty whose device path it publishes (``fmu_device_file``: the central opens it as it would
``/dev/ttyACM0``) — and runs it in real time on absolute deadlines (``hardware_interface.realtime.DeadlineLoop``)
until ``duration`` or a stop signal. It logs the true payload state, each node's mode and thrust, and saves them
(``.npz``) whatever ends the run.

Signals: SIGTERM / SIGINT end the run (the log is written); SIGUSR1 makes the FMU go silent (the central's FMU-loss
failsafe is tested with it); SIGUSR2 makes it speak again.
"""

from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from ava_drake.errors import AvaInputError
from ava_drake.params import Assembly
from ava_drake.scenarios import Scenario
from diagrams.run import DEFAULT_SIMULATOR_CONFIG
from diagrams.vehicle import add_emulated_vehicle
from hardware_interface.bus import open_bus
from hardware_interface.fmu import MavlinkLink, open_pty
from hardware_interface.ids import node_rx_filters
from hardware_interface.node import NodeMode
from hardware_interface.realtime import DeadlineLoop

__all__ = ["VehicleRun", "run_vehicle", "load_vehicle_log", "VEHICLE_LOG_PERIOD"]

VEHICLE_LOG_PERIOD = 1.0 / 256.0  # s: every bridge period, so touchdown speeds are read at 4 ms resolution


@dataclass
class VehicleRun:
    """What a vehicle run measured: the log arrays, the nodes' mode changes, the loop's timing."""

    t: np.ndarray  # s
    payload_state: np.ndarray  # [K, 13], the true state
    node_modes: np.ndarray  # [K, n]
    thrust: np.ndarray  # [K, n], N, applied
    mode_changes: list[list[tuple[float, str]]] = field(default_factory=list)  # per node: (t, mode)
    timing: dict = field(default_factory=dict)
    fmu: dict = field(default_factory=dict)
    nodes: list[dict] = field(default_factory=list)
    stopped_by: str = "duration"
    wall_start: float = 0.0  # time.time() when its clock started: vehicle time t is wall time wall_start + t / rate
    realtime_rate: float = 1.0

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        meta = {
            "mode_changes": self.mode_changes,
            "timing": self.timing,
            "fmu": self.fmu,
            "nodes": self.nodes,
            "stopped_by": self.stopped_by,
            "wall_start": self.wall_start,
            "realtime_rate": self.realtime_rate,
        }
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(
            tmp, t=self.t, payload_state=self.payload_state, node_modes=self.node_modes, thrust=self.thrust,
            meta=np.array(json.dumps(meta, default=float)),
        )  # fmt: skip
        os.replace(tmp, path)
        return path


def load_vehicle_log(path: str | Path) -> VehicleRun:
    """Read a :meth:`VehicleRun.save` file."""
    with np.load(path) as f:
        meta = json.loads(str(f["meta"]))
        return VehicleRun(
            f["t"], f["payload_state"], f["node_modes"], f["thrust"],
            [[(float(t), m) for t, m in node] for node in meta["mode_changes"]],
            meta["timing"], meta["fmu"], meta["nodes"], meta["stopped_by"], meta["wall_start"],
            meta["realtime_rate"],
        )  # fmt: skip


def _write_atomically(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _node_bus(interface: str, channel: str, node_id: int) -> can.BusABC:
    """A node's bus handle with its receive filters (its ARM_MODE, its setpoints, the central's heartbeat), which
    SocketCAN (and ``unixdgram``) apply before the frame reaches the process: a node does not read the other
    nodes' telemetry, as a PX4's CAN controller's acceptance filters would not."""
    bus = open_bus(interface, channel, receive_own_messages=False)
    bus.set_filters(node_rx_filters(node_id))
    return bus


def run_vehicle(
    assembly: Assembly,
    scenario: Scenario,
    *,
    interface: str,
    channel: str,
    duration: float,
    fmu_device_file: str | Path | None = None,
    log_path: str | Path | None = None,
    initial_mode: NodeMode = NodeMode.DISARMED,
    period: float = 1.0 / 256.0,
    fmu_period: float = 1.0 / 256.0,
    stop: threading.Event | None = None,
    handle_signals: bool = True,
    realtime_rate: float = 1.0,
    until_disarmed: bool = False,
) -> VehicleRun:
    """Run the emulated vehicle in real time for ``duration`` s (or until ``stop`` is set / a stop signal).

    ``fmu_device_file``: where to write the FMU pty's device path (``/dev/pts/N``) once the vehicle is running; the
    central waits for it. ``initial_mode``: the nodes' mode at start (DISARMED: on the ground, waiting for
    ``ARM_MODE``). ``realtime_rate``: diagram seconds per wall second (1: real time); on a machine where the vehicle
    cannot keep real time, run it and ``ava fly`` at one lower rate. ``until_disarmed``: stop 0.5 s after every node,
    having been armed, reports DISARMED again (the flight is over, however it ended).
    """
    if not (math.isfinite(duration) and duration > 0):
        raise AvaInputError(f"duration {duration!r} s: give a finite number of seconds > 0")
    stop = stop or threading.Event()
    pty = open_pty()
    fmu_link = MavlinkLink(pty.master_fd, threaded=False, source_system=1, source_component=1)
    builder = DiagramBuilder()
    closers = [pty.close, fmu_link.close]
    try:
        vehicle = add_emulated_vehicle(
            builder, assembly, scenario,
            lambda nid: _node_bus(interface, channel, nid),
            period=period, initial_mode=initial_mode, fmu_link=fmu_link, fmu_period=fmu_period,
        )  # fmt: skip
        closers.extend(vehicle.closers)
        state_log = LogVectorOutput(vehicle.plant.payload_state, builder, VEHICLE_LOG_PERIOD)
        mode_log = LogVectorOutput(vehicle.node_modes, builder, VEHICLE_LOG_PERIOD)
        thrust_log = LogVectorOutput(vehicle.plant.thrust, builder, VEHICLE_LOG_PERIOD)
        diagram = builder.Build()
        diagram.set_name("ava_emulated_vehicle")
        sim = Simulator(diagram)
        ApplySimulatorConfig(DEFAULT_SIMULATOR_CONFIG, sim)  # the same integration as every simulated run
        sim.Initialize()
        enc = vehicle.fmu_encoder
        previous = {}
        if handle_signals:

            def _stop(signum, frame):  # noqa: ARG001 - the signal handler's signature
                stop.set()

            def _fmu(signum, frame):  # noqa: ARG001
                enc.silent = signum == signal.SIGUSR1

            for sig, h in ((signal.SIGTERM, _stop), (signal.SIGINT, _stop), (signal.SIGUSR1, _fmu),
                           (signal.SIGUSR2, _fmu)):  # fmt: skip
                previous[sig] = signal.signal(sig, h)
        if fmu_device_file is not None:
            _write_atomically(Path(fmu_device_file), pty.device)
        loop = DeadlineLoop(
            sim, period, skip_missed=False, rate=realtime_rate
        )  # physics never jumps: a late period runs late
        done_at = [math.inf]

        def check(k: int, t: float) -> bool:
            if until_disarmed and done_at[0] == math.inf:
                logs = [nd.mode_log for nd in vehicle.nodes]
                if all(lg and lg[-1][1] == NodeMode.DISARMED for lg in logs):
                    done_at[0] = t + 0.5
            return stop.is_set() or t >= done_at[0]

        wall_start = time.time()
        try:
            loop.run(duration, on_period=check)
        finally:
            for sig, h in previous.items():
                signal.signal(sig, h)
        ctx = sim.get_context()
        sl, ml, tl = (lg.FindLog(ctx) for lg in (state_log, mode_log, thrust_log))
        run = VehicleRun(
            sl.sample_times(), sl.data().T.copy(), ml.data().T.copy(), tl.data().T.copy(),
            [[(round(t, 6), m.name) for t, m in nd.mode_log] for nd in vehicle.nodes],
            loop.stats.summary(), enc.stats(),
            [{"node_id": nd.node_id, "received": nd.received, "rejected": dict(nd.rejects.by_reason),
              "ignored": nd.ignored} for nd in vehicle.nodes],
            "stop signal" if stop.is_set() else "every node disarmed" if done_at[0] < math.inf else "duration",
            wall_start, realtime_rate,
        )  # fmt: skip
    finally:
        while closers:
            closers.pop()()
    if log_path is not None:
        run.save(log_path)
    return run
