"""The emulated vehicle: the simulated assembly behind its CAN nodes and its FMU — the plant side of the SIL.

:func:`add_emulated_vehicle` adds what stands on the far side of the bus from the central computer: the
simulated plant (``diagrams.plants.add_simulated_plant``: payload dynamics, each quadrotor's PX4 attitude
controller, motors and attitude dynamics, the joint stops), one :class:`~hardware_interface.node.NodeEmulator`
per quadrotor on its own bus handle, each node's own vertical estimate, and optionally the FMU's MAVLink output
(:class:`~hardware_interface.fmu.FmuEncoder`). The two sides exchange nothing but CAN frames and the FMU's
MAVLink bytes.

It is used twice: inside one diagram with the central side (``plant="can"``, SIL on the ``virtual`` bus,
``diagrams.can_plant``), and alone in its own process (``ava can vehicle``, ``ava_app.vehicle``), where the central
stack (``ava fly``) reaches it over a cross-process bus (``unixdgram``) and a pty, as on the aircraft.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import can
import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import MatrixGain, Multiplexer

from ava_drake.params import Assembly
from ava_drake.scenarios import Scenario
from ava_drake.state import PAYLOAD_STATE_SIZE, P, V
from hardware_interface.codec import Codec
from hardware_interface.fmu import FmuEncoder, MavlinkLink
from hardware_interface.node import NodeEmulator, NodeMode

from .plants import PlantPorts, add_simulated_plant

__all__ = ["EmulatedVehicle", "add_emulated_vehicle"]


@dataclass
class EmulatedVehicle:
    """What :func:`add_emulated_vehicle` added: the plant's ports, the nodes, their buses and the FMU encoder."""

    plant: PlantPorts  # the simulated plant (its command ports are driven by the nodes)
    nodes: list[NodeEmulator]
    buses: list[can.BusABC]  # one per node, shut down by the caller (``closers``)
    node_modes: object  # OutputPort (n): each node's mode (NodeMode), multiplexed
    fmu_encoder: FmuEncoder | None = None
    closers: list[Callable[[], None]] = field(default_factory=list)


def add_emulated_vehicle(
    builder: DiagramBuilder,
    asm: Assembly,
    scenario: Scenario,
    open_node_bus: Callable[[int], can.BusABC],
    *,
    period: float = 1.0 / 256.0,
    restarts: list[tuple[int, float]] | None = None,
    initial_mode: NodeMode = NodeMode.ARMED,
    fmu_link: MavlinkLink | None = None,
    fmu_period: float = 1.0 / 512.0,
) -> EmulatedVehicle:
    """Add the simulated assembly, its nodes (``open_node_bus(node_id)`` gives each its bus handle) and, with
    ``fmu_link``, an :class:`FmuEncoder` writing the payload state to it as the FMU at ``fmu_position`` would.

    ``initial_mode``: the nodes' mode at start (ARMED for a start in the air, DISARMED on the ground).
    ``restarts``: (node ID, time s) emulated reboots.
    """
    node_codec = Codec(asm, role="node")
    sim = add_simulated_plant(builder, asm, scenario, external_setpoints=True)
    # each node's own height above home and vertical speed (its PX4's EKF): the platform's, as the nodes ride on it
    select = np.zeros((2, PAYLOAD_STATE_SIZE))
    select[0, P.start + 2] = select[1, V.start + 2] = 1.0
    vz = builder.AddNamedSystem("vertical_estimate", MatrixGain(select))
    builder.Connect(sim.payload_state, vz.get_input_port())
    modes = builder.AddNamedSystem("node_modes_mux", Multiplexer([1] * asm.n))
    nodes, buses, closers = [], [], []
    for i, sub in enumerate(asm.subs):
        nb = open_node_bus(sub.node_id)
        buses.append(nb)
        closers.append(nb.shutdown)
        node = builder.AddNamedSystem(
            f"sub{i}_can_node",
            NodeEmulator(
                asm, i, nb, node_codec, period=period, telemetry_period=period,
                restart_times=[t for nid, t in (restarts or []) if nid == sub.node_id], initial_mode=initial_mode,
            ),
        )  # fmt: skip
        ctl, dyn = sim.systems["sub_controllers"][i], sim.systems["sub_dynamics"][i]
        builder.Connect(node.GetOutputPort("attitude_setpoint"), ctl.GetInputPort("attitude_setpoint"))
        builder.Connect(node.GetOutputPort("thrust_setpoint"), ctl.GetInputPort("thrust_setpoint"))
        builder.Connect(dyn.GetOutputPort("sub_state"), node.GetInputPort("sub_state"))
        builder.Connect(sim.systems["thrust_demux"].get_output_port(i), node.GetInputPort("thrust"))
        builder.Connect(vz.get_output_port(), node.GetInputPort("vertical_estimate"))
        builder.Connect(node.GetOutputPort("mode"), modes.get_input_port(i))
        nodes.append(node)
    enc = None
    if fmu_link is not None:
        enc = builder.AddNamedSystem(
            "fmu_mavlink_encoder", FmuEncoder(fmu_link, asm, asm.fmu_position_P, period=fmu_period)
        )
        builder.Connect(sim.payload_state, enc.GetInputPort("payload_state"))
    return EmulatedVehicle(sim, nodes, buses, modes.get_output_port(0), enc, closers)
